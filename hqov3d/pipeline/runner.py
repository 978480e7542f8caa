"""One runner for every command that writes frame records (``propose``, ``refine``, ``track``): skip the work a
previous run of the same configuration finished, do the rest here, in worker processes or as Ray tasks, and write
each frame's record (and its native label files, :mod:`hqov3d.pipeline.outputs`) as soon as it is done.

Work comes in :class:`WorkItem` units: one frame (``propose``, ``refine``) or one sequence (``track``, whose frames
are tracked together). An item whose frames all have a record of the same configuration fingerprint is not done
again; an item that failed (bad input) is retried on the next run. One item's failure is logged and recorded for
each of its frames; the run goes on. A worker process that dies (the OOM killer) fails the item it held, the other
items still run (:mod:`hqov3d.pipeline.pool`), and the run then ends in an error naming it, to be run again. A
failure to write (a full disk) stops the run at once, and the next run resumes there.

A command describes its work as a :class:`Job`: a picklable description that every process turns into its own
worker once (:meth:`Job.build`: open the dataset, load the models), then calls per item.
"""
from __future__ import annotations

import logging
import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Protocol

from hqov3d.config import Settings, setting
from hqov3d.data.frame import Frame
from hqov3d.data.records import FrameRecord, read_record
from hqov3d.errors import DataError
from hqov3d.pipeline.outputs import write_native_labels
from hqov3d.pipeline.pool import WorkerDied, map_in_processes, setup_pool_process

log = logging.getLogger(__name__)
BACKENDS = ("local", "ray")


@dataclass
class RunOptions(Settings):
    """How a run is spread (the ``run`` table of ``propose``, ``refine`` and ``track``).

    Attributes:
        workers: processes on this machine (``local``), or CPUs of the local Ray instance (``ray``).
        limit: only the first N frames.
        backend: ``local`` or ``ray``.
        address: the Ray cluster (None: start a local instance).
    """

    workers: int = setting(1, ge=1)
    limit: int | None = setting(None, ge=1)
    backend: str = setting("local", choices=BACKENDS)
    address: str | None = None


@dataclass(frozen=True)
class WorkItem:
    """A unit of work: ``name`` (a frame id, or a sequence's name) and the frames it writes records for."""

    name: str
    frames: tuple[str, ...]


def frame_items(frame_ids: Iterable[str]) -> list[WorkItem]:
    """One item per frame."""
    return [WorkItem(f, (f,)) for f in frame_ids]


class Worker(Protocol):
    def process(self, item: WorkItem, record: Callable[[str], FrameRecord]) -> list[tuple[FrameRecord, Frame | None]]:
        """The records of the item's frames, filled from ``record(frame_id)`` (an ``ok`` stub naming the frame),
        each with its loaded frame (None where it failed to load: its record says why).

        Raises:
            DataError: bad input for the whole item (every frame of it is recorded as failed, and skipped).
        """


class Job:
    """What a command does to each item; subclasses are picklable dataclasses.

    Attributes (of every subclass):
        fingerprint: the configuration's fingerprint, stored in every record and required to resume one.
        method: the run's method name, stored in every record.
        out: the output folder.
    """

    fingerprint: str
    method: str
    out: str

    def build(self) -> Worker:
        raise NotImplementedError

    def record(self, frame_id: str) -> FrameRecord:
        """A fresh ``ok`` record of this job for ``frame_id``."""
        return FrameRecord(frame_id, self.fingerprint, self.method)

    @property
    def num_gpus(self) -> float:
        """GPUs a Ray task of this job asks for."""
        return 0.0


@dataclass
class RunResult:
    """Records by frame id (every frame of the run), the frames processed now and the wall time in seconds."""

    records: dict[str, FrameRecord]
    processed: list[str] = field(default_factory=list)
    wall_seconds: float = 0.0


@dataclass
class _Built:
    key: str | None = None
    worker: Worker | None = None
    threads: Any = None  # a pool worker's thread limit, alive as long as the process


_PROCESS = _Built()  # this process's worker: built once per job, reused by every item it processes


def _key(job: Job) -> str:
    return f"{job.fingerprint}:{job.out}"


def _worker(job: Job) -> Worker:
    if _PROCESS.key != _key(job):
        _PROCESS.worker, _PROCESS.key = job.build(), _key(job)
    return _PROCESS.worker


def process_item(job: Job, item: WorkItem) -> list[dict]:
    """Process one item in any process (a pool worker, a Ray task) and write its frames' records; returns what was
    written (the records' JSON)."""
    try:
        done = _worker(job).process(item, job.record)
    except Exception as exc:  # noqa: BLE001  (one item's failure is recorded; the run goes on)
        done = []
        for fid in item.frames:
            rec = job.record(fid)
            mark_failed(rec, exc)
            done.append((rec, None))
    written = []
    for record, frame in done:
        if frame is not None and record.ok:
            try:
                write_native_labels(Path(job.out), frame, record)
            except Exception as exc:  # noqa: BLE001
                mark_failed(record, exc)
        try:
            written.append(record.write(job.out))
        except OSError as exc:  # a full disk, lost permissions: stop the run, which resumes here once fixed
            raise DataError(f"cannot write the frame's record ({exc.strerror or exc}); the run stops and resumes "
                            "from this frame once the problem is fixed", job.out, record.frame_id) from exc
    return written


def mark_failed(record: FrameRecord, exc: BaseException) -> None:
    """Record a frame's failure: bad input (DataError) as a logged skip, anything else (a bug) with its traceback;
    either way the run goes on and the next run retries the frame."""
    if isinstance(exc, DataError):
        log.warning("skipping frame %s: %s", record.frame_id, exc)
        record.fail(str(exc))
    else:
        log.error("frame %s failed: %s: %s", record.frame_id, type(exc).__name__, exc)
        record.fail(f"internal error of hqov3d on this frame ({type(exc).__name__}: {exc}); the record holds the "
                    "traceback, please report it", traceback.format_exc())


def _init_pool_worker(job: Job | None, parent: int) -> None:
    """A pool worker (:func:`~hqov3d.pipeline.pool.setup_pool_process`), with its job's worker built once."""
    _PROCESS.threads = setup_pool_process(parent)
    if job is not None:
        _worker(job)


def parallel_map(fn: Callable, items: list, workers: int, job: Job | None = None, keep_going: bool = False
                 ) -> Iterable[tuple[Any, Any]]:
    """``(item, fn(item))`` for every item, in ``workers`` spawned processes (``job``'s worker built once in each)
    as they finish; here, in order, when ``workers`` is 1. An exception (a full disk, Ctrl-C) stops the pool and is
    raised. A worker process that dies (:mod:`hqov3d.pipeline.pool`) raises a DataError naming the item, or with
    ``keep_going`` gives that item a :class:`~hqov3d.pipeline.pool.WorkerDied` while the other items still run."""
    if workers <= 1 or len(items) <= 1:
        for item in items:
            yield item, fn(item)
        return
    for item, result in map_in_processes(fn, items, workers, _init_pool_worker, (job, os.getpid())):
        if isinstance(result, WorkerDied) and not keep_going:
            raise DataError(f"{result} while processing {getattr(item, 'name', item)}; run the same command again "
                            "to resume (with fewer --workers if memory ran out)")
        yield item, result


def _done(out: Path, item: WorkItem, fingerprint: str) -> list[FrameRecord] | None:
    """The item's records when a run of this fingerprint finished every frame of it, else None."""
    records = []
    for fid in item.frames:
        rec = read_record(out, fid)
        if rec is None or not rec.ok or rec.fingerprint != fingerprint:
            return None
        records.append(rec)
    return records


def run_items(job: Job, items: list[WorkItem], run: RunOptions | None = None, progress: bool = True,
              desc: str = "frames", local_worker: Worker | None = None) -> RunResult:
    """Run ``job`` over ``items`` (resuming), ``run.workers`` processes on this machine (this process when 1) or, with
    ``run.backend == "ray"``, as Ray tasks on the cluster at ``run.address`` (a local Ray instance of ``workers``
    CPUs when None; :mod:`hqov3d.pipeline.ray_backend`). Every way writes the same files. ``local_worker``: ``job``'s
    worker, already built by the caller in this process (a local run then does not build it again)."""
    from functools import partial

    from tqdm import tqdm

    run = run or RunOptions()
    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)  # the caller's RunFolder.claim made it (and removed stale temporaries)
    records: dict[str, FrameRecord] = {}
    todo = []
    for item in items:
        done = _done(out, item, job.fingerprint)
        if done is None:
            todo.append(item)
        else:
            records.update((r.frame_id, r) for r in done)
    if records:
        log.info("resuming: %d of %d frames already done", len(records), sum(len(i.frames) for i in items))
    start = time.perf_counter()
    bar = tqdm(total=sum(len(i.frames) for i in todo), desc=desc, unit="frame", disable=not progress)
    if run.backend == "ray" and todo:
        from hqov3d.pipeline.ray_backend import map_items

        results = map_items(process_item, todo, (job,), address=run.address, num_cpus=run.workers,
                            num_gpus=job.num_gpus)
    else:
        if run.workers <= 1 or len(todo) <= 1:  # a fresh worker (and dataset object) for every local run
            _PROCESS.key, _PROCESS.worker = (None, None) if local_worker is None else (_key(job), local_worker)
        results = parallel_map(partial(process_item, job), todo, run.workers, job, keep_going=True)
    died: list[tuple[WorkItem, str]] = []
    for item, written in results:
        if isinstance(written, (str, WorkerDied)):  # its worker process (or Ray task) died: every frame failed
            died.append((item, str(written)))
            written = [_write_failed(job, f, str(written)) for f in item.frames]
        records.update((d["frame_id"], FrameRecord.from_json(d)) for d in written)
        bar.update(len(item.frames))
    bar.close()
    if died:
        _raise_died(died, len(todo), out)
    return RunResult(records, [f for i in todo for f in i.frames], time.perf_counter() - start)


def _write_failed(job: Job, frame_id: str, reason: str) -> dict:
    """Record frame ``frame_id`` as failed for ``reason``, here in the parent; returns the record's JSON."""
    record = job.record(frame_id)
    record.fail(reason)
    try:
        return record.write(job.out)
    except OSError as exc:
        raise DataError(f"cannot write the frame's record ({exc.strerror or exc}); the run stops and resumes "
                        "from this frame once the problem is fixed", job.out, frame_id) from exc


def _raise_died(died: list[tuple[WorkItem, str]], total: int, out: Path) -> None:
    """End a run in which worker processes died, once every other item is done and recorded: a death is no frame's
    fault (most likely memory ran out), so the run must not look finished."""
    (item, reason), more = died[0], len(died) - 1
    what = "frame" if item.frames == (item.name,) else "sequence"
    others = f" (and {more} more)" if more else ""
    raise DataError(f"{reason} while processing {what} {item.name}{others}; its frames are recorded as failed, the "
                    f"other {total - len(died)} {what}s' are kept: run the same command again to retry them (with "
                    "fewer --workers if memory ran out)", out)
