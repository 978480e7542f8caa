"""Precomputed 2D detections: the ``file`` seeker and its schema.

A detections file is JSON Lines (one record per line) or a JSON list of records (or ``{"detections": [...]}``)::

    {"frame": "<sample token or KITTI frame id>", "camera": "CAM_FRONT", "box": [x1, y1, x2, y2],
     "score": 0.87, "label": "traffic cone",
     "mask": {"size": [900, 1600], "counts": "<COCO run-length encoding>"}}      # "mask" is optional

``sample_token`` is accepted for ``frame`` and ``bbox`` for ``box``. Boxes are pixels in the full image; scores lie in
[0, 1]; labels are free text matched to the requested classes (``traffic cone`` -> ``traffic_cone``). Every record
is validated when the file is read: a bad record is an error naming the file, the line and the problem.
Boxes reaching outside the image are clipped to it; boxes wholly outside are dropped with a logged count.

A folder is what a 2D detector run on KITTI writes: ``<frame>.txt`` per frame in the KITTI label format with a score
column (``type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y score``; only the type, the 2D box and the
score are read, a missing score is 1, ``DontCare`` lines are skipped), for the frame's camera (its only one, on KITTI:
``image_2``, or the right camera of a KITTI tracking frame that has only that).
"""
from __future__ import annotations

import json
import logging
from collections import defaultdict
from pathlib import Path

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.errors import DataError
from hqov3d.seeker.labels import resolve_label
from hqov3d.seeker.rle import check_rle, decode_rle
from hqov3d.seeker.types import Detection2D

log = logging.getLogger(__name__)

#: Most detections kept for one camera image of a frame (real detectors give tens to hundreds); beyond it only the
#: best-scoring are kept (ties in file order), with a warning.
MAX_DETECTIONS_PER_CAMERA = 10000


def _kitti_folder_records(folder: Path) -> list[tuple[int, object]]:
    """The records of a folder of KITTI-format detection files (see the module docstring); one line = one record,
    numbered over the folder's files in name order."""
    out, n = [], 0
    for path in sorted(folder.glob("*.txt")):
        try:
            text = path.read_bytes().decode("utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise DataError(f"cannot read the detections file ({exc})", path) from None
        for line_no, line in enumerate(text.splitlines(), 1):
            fields = line.split()
            if not fields or fields[0] == "DontCare":
                continue
            n += 1
            if len(fields) not in (15, 16):
                raise DataError(f"line {line_no}: {len(fields)} fields, expected 15 or 16 (KITTI label format with "
                                "a score)", path)
            try:
                box, score = [float(v) for v in fields[4:8]], float(fields[15]) if len(fields) == 16 else 1.0
            except ValueError as exc:
                raise DataError(f"line {line_no}: {exc}", path) from None
            out.append((n, {"frame": path.stem, "camera": None, "box": box, "score": score, "label": fields[0]}))
    if not out and not any(folder.glob("*.txt")):
        raise DataError("a detections folder holds <frame>.txt files (KITTI label format with a score); this has "
                        "none", folder)
    return out


def _records(path: Path) -> list[tuple[int, object]]:
    if path.is_dir():
        return _kitti_folder_records(path)
    if not path.is_file():
        raise DataError("detections file does not exist", path)
    text = path.read_text()
    stripped = text.lstrip()
    if not stripped:
        return []
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        data = None
        if stripped[0] != "{":
            raise DataError(f"not valid JSON: {exc}", path) from exc
    if data is not None and not (isinstance(data, dict) and "detections" not in data):
        if isinstance(data, dict):
            data = data["detections"]
        if not isinstance(data, list):
            raise DataError("expected a list of detection records", path)
        return list(enumerate(data, 1))
    # JSON Lines (a single-line file of one record parses as JSON too and lands here)
    out = []
    for line_no, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append((line_no, json.loads(line)))
        except json.JSONDecodeError as exc:
            raise DataError(f"line {line_no}: not valid JSON: {exc}", path) from exc
    return out


def validate_record(rec: object) -> tuple[dict | None, str | None]:
    """Normalise one record; returns (record, None) or (None, problem)."""
    if not isinstance(rec, dict):
        return None, "record is not an object"
    frame = rec.get("frame", rec.get("sample_token"))
    box = rec.get("box", rec.get("bbox"))
    missing = [k for k, v in (("frame", frame), ("box", box), ("score", rec.get("score")),
                              ("label", rec.get("label"))) if v is None]
    if "camera" not in rec:
        missing.insert(1, "camera")
    if missing:
        return None, f"missing {', '.join(missing)}"
    camera_ok = rec["camera"] is None or isinstance(rec["camera"], str)  # None: the frame's one camera (a folder)
    if not camera_ok or not isinstance(rec["label"], str) or not str(frame):
        return None, "camera and label must be strings"
    try:
        box = np.asarray(box, dtype=np.float64)
        score = float(rec["score"])
    except (TypeError, ValueError):
        return None, "box must be 4 numbers and score a number"
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        return None, f"box must be 4 finite numbers [x1, y1, x2, y2], got {rec.get('box', rec.get('bbox'))}"
    if not (box[2] > box[0] and box[3] > box[1]):
        return None, f"box has no area (x2 <= x1 or y2 <= y1): {box.tolist()}"
    if not (0.0 <= score <= 1.0) or not np.isfinite(score):
        return None, f"score must lie in [0, 1], got {score}"
    mask = rec.get("mask")
    if mask is not None:
        problem = check_rle(mask)
        if problem:
            return None, problem
    return {"frame": str(frame), "camera": rec["camera"], "box2d": box, "score": score, "label": rec["label"],
            "mask": mask}, None


def load_detections(path: Path, skip_invalid: bool = False) -> dict[str, list[dict]]:
    """Read and validate a detections file; records grouped by frame id (in file order).

    Beyond ``MAX_DETECTIONS_PER_CAMERA`` records for one (frame, camera) only the best-scoring are kept (ties in
    file order), with one warning per image naming it and the number dropped.

    Raises:
        DataError: unreadable file or invalid records (the first 20 problems listed), unless ``skip_invalid``,
            which logs and drops them.
    """
    valid: list[dict] = []
    problems, bad = [], 0
    for line_no, raw in _records(path):
        rec, problem = validate_record(raw)
        if problem:
            bad += 1
            if len(problems) < 20:  # an absurd file could hold millions: keep the first few messages only
                problems.append(f"record {line_no}: {problem}")
            continue
        valid.append(rec)
    if bad:
        if not skip_invalid:
            shown = "; ".join(problems) + (f"; ... {bad - len(problems)} more" if bad > len(problems) else "")
            raise DataError(f"{bad} invalid detection records: {shown}", path)
        log.warning("%s: skipped %d invalid detection records (first: %s)", path, bad, problems[0])
    keep = _capped(path, valid)
    grouped: dict[str, list[dict]] = defaultdict(list)
    for i, rec in enumerate(valid):
        if keep is None or keep[i]:
            grouped[rec["frame"]].append(rec)
    if not grouped:
        log.warning("%s: no detections", path)
    return dict(grouped)


def _capped(path: Path, records: list[dict]) -> np.ndarray | None:
    """Which records to keep under ``MAX_DETECTIONS_PER_CAMERA`` (None: all), warning once per capped image."""
    by_image: dict[tuple[str, str], list[int]] = defaultdict(list)
    for i, rec in enumerate(records):
        by_image[rec["frame"], rec["camera"]].append(i)
    keep = None
    for (frame, camera), idx in by_image.items():
        if len(idx) <= MAX_DETECTIONS_PER_CAMERA:
            continue
        if keep is None:
            keep = np.ones(len(records), dtype=bool)
        scores = np.array([records[i]["score"] for i in idx])
        order = np.argsort(-scores, kind="stable")
        keep[np.asarray(idx)[order[MAX_DETECTIONS_PER_CAMERA:]]] = False
        log.warning("%s: frame %s camera %s: %d detections, more than the limit of %d per camera; keeping the %d "
                    "best-scoring, dropping %d", path, frame, camera, len(idx), MAX_DETECTIONS_PER_CAMERA,
                    MAX_DETECTIONS_PER_CAMERA, len(idx) - MAX_DETECTIONS_PER_CAMERA)
    return keep


class FileSeeker:
    """Detections read from a file (see module docstring)."""

    def __init__(self, path: Path, score_threshold: float = 0.0, min_box_pixels: float = 4.0,
                 skip_invalid: bool = False):
        self.path = path
        self.by_frame = load_detections(path, skip_invalid)
        self.score_threshold = score_threshold
        self.min_box_pixels = min_box_pixels
        self._warned: set = set()

    def detect(self, frame: Frame, classes: dict[str, str]) -> list[Detection2D]:
        out = []
        dropped = 0
        records = self.by_frame.get(frame.frame_id, [])
        low = sum(rec["score"] < self.score_threshold for rec in records)
        if low and "score" not in self._warned:  # said once: a threshold is a choice, not a silent cut
            log.info("%s: detections scoring below seeker.score_threshold = %.2f are left out (%d in frame %s); "
                     "--set seeker.score_threshold=0 keeps them all (the confidence ranks them for AP)", self.path,
                     self.score_threshold, low, frame.frame_id)
            self._warned.add("score")
        for rec in records:
            if rec["score"] < self.score_threshold:
                continue
            class_name = resolve_label(rec["label"], classes)
            if class_name is None:
                if ("label", rec["label"]) not in self._warned:  # a typo, or a class nobody asked for
                    log.warning("%s: label %r matches none of the requested classes %s; its detections are "
                                "ignored", self.path, rec["label"], sorted(classes))
                    self._warned.add(("label", rec["label"]))
                continue
            camera = rec["camera"]
            if camera is None:  # a KITTI-format folder: the frame's one camera
                if len(frame.cameras) != 1:
                    if "no camera" not in self._warned:
                        log.warning("%s: records without a camera need frames with one camera; frame %s has %s: "
                                    "their detections are skipped", self.path, frame.frame_id,
                                    sorted(frame.cameras) or "none")
                        self._warned.add("no camera")
                    continue
                camera = next(iter(frame.cameras))
            cam = frame.cameras.get(camera)
            if cam is None:
                if rec["camera"] not in self._warned:
                    log.warning("%s: frame %s has no camera %r (it has %s); its detections are skipped",
                                self.path, frame.frame_id, rec["camera"], sorted(frame.cameras))
                    self._warned.add(rec["camera"])
                continue
            w, h = cam.image_size
            box = np.clip(rec["box2d"], 0, [w, h, w, h])
            if min(box[2] - box[0], box[3] - box[1]) < self.min_box_pixels:
                dropped += 1
                continue
            mask = None
            if rec["mask"] is not None:
                try:
                    mask = decode_rle(rec["mask"], box, cam.image_size)
                except (ValueError, TypeError, KeyError) as exc:
                    raise DataError(f"bad mask for camera {camera}: {exc}", self.path, frame.frame_id) from exc
            out.append(Detection2D(camera, box, rec["score"], rec["label"], class_name, mask))
        if dropped:
            log.warning("%s: frame %s: dropped %d detections outside the image or smaller than %.0f px",
                     self.path, frame.frame_id, dropped, self.min_box_pixels)
        return out
