"""Precomputed 2D detections: the ``file`` seeker and its schema.

A detections file is JSON Lines (one record per line) or a JSON list of records (or ``{"detections": [...]}``)::

    {"frame": "<sample token or KITTI frame id>", "camera": "CAM_FRONT", "box": [x1, y1, x2, y2],
     "score": 0.87, "label": "traffic cone",
     "mask": {"size": [900, 1600], "counts": "<COCO run-length encoding>"}}      # "mask" is optional

``sample_token`` is accepted for ``frame`` and ``bbox`` for ``box``. Boxes are pixels in the full image; scores lie in
[0, 1]; labels are free text matched to the requested classes (``traffic cone`` -> ``traffic_cone``). Every record
is validated when the file is read, by one set of rules (:func:`~hqov3d.seeker.detection_records.validate_record`):
a bad record is an error naming the file, the line and the problem, or with ``skip_invalid`` it is skipped and
counted by reason in one warning. Records repeating another's frame, camera, label, box, score and mask are one
detection (the repeats are dropped with a logged count). Boxes reaching outside the image are clipped to it;
boxes wholly outside are dropped with a logged count.

A folder is what a 2D detector run on KITTI writes: ``<frame>.txt`` per frame in the KITTI label format with a score
column (``type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y score``; only the type, the 2D box and the
score are read, a missing score is 1, ``DontCare`` lines are skipped), for the frame's camera (its only one, on KITTI:
``image_2``, or the right camera of a KITTI tracking frame that has only that).
"""
from __future__ import annotations

import logging
from collections import defaultdict
from pathlib import Path
from typing import Collection

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.errors import DataError
from hqov3d.seeker.detection_records import duplicate_key, raw_records, validate_record
from hqov3d.seeker.labels import resolve_label
from hqov3d.seeker.rle import decode_rle
from hqov3d.seeker.types import Detection2D

log = logging.getLogger(__name__)

#: Most detections kept for one camera image of a frame (real detectors give tens to hundreds); beyond it only the
#: best-scoring are kept (ties in file order), with a warning.
MAX_DETECTIONS_PER_CAMERA = 10000


def load_detections(path: Path, skip_invalid: bool = False, frames: Collection[str] | None = None,
                    where: str = "the run") -> dict[str, list[dict]]:
    """Read and validate a detections file (:mod:`hqov3d.seeker.detection_records`); records grouped by frame id
    (in file order), each distinct detection once (duplicates are dropped with a logged count).

    Args:
        frames: keep only these frames' records; the others are validated like the rest, then dropped at once with
            one warning (``where`` names what lacks them): a file of many frames costs the memory of the kept ones.

    Beyond ``MAX_DETECTIONS_PER_CAMERA`` records for one (frame, camera) only the best-scoring are kept (ties in
    file order), with one warning per image naming it and the number dropped.

    Raises:
        DataError: unreadable file or invalid records (the first 20 problems listed, each with its record's line),
            unless ``skip_invalid``, which drops them with one warning counting them by reason.
    """
    grouped: dict[str, list[dict]] = defaultdict(list)
    seen: set[tuple] = set()
    foreign: set[str] = set()
    by_reason: dict[str, int] = {}
    problems: list[str] = []  # an absurd file could hold millions: keep the first few messages only
    duplicates = 0
    for place, raw, problem in raw_records(path):
        rec = None
        if problem is None:
            rec, problem = validate_record(raw)
        if problem is not None:
            by_reason[problem[0]] = by_reason.get(problem[0], 0) + 1
            if len(problems) < 20:
                problems.append(f"{place}: {problem[1]}")
            continue
        if frames is not None and rec["frame"] not in frames:
            foreign.add(rec["frame"])
            continue
        key = duplicate_key(rec)
        if key in seen:
            duplicates += 1
            continue
        seen.add(key)
        grouped[rec["frame"]].append(rec)
    bad = sum(by_reason.values())
    if bad:
        if not skip_invalid:
            shown = "; ".join(problems) + (f"; ... {bad - len(problems)} more" if bad > len(problems) else "")
            raise DataError(f"{bad} invalid detection records: {shown}", path)
        log.warning("%s: skipped %d invalid detection records (first: %s); by reason: %s", path, bad, problems[0],
                    ", ".join(f"{reason} {n}" for reason, n in by_reason.items()))
    if duplicates:
        log.warning("%s: %d duplicated detection records (same frame, camera, label, box, score and mask) are one "
                    "detection each", path, duplicates)
    if foreign:
        log.warning("%s: %d frames of the detections file are not in %s (e.g. %s)", path, len(foreign), where,
                    sorted(foreign)[:3])
    out = {frame: _capped(path, frame, recs) for frame, recs in grouped.items()}
    if not out:
        log.warning("%s: no detections%s", path, f" for the frames of {where}" if foreign else "")
    return out


def _capped(path: Path, frame: str, records: list[dict]) -> list[dict]:
    """One frame's records under ``MAX_DETECTIONS_PER_CAMERA`` per camera (the best-scoring, ties in file order),
    warning once per capped image."""
    by_camera: dict[str | None, list[int]] = defaultdict(list)
    for i, rec in enumerate(records):
        by_camera[rec["camera"]].append(i)
    keep = None
    for camera, idx in by_camera.items():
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
    return records if keep is None else [rec for rec, k in zip(records, keep) if k]


class FileSeeker:
    """Detections read from a file (see module docstring), or given already read (``by_frame``, as
    :func:`load_detections` returns them: a run reads its file once and hands each worker its frames' records)."""

    def __init__(self, path: Path, score_threshold: float = 0.0, min_box_pixels: float = 4.0,
                 skip_invalid: bool = False, by_frame: dict[str, list[dict]] | None = None):
        self.path = path
        self.by_frame = load_detections(path, skip_invalid) if by_frame is None else by_frame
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
