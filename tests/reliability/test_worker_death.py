"""A worker process killed under ``--workers 2`` (SIGKILL, what the OOM killer sends) costs only the item it held:
that item is recorded as failed with the reason, every other item is done and kept, the run ends non-zero, and the
next run retries the failed item alone."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import pytest

from hqov3d.data.records import read_record, read_records
from hqov3d.errors import DataError
from hqov3d.pipeline.pool import WorkerDied
from hqov3d.pipeline.runner import Job, RunOptions, WorkItem, parallel_map, run_items

CLI = [sys.executable, "-m", "hqov3d.cli"]
KILLED = "worker process died (killed by signal 9, SIGKILL: out of memory?)"


def _square_or_die(victim: int, item: int) -> int:
    """``item`` squared, in a pool worker that SIGKILLs itself on ``victim``."""
    if item == victim:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.02)  # the other worker gets items too
    return item * item


class _NamesWorker:
    def __init__(self, victim: str | None) -> None:
        self.victim = victim

    def process(self, item: WorkItem, record):
        if item.name == self.victim:
            os.kill(os.getpid(), signal.SIGKILL)
        return [(record(f), None) for f in item.frames]


@dataclass
class _NamesJob(Job):
    """A job whose records hold nothing but their names; its worker dies on sequence ``victim``."""

    out: str
    victim: str | None
    fingerprint: str = "fp"
    method: str = "names"

    def build(self) -> _NamesWorker:
        return _NamesWorker(self.victim)


@pytest.mark.slow
def test_a_killed_worker_costs_only_the_item_it_held():
    items = list(range(9))
    results = list(parallel_map(partial(_square_or_die, 4), items, 2, keep_going=True))
    assert sorted(item for item, _ in results) == items  # every item once, those queued behind the dead one too
    by_item = dict(results)
    assert by_item.pop(4) == WorkerDied(KILLED)
    assert by_item == {i: i * i for i in items if i != 4}
    with pytest.raises(DataError, match=r"killed by signal 9.* while processing 4; run the same command again"):
        list(parallel_map(partial(_square_or_die, 4), items, 2))  # a caller that cannot record a failure


@pytest.mark.slow
def test_the_dead_workers_sequence_is_recorded_failed_and_the_next_run_retries_it(tmp_path):
    items = [WorkItem(name, (f"{name}1", f"{name}2")) for name in "abcde"]
    with pytest.raises(DataError, match=r"killed by signal 9.* while processing sequence c; .* other 4 sequences'"):
        run_items(_NamesJob(str(tmp_path), victim="c"), items, RunOptions(workers=2), progress=False)
    records = read_records(tmp_path)
    assert sorted(records) == sorted(f for item in items for f in item.frames)  # nothing lost
    assert {f for f, r in records.items() if not r.ok} == {"c1", "c2"}
    assert read_record(tmp_path, "c2").error == KILLED
    again = run_items(_NamesJob(str(tmp_path), victim=None), items, RunOptions(workers=2), progress=False)
    assert again.processed == ["c1", "c2"] and all(r.ok for r in again.records.values())


def _pool_workers(parent: int) -> list[int]:
    """Pids of ``parent``'s spawned pool processes (from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == parent and \
                    "spawn_main" in (stat.parent / "cmdline").read_text(errors="replace"):
                found.append(int(stat.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return found


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to find the worker processes")
def test_propose_with_a_worker_killed_keeps_the_rest_and_resumes(synth_world, tmp_path):
    out = tmp_path / "run"
    args = CLI + ["propose", str(synth_world), "--workers", "2", "--sweeps", "2", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline, workers = time.time() + 120, []
    while time.time() < deadline and not workers and proc.poll() is None:
        workers = _pool_workers(proc.pid)
        time.sleep(0.02)
    assert workers, "the run should have started its workers"
    os.kill(workers[0], signal.SIGKILL)  # a worker holds a frame from the moment it starts
    _, stderr = proc.communicate(timeout=300)
    errors = [line for line in stderr.splitlines() if " ERROR " in line]
    assert proc.returncode == 2 and "Traceback" not in stderr, stderr[-3000:]
    assert len(errors) == 1 and KILLED in errors[0] and "run the same command again" in errors[0], errors
    records = read_records(out)
    failed = [f for f, r in records.items() if not r.ok]
    assert len(records) == 6 and len(failed) == 1 and records[failed[0]].error == KILLED
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert all(r.ok for r in read_records(out).values())
