"""Resident memory of a whole process tree (a CLI process and every worker under it), sampled in a thread.

Linux only: it reads ``/proc`` (psutil is not a dependency). The tree's RSS is the sum over its processes, so pages
two processes share count twice: an upper bound on what the run holds, and the number an out-of-memory killer
compares. Progress comes from a callable (frames done), so the peak can be kept per quarter of the run's frames: a
flat row of quarters is memory that does not grow with the frame count.
"""
from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

PAGE_MB = os.sysconf("SC_PAGE_SIZE") / 2**20
QUARTERS = (0.25, 0.5, 0.75, 1.0)


def _parent_map() -> dict[int, int]:
    """pid -> parent pid of every process now running."""
    parents = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(entry.path, "stat").read_text()
        except OSError:  # it ended while we looked
            continue
        # the command name sits in brackets and may hold spaces or brackets itself: split after the last one
        fields = stat.rsplit(")", 1)[1].split()
        parents[int(entry.name)] = int(fields[1])
    return parents


def tree_pids(root: int) -> list[int]:
    """``root`` and all its descendants."""
    children: dict[int, list[int]] = {}
    for pid, ppid in _parent_map().items():
        children.setdefault(ppid, []).append(pid)
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(children.get(pid, ()))
    return out


def tree_rss_mb(root: int) -> tuple[float, int]:
    """(summed RSS in MB, number of processes) of the tree under ``root``."""
    total, count = 0.0, 0
    for pid in tree_pids(root):
        try:
            total += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE_MB
            count += 1
        except (OSError, IndexError, ValueError):
            continue
    return total, count


class TreeMemory:
    """Samples the RSS of the tree under ``pid`` every ``interval`` s until :meth:`stop`.

    ``done()`` gives frames done so far, ``total`` the run's frames: the peak is kept over the whole run and per
    quarter of ``total`` (the quarter a sample falls in is that of the frames done when it was taken).
    """

    def __init__(self, pid: int, done: Callable[[], int], total: int, interval: float = 0.2) -> None:
        self.pid, self.done, self.total, self.interval = pid, done, max(total, 1), interval
        self.peak_mb, self.max_processes, self.samples = 0.0, 0, 0
        self.quarters: list[dict] = [{"quarter": q, "frames_to": math.ceil(q * self.total), "peak_mb": None,
                                      "rss_mb_when_reached": None} for q in QUARTERS]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> TreeMemory:
        self._thread.start()
        return self

    def _sample(self) -> None:
        rss, count = tree_rss_mb(self.pid)
        if not count:
            return
        frames = self.done()
        self.samples += 1
        self.peak_mb, self.max_processes = max(self.peak_mb, rss), max(self.max_processes, count)
        for q in self.quarters:
            if frames < q["frames_to"] or q is self.quarters[-1]:
                q["peak_mb"] = max(q["peak_mb"] or 0.0, rss)
                break
        for q in self.quarters:
            if frames >= q["frames_to"] and q["rss_mb_when_reached"] is None:
                q["rss_mb_when_reached"] = rss

    def _run(self) -> None:
        while not self._stop.is_set():
            self._sample()
            self._stop.wait(self.interval)

    def stop(self) -> dict:
        """Stop sampling; the peak over the run, per quarter of the frames, the most processes seen at once."""
        self._stop.set()
        self._thread.join()
        return {"peak_mb": self.peak_mb, "max_processes": self.max_processes, "samples": self.samples,
                "interval_s": self.interval, "quarters": self.quarters}


def frame_counter(out: Path) -> Callable[[], int]:
    """Frames done in run folder ``out``: its record files ``out/frames/*.json`` (written atomically, so a file
    there is a finished frame; see :mod:`hqov3d.data.records`)."""
    frames = Path(out) / "frames"

    def count() -> int:
        try:
            return sum(1 for e in os.scandir(frames) if e.name.endswith(".json"))
        except OSError:
            return 0
    return count


def ignores(pid: int, sig: int) -> bool:
    """Whether process ``pid`` ignores signal ``sig`` (``SigIgn`` in /proc; a shell's background job ignores
    SIGINT, and so does everything it starts)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    return False


def wait_for(condition: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll ``condition`` until it holds (True) or ``timeout`` s pass (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(poll)
    return condition()
