"""One frame runner for every per-frame command (``propose``, ``refine``): skip the frames a previous run of the same
configuration finished, process the rest here, in worker processes or as Ray tasks, write each frame's record
(and its native label files, :mod:`hqov3d.pipeline.outputs`) as soon as it is done.

A frame whose record exists with the same configuration fingerprint is not processed again; a frame that failed (bad
input) is retried on the next run. One frame's failure is logged and recorded; the run goes on.

A command describes its per-frame work as a :class:`FrameJob`: a picklable description that every process turns
into its own worker once (:meth:`FrameJob.build`: open the dataset, load the models), then calls per frame.
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from hqov3d.data.frame import Frame
from hqov3d.data.records import FrameRecord, read_record
from hqov3d.errors import DataError
from hqov3d.files import remove_temporaries
from hqov3d.pipeline.outputs import write_native_labels

log = logging.getLogger(__name__)
BACKENDS = ("local", "ray")


@dataclass
class RunOptions:
    """How a frame run is spread (the ``run`` table of ``propose`` and ``refine``).

    Attributes:
        workers: processes on this machine (``local``), or CPUs of the local Ray instance (``ray``).
        limit: only the first N frames.
        backend: ``local`` or ``ray``.
        address: the Ray cluster (None: start a local instance).
    """

    workers: int = 1
    limit: int | None = None
    backend: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"run.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.workers < 1 or (self.limit is not None and self.limit < 1):
            raise ValueError(f"run.workers and run.limit must be >= 1, got {self.workers} and {self.limit}")


class FrameWorker(Protocol):
    def process(self, record: FrameRecord) -> Frame:
        """Fill ``record`` (an ``ok`` stub naming the frame) with the frame's results; return the loaded frame.

        Raises:
            DataError: bad input; the frame is recorded as failed and skipped.
        """


class FrameJob:
    """What a command does to each frame; subclasses are picklable dataclasses.

    Attributes (of every subclass):
        fingerprint: the configuration's fingerprint, stored in every record and required to resume one.
        method: the run's method name, stored in every record.
        out: the output folder.
    """

    fingerprint: str
    method: str
    out: str

    def build(self) -> FrameWorker:
        raise NotImplementedError

    @property
    def num_gpus(self) -> float:
        """GPUs a Ray task of this job asks for."""
        return 0.0


@dataclass
class _Built:
    fingerprint: str | None = None
    worker: FrameWorker | None = None
    threads: object = None  # a pool worker's thread limit, alive as long as the process


_PROCESS = _Built()  # this process's worker: built once per job, reused by every frame it processes


def _key(job: FrameJob) -> str:
    return f"{job.fingerprint}:{job.out}"


def _worker(job: FrameJob) -> FrameWorker:
    if _PROCESS.fingerprint != _key(job):
        _PROCESS.worker, _PROCESS.fingerprint = job.build(), _key(job)
    return _PROCESS.worker


def process_frame(job: FrameJob, frame_id: str) -> FrameRecord:
    """Process one frame in any process (a pool worker, a Ray task) and write its record; returns the record."""
    record = FrameRecord(frame_id, job.fingerprint, job.method)
    try:
        frame = _worker(job).process(record)
        write_native_labels(Path(job.out), frame, record)
    except Exception as exc:
        mark_failed(record, exc)
    try:
        written = record.write(job.out)
    except OSError as exc:  # a full disk, lost permissions: stop the run, which resumes here once fixed
        raise DataError(f"cannot write the frame's record ({exc.strerror or exc}); the run stops and resumes from "
                        "this frame once the problem is fixed", job.out, frame_id) from exc
    # what every later step sees is what the file holds (rounded): a fresh run and a resumed one agree exactly
    return FrameRecord.from_json(written)


def mark_failed(record: FrameRecord, exc: Exception) -> None:
    """Record a frame's failure: bad input (DataError) as a logged skip, anything else (a bug) with its traceback;
    either way the run goes on and the next run retries the frame."""
    if isinstance(exc, DataError):
        log.warning("skipping frame %s: %s", record.frame_id, exc)
        record.fail(str(exc))
    else:
        log.error("frame %s failed: %s: %s", record.frame_id, type(exc).__name__, exc)
        record.fail(f"internal error of hqov3d on this frame ({type(exc).__name__}: {exc}); the record holds the "
                    "traceback, please report it", traceback.format_exc())


def remove_stale_temporaries(out: Path) -> int:
    """Delete the temporary files of the tool's own atomic writes that a killed run left behind (one writer per
    folder; :data:`hqov3d.files.TEMP_PREFIX` marks them, so no other file is touched)."""
    folders = [out, out / "frames", out / "kitti", *out.glob("argoverse/*/per_sweep_annotations_amodal")]
    stale = sum(remove_temporaries(folder, recursive=False) for folder in folders)  # not in a nested run's folders
    if stale:
        log.info("removed %d temporary files of an interrupted run in %s", stale, out)
    return stale


def _init_pool_worker(job: FrameJob, parent: int) -> None:
    """A pool worker (:func:`setup_pool_process`) with its job's worker built once."""
    setup_pool_process(parent)
    _worker(job)


def setup_pool_process(parent: int) -> None:
    """Make a pool process of parent pid ``parent`` (started with spawn) a good one: it dies with its parent, and
    it uses one BLAS/OpenMP thread, since N spinning thread pools on N cores slow every worker down several times
    over (measured: 2 workers on 2 cores took 2.4x longer than 1 without this)."""
    from threadpoolctl import threadpool_limits

    _die_with_parent(parent)
    _PROCESS.threads = threadpool_limits(limits=1)


def _die_with_parent(parent: int) -> None:
    """A worker whose parent (pid ``parent``) is killed stops at once instead of writing on: Linux delivers SIGKILL
    when the parent dies (``PR_SET_PDEATHSIG``); elsewhere a watchdog thread notices the parent is gone."""
    import ctypes
    import signal
    import sys
    import threading

    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died while this process was starting
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="hqov3d-parent-watch").start()


def run_frames(job: FrameJob, frame_ids: list[str], workers: int = 1, backend: str = "local",
               ray_address: str | None = None, progress: bool = True, desc: str = "frames",
               local_worker: FrameWorker | None = None) -> tuple[dict[str, FrameRecord], list[str], float]:
    """Run ``job`` over ``frame_ids`` (resuming); returns (records by frame id, the frames processed now, seconds).

    ``backend="local"`` runs ``workers`` processes on this machine (this process when 1); ``"ray"`` runs frames as
    Ray tasks on the cluster at ``ray_address`` (a local Ray instance of ``workers`` CPUs when None), see
    :mod:`hqov3d.pipeline.ray_backend`. Both write the same files. ``local_worker``: ``job``'s worker, already built
    by the caller in this process (a local run then does not build it again).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    from tqdm import tqdm

    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)
    records = {}
    for f in frame_ids:
        done = read_record(out, f)
        if done is not None and done.ok and done.fingerprint == job.fingerprint:
            records[f] = done
    todo = [f for f in frame_ids if f not in records]
    if records:
        log.info("resuming: %d of %d frames already done", len(records), len(frame_ids))
    start = time.perf_counter()
    bar = tqdm(total=len(todo), desc=desc, unit="frame", disable=not progress)
    if backend == "ray" and todo:
        from hqov3d.pipeline.ray_backend import map_frames

        for fid, rec in map_frames(process_frame, todo, (job,), address=ray_address, num_cpus=workers,
                                   num_gpus=job.num_gpus):
            records[fid] = rec if isinstance(rec, FrameRecord) else FrameRecord.from_json(
                {"fingerprint": job.fingerprint, "method": job.method, **rec})
            bar.update()
    elif workers > 1 and len(todo) > 1:
        # spawn, not fork: the parent may hold OpenMP/BLAS thread pools (DBSCAN, torch) that a forked child
        # would inherit locked
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_init_pool_worker, initargs=(job, os.getpid())) as pool:
            futures = {pool.submit(process_frame, job, f): f for f in todo}
            try:
                for fut in as_completed(futures):
                    records[futures[fut]] = fut.result()
                    bar.update()
            except BaseException:  # a full disk, Ctrl-C: stop now, not after every queued frame has failed too
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    else:
        # a fresh worker (and dataset object) for every local run, or the caller's
        _PROCESS.fingerprint, _PROCESS.worker = (None, None) if local_worker is None else (_key(job), local_worker)
        for f in todo:
            records[f] = process_frame(job, f)
            bar.update()
    bar.close()
    return records, todo, time.perf_counter() - start
