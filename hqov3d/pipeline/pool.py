"""Worker processes for ``--workers N`` that outlive one of them dying.

Each worker (spawned, :func:`setup_pool_process`) gets one item at a time over its own pipe, so the parent always
knows which item a worker holds. A worker that dies (the OOM killer's SIGKILL, a crash in native code) costs only
the item it held: that item's result is a :class:`WorkerDied` with the reason, a fresh worker takes its place, and
every item not yet started still runs. An exception raised by the work function (a full disk, Ctrl-C) stops the
pool and is raised here, as a plain loop would.
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import time
import traceback
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any, Callable, Iterator

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkerDied:
    """The result of an item whose worker process died while holding it; ``reason`` is one line."""

    reason: str

    def __str__(self) -> str:
        return self.reason


def death_reason(exitcode: int | None) -> str:
    """Why a worker process ended, from its exit code (negative: the signal that killed it)."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "an unknown signal"
        hint = ": out of memory?" if name == "SIGKILL" else ""
        return f"worker process died (killed by signal {-exitcode}, {name}{hint})"
    return f"worker process died (exit status {exitcode})"


def setup_pool_process(parent: int) -> Any:
    """Make a pool process of parent pid ``parent`` (started with spawn) a good one: it dies with its parent, and
    it uses one BLAS/OpenMP thread, since N spinning thread pools on N cores slow every worker down several times
    over (measured: 2 workers on 2 cores took 2.4x longer than 1 without this). Returns the thread limit, which
    must stay alive as long as the process."""
    from threadpoolctl import threadpool_limits

    _die_with_parent(parent)
    return threadpool_limits(limits=1)


def _die_with_parent(parent: int) -> None:
    """A worker whose parent (pid ``parent``) is killed stops at once instead of writing on: Linux delivers SIGKILL
    when the parent dies (``PR_SET_PDEATHSIG``); elsewhere a watchdog thread notices the parent is gone."""
    import ctypes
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


def _serve(conn: Connection, fn: Callable, initializer: Callable | None, initargs: tuple) -> None:
    """A worker's loop: ``(index, item)`` in, ``("ok" | "error", index, value)`` out, until None or EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops the workers
    try:
        if initializer is not None:
            initializer(*initargs)
    except BaseException as exc:  # noqa: BLE001  (the parent raises it: no worker can work)
        _send(conn, ("init", -1, exc, traceback.format_exc()))
        return
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        index, item = task
        try:
            _send(conn, ("ok", index, fn(item), None))
        except BaseException as exc:  # noqa: BLE001  (raised in the parent, as a loop would)
            _send(conn, ("error", index, exc, traceback.format_exc()))


def _send(conn: Connection, message: tuple) -> None:
    try:
        conn.send(message)
    except Exception as exc:  # noqa: BLE001  (a result or exception that does not pickle)
        conn.send(("error", message[1], RuntimeError(f"{type(exc).__name__}: {exc}"), traceback.format_exc()))


@dataclass
class _Slot:
    process: Any
    conn: Connection
    held: tuple[int, Any] | None = None  # (index, item) the worker is processing


def map_in_processes(fn: Callable, items: list, workers: int, initializer: Callable | None = None,
                     initargs: tuple = ()) -> Iterator[tuple[Any, Any]]:
    """``(item, fn(item))`` as items finish in ``workers`` spawned processes (each first runs
    ``initializer(*initargs)``); ``(item, WorkerDied)`` for an item whose worker died.

    Raises:
        Exception: what ``fn`` or ``initializer`` raised in a worker; the other workers are stopped.
    """
    ctx = multiprocessing.get_context("spawn")  # not fork: the parent may hold OpenMP/BLAS pools a child inherits
    todo = deque(enumerate(items))
    slots: list[_Slot] = []
    clean = False
    try:
        while todo or any(s.held is not None for s in slots):
            while len(slots) < min(workers, len(todo) + sum(s.held is not None for s in slots)):
                here, there = ctx.Pipe()
                process = ctx.Process(target=_serve, args=(there, fn, initializer, initargs))  # may have children
                process.start()
                there.close()
                slots.append(_Slot(process, here))
            for slot in slots:
                if slot.held is None and todo:
                    slot.held = todo.popleft()
                    try:
                        slot.conn.send(slot.held)
                    except OSError:  # died before it read its item: the sentinel says so below
                        pass
            wait([s.conn for s in slots] + [s.process.sentinel for s in slots])
            for slot in list(slots):
                while slot.conn.poll():  # a result sent just before dying counts
                    try:
                        kind, index, value, tb = slot.conn.recv()
                    except (EOFError, OSError):
                        break
                    if kind != "ok":
                        log.debug("worker traceback:\n%s", tb)
                        raise value
                    yield items[index], value
                    slot.held = None
                if not slot.process.is_alive():
                    slot.process.join()
                    slots.remove(slot)
                    slot.conn.close()
                    if slot.held is not None:
                        reason = death_reason(slot.process.exitcode)
                        log.warning("%s while processing %s; the other items go on", reason,
                                    getattr(slot.held[1], "name", slot.held[1]))
                        yield slot.held[1], WorkerDied(reason)
        clean = True
    finally:
        for slot in slots:
            try:
                slot.conn.send(None)
            except OSError:
                pass
        for slot in slots:
            slot.process.join(timeout=5 if clean else 0)
            if slot.process.is_alive():
                slot.process.terminate()
                slot.process.join()
            slot.conn.close()
