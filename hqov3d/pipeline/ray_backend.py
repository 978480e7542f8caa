"""``--backend ray``: frames as Ray tasks over a cluster (or a local Ray instance), results streamed back.

Ray is an optional extra (``pip install 'hqov3d[ray]'``). Every node needs hqov3d installed and must see DATA and
OUT at the same paths (a shared filesystem), exactly as local worker processes do: a task loads its frame from
DATA, writes its record to OUT atomically and returns the record to the driver, which keeps the progress bar, the
resumption bookkeeping and the summary files. A task that dies (node lost, process killed) is retried by Ray
``max_retries`` times and then recorded as a failed frame, which the next run retries; the other tasks run on,
and the run then ends with one line naming the frame (exit 2), as a dead local worker does.
"""
from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from hqov3d.errors import ConfigError

log = logging.getLogger(__name__)


def _ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install 'hqov3d[ray]'") from None
    return ray


def resolved(spec):
    """The dataset spec with absolute paths: a task on another node resolves relative ones against its own cwd."""
    return dataclasses.replace(spec, path=str(Path(spec.path).resolve()),
                               data_root=spec.data_root and str(Path(spec.data_root).resolve()))


def map_items(task: Callable[..., list], items: Iterable[Any], shared: tuple, address: str | None = None,
              num_cpus: int | None = None, max_retries: int = 2, max_in_flight: int | None = None,
              num_gpus: float = 0.0) -> Iterator[tuple[Any, list | str]]:
    """Run ``task(*shared, item)`` for every item (a :class:`~hqov3d.pipeline.runner.WorkItem`) as a Ray task; yield
    ``(item, result)`` as each ends, ``result`` being the task's return value or, for a task that died, the reason.

    Args:
        task: a module-level function (Ray imports it by name on the workers).
        shared: arguments every task gets, put into the object store once.
        address: a running cluster (``ray://host:10001``, ``host:6379`` or ``auto``); None starts a local instance
            with ``num_cpus`` CPUs (all of this machine's when None) and stops it at the end, unless
            ``RAY_ADDRESS`` names a cluster, as Ray itself does.
        num_gpus: GPUs each task asks for (1 when the 2D detector or the denoiser runs on CUDA), so that tasks
            land on GPU nodes and do not share a GPU beyond what fits.
        max_retries: Ray retries of a task whose worker died.
        max_in_flight: tasks submitted but not finished at once (default: twice the cluster's CPUs), so a
            28k-frame run does not queue 28k tasks up front.
    """
    ray = _ray()
    started_here = not ray.is_initialized()
    if started_here:
        local = address is None and not os.environ.get("RAY_ADDRESS")
        ray.init(address=address, num_cpus=num_cpus if local else None, include_dashboard=False,
                 configure_logging=False)
        log.info("ray: %s", "connected to " + address if address else "started a local instance")
    try:
        remote = ray.remote(num_cpus=1, num_gpus=num_gpus, max_retries=max_retries)(task)
        refs = [ray.put(arg) for arg in shared]
        limit = max_in_flight or max(2 * int(ray.cluster_resources().get("CPU", 1)), 1)
        pending: dict[Any, Any] = {}
        todo = iter(items)
        exhausted = False
        while pending or not exhausted:
            while not exhausted and len(pending) < limit:
                item = next(todo, None)
                if item is None:
                    exhausted = True
                    break
                pending[remote.remote(*refs, item)] = item
            if not pending:
                break
            (ready,), _ = ray.wait(list(pending), num_returns=1)
            item = pending.pop(ready)
            try:
                result = ray.get(ready)
            except (ray.exceptions.RayError, OSError) as exc:
                log.error("%s: ray task failed: %s", getattr(item, "name", item), exc)
                result = f"ray task failed: {type(exc).__name__}: {str(exc)[:500]}"
            yield item, result
    finally:
        if started_here:
            ray.shutdown()
