"""File writing every package shares: atomic writes and file names made from frame ids."""
from __future__ import annotations

import hashlib
import os
import tempfile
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
