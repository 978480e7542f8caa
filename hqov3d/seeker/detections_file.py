"""Precomputed 2D detections: the ``file`` seeker and its schema.

A detections file is JSON Lines (one record per line) or a JSON list of records (or ``{"detections": [...]}``)::

    {"frame": "<sample token or KITTI frame id>", "camera": "CAM_FRONT", "box": [x1, y1, x2, y2],
     "score": 0.87, "label": "traffic cone",
     "mask": {"size": [900, 1600], "counts": "<COCO run-length encoding>"}}      # "mask" is optional

``sample_token`` is accepted for ``frame`` and ``bbox`` for ``box``. Boxes are pixels in the full image; scores lie in
[0, 1]; labels are free text matched to the requested classes (``traffic cone`` -> ``traffic_cone``). Every record
is validated when the file is read: a bad record is an error naming the file, the line and the problem.
Boxes reaching outside the image are clipped to it; boxes wholly outside are dropped with a logged count.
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
from hqov3d.seeker.types import Detection2D

log = logging.getLogger(__name__)


def _records(path: Path) -> list[tuple[int, object]]:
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
    missing = [k for k, v in (("frame", frame), ("camera", rec.get("camera")), ("box", box),
                              ("score", rec.get("score")), ("label", rec.get("label"))) if v is None]
    if missing:
        return None, f"missing {', '.join(missing)}"
    if not isinstance(rec["camera"], str) or not isinstance(rec["label"], str) or not str(frame):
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
    if mask is not None and not (isinstance(mask, dict) and "size" in mask and "counts" in mask):
        return None, "mask must be a COCO RLE object with 'size' and 'counts'"
    return {"frame": str(frame), "camera": rec["camera"], "box": box, "score": score, "label": rec["label"],
            "mask": mask}, None


def load_detections(path: Path, skip_invalid: bool = False) -> dict[str, list[dict]]:
    """Read and validate a detections file; records grouped by frame id.

    Raises:
        DataError: unreadable file or invalid records (all problems listed, up to 20), unless ``skip_invalid``,
            which logs and drops them.
    """
    grouped: dict[str, list[dict]] = defaultdict(list)
    problems = []
    for line_no, raw in _records(path):
        rec, problem = validate_record(raw)
        if problem:
            problems.append(f"record {line_no}: {problem}")
            continue
        grouped[rec["frame"]].append(rec)
    if problems:
        if not skip_invalid:
            shown = "; ".join(problems[:20]) + (f"; ... {len(problems) - 20} more" if len(problems) > 20 else "")
            raise DataError(f"{len(problems)} invalid detection records: {shown}", path)
        log.warning("%s: skipped %d invalid detection records (first: %s)", path, len(problems), problems[0])
    if not grouped:
        log.warning("%s: no detections", path)
    return dict(grouped)


def decode_rle(mask: dict, box: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """COCO RLE -> the (h, w) bool crop of the box (see ``Detection2D.mask``)."""
    from pycocotools import mask as mask_utils

    rle = dict(mask)
    if isinstance(rle["counts"], list):
        rle = mask_utils.frPyObjects(rle, *rle["size"])
    elif isinstance(rle["counts"], str):
        rle["counts"] = rle["counts"].encode()
    full = mask_utils.decode(rle).astype(bool)
    if full.shape != (image_size[1], image_size[0]):
        raise ValueError(f"mask size {full.shape[::-1]} differs from the image size {image_size}")
    x0, y0 = int(np.floor(box[0])), int(np.floor(box[1]))
    return full[y0:int(np.ceil(box[3])), x0:int(np.ceil(box[2]))]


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
        for rec in self.by_frame.get(frame.frame_id, []):
            if rec["score"] < self.score_threshold:
                continue
            class_name = resolve_label(rec["label"], classes)
            if class_name is None:
                if ("label", rec["label"]) not in self._warned:  # a typo, or a class nobody asked for
                    log.warning("%s: label %r matches none of the requested classes %s; its detections are "
                                "ignored", self.path, rec["label"], sorted(classes))
                    self._warned.add(("label", rec["label"]))
                continue
            cam = frame.cameras.get(rec["camera"])
            if cam is None:
                if rec["camera"] not in self._warned:
                    log.warning("%s: frame %s has no camera %r (it has %s); its detections are skipped",
                                self.path, frame.frame_id, rec["camera"], sorted(frame.cameras))
                    self._warned.add(rec["camera"])
                continue
            w, h = cam.image_size
            box = np.clip(rec["box"], 0, [w, h, w, h])
            if min(box[2] - box[0], box[3] - box[1]) < self.min_box_pixels:
                dropped += 1
                continue
            mask = None
            if rec["mask"] is not None:
                try:
                    mask = decode_rle(rec["mask"], box, cam.image_size)
                except (ValueError, TypeError, KeyError) as exc:
                    raise DataError(f"bad mask for camera {rec['camera']}: {exc}", self.path, frame.frame_id) from exc
            out.append(Detection2D(rec["camera"], box, rec["score"], rec["label"], class_name, mask))
        if dropped:
            log.warning("%s: frame %s: dropped %d detections outside the image or smaller than %.0f px",
                     self.path, frame.frame_id, dropped, self.min_box_pixels)
        return out
