"""A reviewer's decisions on a run's pseudo-labels: the versioned JSON the review page saves, read back with
validation, and applied to records (``export --decisions``, ``evaluate --decisions``).

The file (version 2; version 1 files, without ``tracks`` and ``box``, are still read)::

    {"schema": "hqov3d-review-decisions", "version": 2,
     "run": {"fingerprint": "<the run's summary fingerprint>", "path": "<run folder, for people>"},
     "decisions": {"<frame id>": {"<proposal key>": {"action": "accept" | "reject",
                                                    "name": "<new class>",                 # optional
                                                    "yaw_offset": 0 | 90 | 180 | 270,      # optional, degrees
                                                    "box": [x, y, z, l, w, h, yaw]}}},     # optional: edited by hand
     "tracks": {"<track id>": {"action": ..., "name": ..., "yaw_offset": ...,
                               "size": [l, w, h]}}}                                         # optional: one size

A proposal's key is ``"<index in its frame record>:<8 hex digits>"``, the digits a hash of its class and box
(:func:`proposal_key`), so a decisions file made on another run (or a run that changed since) is refused rather than
applied to the wrong boxes. A track id is a ``track_id`` of ``hqov3d track`` (``<sequence>:<n>``). A track's
decision applies to every box of the track; a proposal's own decision, where it has one, replaces its track's for
that box. A class change, a yaw nudge, an edited box or size imply ``accept``. Boxes are in the frame's LiDAR frame
(``[x, y, z_center, l, w, h, yaw]``). Proposals without a decision (own or track's) stay as they are.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hqov3d.data.io import read_json
from hqov3d.data.records import FrameRecord, Proposal, read_records
from hqov3d.data.run_summary import read_run_summary
from hqov3d.errors import DataError
from hqov3d.geometry.boxes import wrap_angle

SCHEMA = "hqov3d-review-decisions"
VERSION = 2
READS = (1, 2)
ACTIONS = ("accept", "reject")
YAW_OFFSETS = (0, 90, 180, 270)
MAX_EXTENT = 100.0  # metres: a longer box edge is a slip of the hand, not an object
MAX_RANGE = 1000.0  # metres: the farthest centre an edited box may have
MIN_EXTENT = 0.01  # metres
_KEYS = {1: {"action", "name", "yaw_offset"}, 2: {"action", "name", "yaw_offset", "box"}}
_TRACK_KEYS = {"action", "name", "yaw_offset", "size"}


def proposal_key(index: int, proposal: Proposal) -> str:
    """The stable key of the ``index``-th proposal of a frame record: index + a hash of its class and (7,) box."""
    text = proposal.name + "|" + ",".join(f"{float(v):.3f}" for v in proposal.box)
    return f"{index}:{hashlib.sha1(text.encode()).hexdigest()[:8]}"


def track_of(proposal: Proposal) -> str | None:
    """The proposal's track id as the decisions file spells it (None: not in a track)."""
    tid = proposal.track.track_id if proposal.track is not None else None
    return None if tid is None else str(tid)


@dataclass(frozen=True)
class Decision:
    """What the reviewer decided for one proposal or one track.

    Attributes:
        box: (7,) the box edited by hand (a proposal's decision only).
        size: (l, w, h) one size for every box of a track (a track's decision only).
    """

    action: str
    name: str | None = None
    yaw_offset: int = 0
    box: tuple[float, ...] | None = None
    size: tuple[float, float, float] | None = None

    def to_json(self) -> dict:
        out: dict = {"action": self.action}
        if self.name is not None:
            out["name"] = self.name
        if self.yaw_offset:
            out["yaw_offset"] = self.yaw_offset
        if self.box is not None:
            out["box"] = list(self.box)
        if self.size is not None:
            out["size"] = list(self.size)
        return out


@dataclass
class Decisions:
    """Validated decisions: frame id -> proposal key -> :class:`Decision`, and track id -> :class:`Decision`."""

    frames: dict[str, dict[str, Decision]] = field(default_factory=dict)
    fingerprint: str | None = None
    source: str = ""
    tracks: dict[str, Decision] = field(default_factory=dict)

    def counts(self) -> dict[str, int]:
        """How many proposals were accepted (unchanged), rejected, given another class, turned, edited by hand; and
        how many tracks were decided, rejected, resized."""
        all_ = [d for f in self.frames.values() for d in f.values()]
        return {"reviewed": len(all_), "accepted": sum(d.action == "accept" for d in all_),
                "rejected": sum(d.action == "reject" for d in all_),
                "class_changed": sum(d.action == "accept" and d.name is not None for d in all_),
                "yaw_changed": sum(d.action == "accept" and d.yaw_offset != 0 for d in all_),
                "box_edited": sum(d.box is not None for d in all_), "tracks": len(self.tracks),
                "tracks_rejected": sum(d.action == "reject" for d in self.tracks.values()),
                "tracks_resized": sum(d.size is not None for d in self.tracks.values())}

    def to_json(self, run_path: str = "") -> dict:
        return {"schema": SCHEMA, "version": VERSION, "run": {"fingerprint": self.fingerprint, "path": run_path},
                "decisions": {f: {k: d.to_json() for k, d in ds.items()} for f, ds in self.frames.items()},
                "tracks": {t: d.to_json() for t, d in self.tracks.items()}}

    def of(self, frame_id: str, index: int, proposal: Proposal) -> tuple[Decision | None, str]:
        """The decision that holds for the ``index``-th proposal of frame ``frame_id`` and whose it is
        (``"proposal"``, ``"track"``, or ``""`` for none): its own, else its track's."""
        own = self.frames.get(frame_id, {}).get(proposal_key(index, proposal))
        if own is not None:
            return own, "proposal"
        tid = track_of(proposal)
        by_track = self.tracks.get(tid) if tid is not None else None
        return (by_track, "track") if by_track is not None else (None, "")


def parse_decisions(data: object, records: dict[str, FrameRecord], classes: list[str] | None,
                    fingerprint: str | None, source: str = "decisions") -> Decisions:
    """Validate the decoded JSON ``data`` against a run's ``records`` (by frame id) and class list.

    Raises:
        DataError: naming ``source`` and the frame or track: another schema or version, another run, an unknown
            frame, proposal key or track, an unknown action or class, a yaw offset other than 0/90/180/270, a box or
            size that is not finite, not positive or absurd.
    """
    def fail(reason: str, frame: str | None = None) -> DataError:
        return DataError(reason, source, frame)

    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise fail(f"not a review decisions file (its 'schema' must be {SCHEMA!r})")
    version = data.get("version")
    if isinstance(version, bool) or version not in READS:
        raise fail(f"decisions version {version!r}; this hqov3d reads versions {', '.join(map(str, READS))}")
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
            frame[key] = _decision(d, classes, _KEYS[version], lambda r: fail(f"proposal {key}: {r}", fid))
        if frame:
            out.frames[fid] = frame
    out.tracks = _tracks(data.get("tracks"), version, records, classes, fail)
    return out


def _tracks(raw: object, version: int, records: dict[str, FrameRecord], classes: list[str] | None,
            fail) -> dict[str, Decision]:
    if raw is None:
        return {}
    if version < 2:
        raise fail("'tracks' are decisions of version 2; this file says version 1")
    if not isinstance(raw, dict):
        raise fail("'tracks' must be an object of track id -> decision")
    known = {t for r in records.values() for p in r.proposals if (t := track_of(p)) is not None}
    tracks = {}
    for tid, d in raw.items():
        if tid not in known:
            raise fail(f"no track {tid!r} in the run ({len(known)} tracks"
                       + ("" if known else "; it is not a tracked run: run hqov3d track first") + ")")
        tracks[tid] = _decision(d, classes, _TRACK_KEYS, lambda r: fail(f"track {tid}: {r}"))
    return tracks


def _numbers(value: object, n: int, what: str, fail) -> tuple[float, ...]:
    if (not isinstance(value, list) or len(value) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise fail(f"{what} must be a list of {n} numbers, got {value!r}"[:200])
    out = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in out):
        raise fail(f"{what} must be finite, got {list(out)}")
    return out


def _extents(values: tuple[float, ...], what: str, fail) -> None:
    if not all(MIN_EXTENT <= v <= MAX_EXTENT for v in values):
        raise fail(f"{what} must be {MIN_EXTENT:g} to {MAX_EXTENT:g} m, got {list(values)}")


def _decision(d: object, classes: list[str] | None, allowed: set[str], fail) -> Decision:
    if not isinstance(d, dict):
        raise fail("a decision must be an object {" + ", ".join(sorted(allowed)) + "}")
    unknown = set(d) - allowed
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
    box = size = None
    if d.get("box") is not None:
        box = _numbers(d["box"], 7, "box [x, y, z, l, w, h, yaw]", fail)
        _extents(box[3:6], "the box's l, w, h", fail)
        if max(abs(v) for v in box[:3]) > MAX_RANGE:
            raise fail(f"the box's centre must be within {MAX_RANGE:g} m, got {list(box[:3])}")
        if yaw:
            raise fail("an edited box carries its own yaw: give 'box' or 'yaw_offset', not both")
        box = box[:6] + (float(wrap_angle(np.float64(box[6]))),)
    if d.get("size") is not None:
        size = _numbers(d["size"], 3, "size [l, w, h]", fail)
        _extents(size, "size", fail)
    if (box is not None or size is not None) and action != "accept":
        raise fail("an edited box or size accepts the box: its action must be 'accept'")
    return Decision(action, name, int(yaw), box, size)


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


def reviewed_box(box: np.ndarray, decision: Decision) -> np.ndarray:
    """(7,) ``box`` as ``decision`` leaves it: the edited box; else turned by its yaw offset and, with a track's
    size, resized about its centre in x and y and standing on the same bottom."""
    if decision.box is not None:
        return np.array(decision.box, dtype=np.float64)
    out = turned(box, decision.yaw_offset) if decision.yaw_offset else np.array(box, dtype=np.float64)
    if decision.size is not None:
        bottom = out[2] - out[5] / 2
        out[3:6] = decision.size
        out[2] = bottom + out[5] / 2
    return out


def apply_decisions(record: FrameRecord, decisions: Decisions | None) -> tuple[FrameRecord, list[bool]]:
    """The record as reviewed: rejected proposals dropped, class, yaw, box and track size edits applied; and per
    kept proposal whether a reviewer decided on it (its own or its track's decision). ``record`` is not changed."""
    kept, reviewed = [], []
    for i, p in enumerate(record.proposals):
        d, by = decisions.of(record.frame_id, i, p) if decisions else (None, "")
        if d is not None and d.action == "reject":
            continue
        if d is not None:
            p = p.evolve(box=reviewed_box(p.box, d), name=d.name or p.name,
                         diagnostics={**p.diagnostics, "review": {**d.to_json(), "by": by}})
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
