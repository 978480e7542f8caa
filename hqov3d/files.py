"""File writing every package shares: atomic writes and file names made from frame ids."""
from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import time
import weakref
from pathlib import Path
from urllib.parse import quote

#: Temporary files of atomic writes start with this, so a cleanup can never touch anyone else's files.
TEMP_PREFIX = ".hqov3d-"
_MAX_NAME = 200  # bytes; file systems allow 255


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_MODE = 0o666 & ~_umask()  # what open() would give a new file: the user's umask decides, like any tool


def write_atomic(path: str | Path, data: bytes | str) -> None:
    """Write a file so that readers see either the old content or the whole new one, never a part (a full disk
    leaves the old file and no temporary)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{TEMP_PREFIX}{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _MODE)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def safe_name(frame_id: str) -> str:
    """A frame id as a file name, one-to-one: letters, digits and ``-_.`` kept, every other character
    percent-encoded (``a/b`` -> ``a%2Fb``, ``%`` -> ``%25``); a name that would be too long keeps its start and adds
    a digest of the whole id; a leading dot is encoded too (no hidden files)."""
    name = quote(frame_id, safe="-_.")
    if name.startswith("."):
        name = "%2E" + name[1:]
    if len(name.encode()) > _MAX_NAME:
        name = f"{name[:_MAX_NAME - 41]}~{hashlib.sha1(frame_id.encode()).hexdigest()}"
    return name or "%"  # a bare % is no other id's name


def remove_temporaries(folder: str | Path, recursive: bool = True) -> int:
    """Delete the temporaries a killed :func:`write_atomic` left in ``folder`` (and below it); only files named with
    :data:`TEMP_PREFIX` are touched. Returns how many."""
    folder = Path(folder)
    stale = list((folder.rglob if recursive else folder.glob)(f"{TEMP_PREFIX}*.tmp"))
    for path in stale:
        path.unlink(missing_ok=True)
    return len(stale)


#: The file a run holds locked while it owns its output folder (:class:`FolderLock`).
LOCK_NAME = ".hqov3d-lock"
_HELD: weakref.WeakValueDictionary[str, FolderLock] = weakref.WeakValueDictionary()  # this process's locks by folder


class FolderBusy(Exception):
    """Another process holds the folder's lock; ``holder`` is what its lock file says (its pid), or ""."""

    def __init__(self, folder: Path, holder: str) -> None:
        super().__init__(f"{folder} is locked by {holder or 'another process'}")
        self.folder, self.holder = folder, holder


class FolderLock:
    """An exclusive claim of ``folder`` (which must exist) by this process: ``flock`` on :data:`LOCK_NAME`, so the
    kernel drops it when the process dies however it dies (a killed run's lock never blocks the next one). The lock
    file names the holder's pid; :meth:`release` (or this object's end) removes it. A folder this process locked
    before and never released (a run that ended in an error) is taken over: one process runs one command at a time.

    Raises:
        FolderBusy: another process holds the lock.
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder, self.path, self._fd = Path(folder), Path(folder) / LOCK_NAME, -1
        key = str(self.folder.resolve())
        earlier = _HELD.get(key)
        if earlier is not None:
            earlier.release()
        try:
            import fcntl
        except ImportError:  # not POSIX: runs into one folder at once are not kept apart
            logging.getLogger(__name__).warning("no file locks on this platform: %s is not locked", folder)
            return
        for _ in range(10):  # the file we opened may be unlinked by a releasing holder before we lock it
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, _MODE)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = ""
                for _ in range(50):  # the holder writes its pid just after it locks: give it a moment
                    holder = os.pread(fd, 200, 0).decode(errors="replace").strip()
                    if holder:
                        break
                    time.sleep(0.01)
                os.close(fd)
                raise FolderBusy(self.folder, holder) from None
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"pid {os.getpid()}\n".encode())
                self._fd = fd
                _HELD[key] = self
                return
            os.close(fd)
        raise FolderBusy(self.folder, "another process (its lock file keeps changing)")

    def release(self) -> None:
        """Drop the lock and remove its file (idempotent)."""
        if self._fd < 0:
            return
        fd, self._fd = self._fd, -1
        try:
            self.path.unlink(missing_ok=True)  # while still locked: whoever opened it before retries on a new one
        finally:
            os.close(fd)

    def __del__(self) -> None:
        try:
            self.release()
        except Exception:  # noqa: BLE001  (interpreter shutdown, folder gone: the kernel drops the lock anyway)
            pass
