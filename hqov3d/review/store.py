"""The decisions file of a review folder on disk: its revision, and copies kept before anything replaces it.

A reviewer's decisions are never deleted or replaced without a copy. The server saves only over the revision the
page loaded (:func:`revision`, a digest of the file's bytes, so a hand edit counts as a change too), and a file that
no longer fits the folder's run (another run's decisions after ``review --overwrite``, or an unreadable file) is
first kept as ``decisions.<time>.json`` (:func:`keep_copy`).
"""
from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path

from hqov3d.data.io import read_json
from hqov3d.data.records import FrameRecord
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.review.decisions import parse_decisions

log = logging.getLogger(__name__)
DECISIONS = "decisions.json"
#: The revision of a folder with no decisions file yet.
NO_FILE = "none"


def digest(raw: bytes) -> str:
    """The revision of a decisions file holding ``raw``."""
    return hashlib.sha256(raw).hexdigest()[:20]


def revision(path: Path) -> str:
    """The revision of decisions file ``path``: a digest of its bytes (:data:`NO_FILE` when there is none)."""
    try:
        return digest(path.read_bytes())
    except FileNotFoundError:
        return NO_FILE


def keep_copy(path: Path, move: bool = False) -> Path:
    """Copy (or ``move``) decisions file ``path`` to a new ``decisions.<YYYYmmdd-HHMMSS>[-n].json`` beside it;
    returns the copy's path. The copy is written atomically before the original is removed."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    target, n = path.with_name(f"{path.stem}.{stamp}.json"), 1
    while target.exists():
        target, n = path.with_name(f"{path.stem}.{stamp}-{n}.json"), n + 1
    write_atomic(target, path.read_bytes())
    if move:
        path.unlink()
    return target


def unfit_reason(path: Path, records: dict[str, FrameRecord], classes: list[str] | None,
                 fingerprint: str | None) -> str | None:
    """Why decisions file ``path`` does not fit the run (None: it fits, or there is no file)."""
    if not path.is_file():
        return None
    try:
        parse_decisions(read_json(path, "decisions file"), records, classes, fingerprint, str(path))
    except DataError as exc:
        return exc.reason
    return None


def set_aside_unfit(folder: Path, records: dict[str, FrameRecord], classes: list[str] | None,
                    fingerprint: str | None) -> Path | None:
    """Move ``folder/decisions.json`` to a dated copy when it does not fit the run the folder is now built for
    (a page rebuilt with ``--overwrite`` for another run, or for the run redone); returns the copy's path."""
    path = folder / DECISIONS
    reason = unfit_reason(path, records, classes, fingerprint)
    if reason is None:
        if path.is_file():
            log.info("kept %s: its decisions fit this run", path)
        return None
    kept = keep_copy(path, move=True)
    log.warning("%s does not fit this run (%s); kept it as %s (nothing is deleted)", path, reason, kept.name)
    return kept
