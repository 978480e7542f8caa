"""The per-frame record every stage writes and reads: ``OUT/frames/<frame id>.json``.

``propose`` writes one :class:`FrameRecord` per frame; ``refine``, ``export``, ``evaluate``, ``show`` and the
denoiser's proposal pairs read them back through this module, and nothing else knows the JSON's keys. Boxes follow
the package's one convention (:mod:`hqov3d.geometry.boxes`): ``[x, y, z_center, l, w, h, yaw]`` in the LiDAR frame.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hqov3d.errors import DataError
from hqov3d.files import safe_name, write_atomic

STATUSES = ("ok", "failed")


@dataclass
class Proposal:
    """One 3D pseudo-label: a (7,) box in the LiDAR frame, its class, confidence and provenance (the evidence it
    came from: 2D box, camera, S_geo, S_pts, S_IoU, clusters merged, refinement before/after...)."""

    box: np.ndarray
    name: str
    score: float
    provenance: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """JSON-ready dict; box and provenance floats to 5 decimals, the score to 6 (ranking needs its ties)."""
        return {"box": [round(float(v), 5) for v in self.box], "name": self.name, "score": round(float(self.score), 6),
                "provenance": {k: (round(v, 5) if isinstance(v, float) else v) for k, v in self.provenance.items()}}

    @classmethod
    def from_json(cls, data: dict) -> Proposal:
        return cls(np.asarray(data["box"], dtype=np.float64).reshape(7), str(data["name"]), float(data["score"]),
                   dict(data.get("provenance", {})))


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
        skipped: detections that gave no box, each with its 2D provenance and ``reason``.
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
    skipped: list[dict] = field(default_factory=list)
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
                       proposals=[p.to_json() for p in self.proposals], skipped=self.skipped,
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
                   skipped=list(data.get("skipped") or []), timings_ms=dict(data.get("timings_ms") or {}),
                   error=data.get("error"), traceback=data.get("traceback"))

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
    except (OSError, ValueError, KeyError, TypeError):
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
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise DataError(f"not a frame record ({type(exc).__name__}: {exc})", path) from exc
        records[rec.frame_id] = rec
    return records


def read_run_summary(out: str | Path, what: str = "a propose/refine output folder") -> dict:
    """The ``summary.json`` of a run folder.

    Raises:
        DataError: ``out`` holds none (it is not a run folder).
    """
    path = Path(out) / "summary.json"
    if not path.is_file():
        raise DataError(f"not {what} (no summary.json)", out)
    return json.loads(path.read_text())


def records_from_nuscenes_results(path: str | Path, dataset, frame_ids: list[str] | None = None) -> dict[str,
                                                                                                       FrameRecord]:
    """Records (LiDAR-frame boxes, nuScenes class names) from a nuScenes results JSON, through the dataset's
    poses: of ``frame_ids``, or of every sample, which the file must then all hold (the devkit's rule).

    Raises:
        DataError: not a results file, samples missing or unknown, or a dataset without poses.
    """
    from nuscenes.utils.data_classes import Box
    from pyquaternion import Quaternion

    from hqov3d.geometry.box_conversions import boxes_from_nuscenes
    from hqov3d.geometry.transforms import invert_rigid

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read a results JSON: {exc}", path) from exc
    if not isinstance(data, dict) or "results" not in data:
        raise DataError("not a nuScenes results file (no 'results')", path)
    known = set(dataset.frame_ids())
    if frame_ids is None:
        missing = known - set(data["results"])
        if missing:
            raise DataError(f"results miss {len(missing)} of the dataset's {len(known)} samples (e.g. "
                            f"{sorted(missing)[:3]}); the nuScenes evaluation needs every sample", path)
        frame_ids = list(data["results"])
    records = {}
    for token in frame_ids:
        if token not in known:
            raise DataError(f"results hold sample {token}, which is not in {dataset.root}", path)
        pose = dataset.lidar2global(token)
        if pose is None:
            raise DataError("a results JSON needs a dataset with poses; pass the propose output folder", path)
        entries = data["results"].get(token, [])
        boxes = boxes_from_nuscenes([Box(e["translation"], e["size"], Quaternion(e["rotation"])) for e in entries],
                                    invert_rigid(pose)).reshape(-1, 7)
        records[token] = FrameRecord(token, "", "results", lidar2global=np.asarray(pose), proposals=[
            Proposal(b, e["detection_name"], float(e["detection_score"])) for b, e in zip(boxes, entries)])
    return records
