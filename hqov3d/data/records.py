"""The per-frame record every stage writes and reads: ``OUT/frames/<frame id>.json``.

``propose`` writes one :class:`FrameRecord` per frame; ``refine``, ``track``, ``export``, ``evaluate``, ``show``,
``review`` and the denoiser's proposal pairs read them back through this module, and nothing else knows the JSON's
keys. Boxes follow the package's one convention (:mod:`hqov3d.geometry.boxes`): ``[x, y, z_center, l, w, h, yaw]``
in the LiDAR frame. A proposal's evidence is typed (:mod:`hqov3d.data.evidence`).

The file::

    {"frame_id", "fingerprint", "method", "status": "ok" | "failed",
     "dataset", "detections", "lidar2global": 4x4 | null, "timings_ms": {stage: ms},
     "proposals": [{"box": [7 floats], "name", "score", "provenance": {flat keys of the typed parts}}],
     "skipped": [{view keys..., "reason"}],
     "error", "traceback"}                       # failed records: no boxes, the reason (and a bug's traceback)
"""
from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hqov3d.data.evidence import PART_KEYS, Evidence, Refinement, TrackInfo, View
from hqov3d.errors import DataError
from hqov3d.files import safe_name, write_atomic

STATUSES = ("ok", "failed")


def _rounded(values: dict[str, Any]) -> dict[str, Any]:
    """Top-level floats of a provenance object to 5 decimals (lists keep the rounding their makers chose)."""
    return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in values.items()}


@dataclass
class Proposal:
    """One 3D pseudo-label: a (7,) box in the LiDAR frame, its class, confidence and typed evidence.

    Attributes:
        box: (7,) ``[x, y, z_center, l, w, h, yaw]``.
        name: the class as the user typed it.
        score: the confidence every ranking uses.
        view: the 2D detection it came from; evidence: what its box generator measured; track: its track
            (``hqov3d track``); refinement: the ACA denoiser's step; diagnostics: free-form extras (read by nothing).
    """

    box: np.ndarray
    name: str
    score: float
    view: View | None = None
    evidence: Evidence | None = None
    track: TrackInfo | None = None
    refinement: Refinement | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def provenance(self) -> dict[str, Any]:
        """Every part's keys as one flat object (what the record file holds; see :mod:`hqov3d.data.evidence`)."""
        out: dict[str, Any] = {}
        for part in (self.view, self.evidence, self.track, self.refinement):
            if part is not None:
                out.update(part.to_json())
        out.update(self.diagnostics)
        return _rounded(out)

    def copy(self) -> Proposal:
        """A deep copy (box, parts and diagnostics)."""
        return copy.deepcopy(self)

    def evolve(self, **changes: Any) -> Proposal:
        """A copy with ``changes`` (``box``, ``name``, ``score``, a part...)."""
        return dataclasses.replace(self.copy(), **changes)

    def to_json(self) -> dict:
        """JSON-ready dict; box and provenance floats to 5 decimals, the score to 6 (ranking needs its ties)."""
        return {"box": [round(float(v), 5) for v in self.box], "name": self.name, "score": round(float(self.score), 6),
                "provenance": self.provenance()}

    @classmethod
    def from_json(cls, data: dict) -> Proposal:
        prov = dict(data.get("provenance") or {})
        return cls(np.asarray(data["box"], dtype=np.float64).reshape(7), str(data["name"]), float(data["score"]),
                   View.from_json(prov), Evidence.from_json(prov), TrackInfo.from_json(prov),
                   Refinement.from_json(prov), {k: v for k, v in prov.items() if k not in PART_KEYS})


@dataclass
class SkippedDetection:
    """A detection that gave no box: its 2D view and why."""

    view: View
    reason: str

    def to_json(self) -> dict:
        return {**self.view.to_json(), "reason": self.reason}

    @classmethod
    def from_json(cls, data: dict) -> SkippedDetection:
        return cls(View.from_json(data) or View(), str(data.get("reason", "")))


@dataclass
class FrameRecord:
    """What a run did with one frame.

    Attributes:
        frame_id: the dataset's frame id / sample token.
        fingerprint: the run's configuration fingerprint (a record of another configuration is not resumed).
        method: ``imcv``, ``baseline``, ``imcv+aca``...
        status: ``ok``, or ``failed`` with ``error`` (and ``traceback`` where it was a bug, not bad input).
        proposals: the frame's boxes.
        lidar2global: (4, 4) pose of the LiDAR frame, where the dataset has one.
        skipped: detections that gave no box.
        timings_ms: milliseconds per stage.
    """

    frame_id: str
    fingerprint: str
    method: str
    status: str = "ok"
    dataset: str | None = None
    detections: int = 0
    lidar2global: np.ndarray | None = None
    proposals: list[Proposal] = field(default_factory=list)
    skipped: list[SkippedDetection] = field(default_factory=list)
    timings_ms: dict[str, float] = field(default_factory=dict)
    error: str | None = None
    traceback: str | None = None

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def boxes(self) -> np.ndarray:
        """(N, 7) boxes of the proposals."""
        return np.array([p.box for p in self.proposals], dtype=np.float64).reshape(-1, 7)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.proposals)

    @property
    def scores(self) -> np.ndarray:
        """(N,) confidences of the proposals."""
        return np.array([p.score for p in self.proposals], dtype=np.float64)

    def fail(self, error: str, traceback: str | None = None) -> None:
        """Mark the frame failed (its proposals, if any, are dropped)."""
        self.status, self.error, self.traceback, self.proposals = "failed", error, traceback, []

    def to_json(self) -> dict:
        out = {"frame_id": self.frame_id, "fingerprint": self.fingerprint, "method": self.method,
               "status": self.status}
        if self.ok:
            out.update(dataset=self.dataset, detections=int(self.detections),
                       lidar2global=None if self.lidar2global is None else np.asarray(self.lidar2global).tolist(),
                       proposals=[p.to_json() for p in self.proposals], skipped=[s.to_json() for s in self.skipped],
                       timings_ms={k: round(float(v), 3) for k, v in self.timings_ms.items()})
        else:
            out["error"] = self.error
            if self.traceback:
                out["traceback"] = self.traceback
        return out

    @classmethod
    def from_json(cls, data: dict) -> FrameRecord:
        pose = data.get("lidar2global")
        return cls(frame_id=str(data["frame_id"]), fingerprint=str(data.get("fingerprint", "")),
                   method=str(data.get("method", "?")), status=data.get("status", "ok"), dataset=data.get("dataset"),
                   detections=int(data.get("detections", 0)),
                   lidar2global=None if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4),
                   proposals=[Proposal.from_json(p) for p in data.get("proposals") or []],
                   skipped=[SkippedDetection.from_json(s) for s in data.get("skipped") or []],
                   timings_ms=dict(data.get("timings_ms") or {}), error=data.get("error"),
                   traceback=data.get("traceback"))

    def write(self, out: str | Path) -> dict:
        """Write atomically to ``out/frames/<frame id>.json`` (a killed run leaves no partial file); returns what was
        written (:meth:`to_json`)."""
        data = self.to_json()
        write_atomic(record_path(out, self.frame_id), json.dumps(data))
        return data


def record_path(out: str | Path, frame_id: str) -> Path:
    """Where a run in ``out`` keeps the record of frame ``frame_id``."""
    return Path(out) / "frames" / f"{safe_name(frame_id)}.json"


def read_record(out: str | Path, frame_id: str) -> FrameRecord | None:
    """The record of ``frame_id`` in run folder ``out``; None where there is none, it is unreadable (a killed
    writer, a hand edit) or it belongs to another frame id."""
    try:
        rec = FrameRecord.from_json(json.loads(record_path(out, frame_id).read_text()))
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return None
    return rec if rec.frame_id == frame_id else None


def read_records(out: str | Path) -> dict[str, FrameRecord]:
    """Every record of run folder ``out``, by frame id (in file-name order).

    Raises:
        DataError: a record file that is not a record.
    """
    records = {}
    for path in sorted((Path(out) / "frames").glob("*.json")):
        try:
            rec = FrameRecord.from_json(json.loads(path.read_text()))
        except (OSError, ValueError, KeyError, TypeError, RecursionError) as exc:
            raise DataError(f"not a frame record ({type(exc).__name__}: {exc})", path) from exc
        records[rec.frame_id] = rec
    return records


def records_from_nuscenes_results(path: str | Path, dataset, frame_ids: list[str] | None = None) -> dict[str,
                                                                                                       FrameRecord]:
    """Records (LiDAR-frame boxes, nuScenes class names) from a nuScenes results JSON, through the dataset's
    poses: of ``frame_ids``, or of every sample, which the file must then all hold (the devkit's rule).

    Raises:
        DataError: not a results file, samples missing or unknown, or a dataset without poses.
    """
    from hqov3d.data.label_files import nuscenes_results_in_lidar, read_nuscenes_results

    results = read_nuscenes_results(path)
    known = set(dataset.frame_ids())
    if frame_ids is None:
        missing = known - set(results)
        if missing:
            raise DataError(f"results miss {len(missing)} of the dataset's {len(known)} samples (e.g. "
                            f"{sorted(missing)[:3]}); the nuScenes evaluation needs every sample", path)
        frame_ids = list(results)
    records = {}
    for token in frame_ids:
        if token not in known:
            raise DataError(f"results hold sample {token}, which is not in {dataset.root}", path)
        pose = dataset.lidar2global(token)
        if pose is None:
            raise DataError("a results JSON needs a dataset with poses; pass the propose output folder", path)
        boxes, names, scores = nuscenes_results_in_lidar(results.get(token, []), pose)
        records[token] = FrameRecord(token, "", "results", lidar2global=np.asarray(pose),
                                     proposals=[Proposal(b, n, s) for b, n, s in zip(boxes, names, scores)])
    return records


def load_predictions(source: str | Path, dataset, frame_ids: list[str] | None = None) -> dict[str, FrameRecord]:
    """The records of a run folder, or of a nuScenes results JSON (through ``dataset``'s poses): the one way every
    command reads "PRED" (``evaluate``, ``show``). ``frame_ids``: only these (a results file then needs only them).

    Raises:
        DataError: neither a run folder nor a results file; a results file the dataset cannot place.
    """
    source = Path(source)
    if source.is_dir():
        records = read_records(source)
        return records if frame_ids is None else {f: records[f] for f in frame_ids if f in records}
    if source.is_file():
        return records_from_nuscenes_results(source, dataset, frame_ids)
    raise DataError("predictions must be a propose/refine/track output folder or a nuScenes results JSON", source)
