"""A reviewer's decisions on a run's pseudo-labels: the versioned JSON the review page saves, read back with
validation, and applied to records (``export --decisions``, ``evaluate --decisions``).

The file::

    {"schema": "hqov3d-review-decisions", "version": 1,
     "run": {"fingerprint": "<the run's summary fingerprint>", "path": "<run folder, for people>"},
     "decisions": {"<frame id>": {"<proposal key>": {"action": "accept" | "reject",
                                                    "name": "<new class>",        # optional
                                                    "yaw_offset": 0 | 90 | 180 | 270}}}}  # optional, degrees

A proposal's key is ``"<index in its frame record>:<8 hex digits>"``, the digits a hash of its class and box
(:func:`proposal_key`), so a decisions file made on another run (or a run that changed since) is refused rather than
applied to the wrong boxes. A class change or a yaw nudge implies ``accept``. Proposals without a decision are
unreviewed and stay as they are.
"""
from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hqov3d.data.io import read_json
from hqov3d.data.records import FrameRecord, Proposal, read_records
from hqov3d.data.run_summary import read_run_summary
from hqov3d.errors import DataError
from hqov3d.geometry.boxes import wrap_angle

SCHEMA = "hqov3d-review-decisions"
VERSION = 1
ACTIONS = ("accept", "reject")
YAW_OFFSETS = (0, 90, 180, 270)


def proposal_key(index: int, proposal: Proposal) -> str:
    """The stable key of the ``index``-th proposal of a frame record: index + a hash of its class and (7,) box."""
    text = proposal.name + "|" + ",".join(f"{float(v):.3f}" for v in proposal.box)
    return f"{index}:{hashlib.sha1(text.encode()).hexdigest()[:8]}"


@dataclass(frozen=True)
class Decision:
    """What the reviewer decided for one proposal."""

    action: str
    name: str | None = None
    yaw_offset: int = 0

    def to_json(self) -> dict:
        out: dict = {"action": self.action}
        if self.name is not None:
            out["name"] = self.name
        if self.yaw_offset:
            out["yaw_offset"] = self.yaw_offset
        return out


@dataclass
class Decisions:
    """Validated decisions: frame id -> proposal key -> :class:`Decision`."""

    frames: dict[str, dict[str, Decision]] = field(default_factory=dict)
    fingerprint: str | None = None
    source: str = ""

    def counts(self) -> dict[str, int]:
        """How many proposals were accepted (unchanged), rejected, given another class, turned."""
        all_ = [d for f in self.frames.values() for d in f.values()]
        return {"reviewed": len(all_), "accepted": sum(d.action == "accept" for d in all_),
                "rejected": sum(d.action == "reject" for d in all_),
                "class_changed": sum(d.action == "accept" and d.name is not None for d in all_),
                "yaw_changed": sum(d.action == "accept" and d.yaw_offset != 0 for d in all_)}

    def to_json(self, run_path: str = "") -> dict:
        return {"schema": SCHEMA, "version": VERSION, "run": {"fingerprint": self.fingerprint, "path": run_path},
                "decisions": {f: {k: d.to_json() for k, d in ds.items()} for f, ds in self.frames.items()}}


def parse_decisions(data: object, records: dict[str, FrameRecord], classes: list[str] | None,
                    fingerprint: str | None, source: str = "decisions") -> Decisions:
    """Validate the decoded JSON ``data`` against a run's ``records`` (by frame id) and class list.

    Raises:
        DataError: naming ``source`` and the frame: another schema or version, another run, an unknown frame or
            proposal key, an unknown action or class, a yaw offset other than 0/90/180/270.
    """
    def fail(reason: str, frame: str | None = None) -> DataError:
        return DataError(reason, source, frame)

    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise fail(f"not a review decisions file (its 'schema' must be {SCHEMA!r})")
    if data.get("version") != VERSION:
        raise fail(f"decisions version {data.get('version')!r}; this hqov3d reads version {VERSION}")
    run = data.get("run") if isinstance(data.get("run"), dict) else {}
    given = run.get("fingerprint")
    if fingerprint and given and given != fingerprint:
        raise fail(f"made for another run (fingerprint {str(given)[:8]}, this run's {fingerprint[:8]}); review "
                   "this run or pass the run the decisions were made on")
    raw = data.get("decisions")
    if not isinstance(raw, dict):
        raise fail("'decisions' must be an object of frame id -> proposal key -> decision")
    out = Decisions(fingerprint=fingerprint or given, source=source)
    for fid, per in raw.items():
        rec = records.get(fid)
        if rec is None:
            raise fail("the run has no record of this frame: a decisions file of another run?", fid)
        if not isinstance(per, dict):
            raise fail("a frame's decisions must be an object of proposal key -> decision", fid)
        keys = {proposal_key(i, p): i for i, p in enumerate(rec.proposals)}
        frame: dict[str, Decision] = {}
        for key, d in per.items():
            if key not in keys:
                raise fail(f"no proposal {key!r} in the run's record (it has {len(rec.proposals)}): the decisions "
                           "were made on another run, or the run changed since", fid)
            frame[key] = _decision(d, classes, lambda r: fail(f"proposal {key}: {r}", fid))
        if frame:
            out.frames[fid] = frame
    return out


def _decision(d: object, classes: list[str] | None, fail) -> Decision:
    if not isinstance(d, dict):
        raise fail("a decision must be an object {action, name?, yaw_offset?}")
    unknown = set(d) - {"action", "name", "yaw_offset"}
    if unknown:
        raise fail(f"unknown keys {sorted(unknown)}")
    action = d.get("action")
    if action not in ACTIONS:
        raise fail(f"action must be one of {ACTIONS}, got {action!r}")
    name = d.get("name")
    if name is not None and (not isinstance(name, str) or (classes is not None and name not in classes)):
        raise fail(f"unknown class {name!r}; the run's classes are {', '.join(classes or [])}")
    yaw = d.get("yaw_offset", 0)
    if isinstance(yaw, bool) or not isinstance(yaw, (int, float)) or float(yaw) not in YAW_OFFSETS:
        raise fail(f"yaw_offset must be one of {YAW_OFFSETS} (degrees), got {yaw!r}")
    return Decision(action, name, int(yaw))


def read_decisions(path: str | Path, records: dict[str, FrameRecord], classes: list[str] | None,
                   fingerprint: str | None) -> Decisions:
    """Read and validate a decisions file (see :func:`parse_decisions`)."""
    return parse_decisions(read_json(path, "decisions file"), records, classes, fingerprint, str(path))


def run_identity(run: str | Path) -> tuple[str | None, list[str] | None]:
    """(fingerprint, classes) of a run folder from its summary (None where it has none)."""
    try:
        summary = read_run_summary(run)
    except DataError:
        return None, None
    return summary.fingerprint, list(summary.classes) or None


def turned(box: np.ndarray, degrees: int) -> np.ndarray:
    """(7,) ``box`` with its yaw turned by ``degrees``, wrapped to [-pi, pi)."""
    out = np.array(box, dtype=np.float64)
    out[6] = wrap_angle(out[6] + np.radians(degrees))
    return out


def apply_decisions(record: FrameRecord, decisions: Decisions | None) -> tuple[FrameRecord, list[bool]]:
    """The record as reviewed: rejected proposals dropped, class and yaw edits applied; and per kept proposal
    whether a reviewer looked at it (accepted or edited). ``record`` itself is not changed."""
    per = (decisions.frames.get(record.frame_id) if decisions else None) or {}
    kept, reviewed = [], []
    for i, p in enumerate(record.proposals):
        d = per.get(proposal_key(i, p))
        if d is not None and d.action == "reject":
            continue
        if d is not None:
            p = p.evolve(box=turned(p.box, d.yaw_offset) if d.yaw_offset else p.box.copy(), name=d.name or p.name,
                         diagnostics={**p.diagnostics, "review": d.to_json()})
        kept.append(p)
        reviewed.append(d is not None)
    return dataclasses.replace(record, proposals=kept), reviewed


def load_run_decisions(path: str | Path | None, predictions: Path) -> Decisions | None:
    """The validated decisions file for run folder ``predictions`` (None when no file is given)."""
    if path is None:
        return None
    if not predictions.is_dir():
        raise DataError("--decisions needs the run folder the page was built from, not a results file", predictions)
    fingerprint, classes = run_identity(predictions)
    return read_decisions(path, read_records(predictions), classes, fingerprint)
