"""Argoverse 1 amodal box labels (``per_sweep_annotations_amodal/tracked_object_labels_<ns>.json``).

* Boxes: ``center`` is the box centre and ``length`` runs along the box's +x, its heading (checked on the sample
  log: moving vehicles drive along it); yaw is that heading projected onto the ground. Labels tilt a little (up to
  0.067 rad in the sample log): the tilt is dropped, and one over ``MAX_BOX_TILT`` means a corrupt rotation.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hqov3d.data.dataset import Annotations, bad_box_rows, warn_dropped_boxes
from hqov3d.data.io import read_json
from hqov3d.errors import DataError
from hqov3d.geometry.boxes import wrap_angle
from hqov3d.geometry.transforms import quaternion_matrix

#: Largest roll/pitch tilt (rad) of a labelled box; real labels reach 0.067 rad, a swapped quaternion ~pi.
MAX_BOX_TILT = 0.15


def read_argoverse_labels(path: Path, frame: str | None = None) -> Annotations:
    """Boxes of a ``tracked_object_labels_<ns>.json`` file as hqov3d boxes (egovehicle frame).

    Returns:
        Annotations with (M, 7) boxes ``[cx, cy, cz, length, width, height, yaw]``, ``label_class`` names and
        ``track_label_uuid`` track ids. A box with a non-finite value or a size that is not positive is one bad
        annotation: it is dropped with a logged warning (file, frame, box index), the others stay.

    Raises:
        DataError: malformed JSON, a missing or non-numeric field, a rotation that is not a unit quaternion or a
            tilt over ``MAX_BOX_TILT``; the message names the file, the frame and the box index.
    """
    items = read_json(path, "label file", frame)
    if not isinstance(items, list):
        raise DataError(f"expected a list of boxes, got {type(items).__name__}", path, frame)
    rows, names, tracks = [], [], []
    for i, box in enumerate(items):
        try:
            c, r = box["center"], box["rotation"]
            rows.append([float(v) for v in (c["x"], c["y"], c["z"], box["length"], box["width"], box["height"],
                                            r["w"], r["x"], r["y"], r["z"])])
            names.append(str(box["label_class"]))
            tracks.append(str(box["track_label_uuid"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"box {i}: missing or bad field: {type(exc).__name__}: {exc}", path, frame) from exc
    arr = np.array(rows, dtype=np.float64).reshape(-1, 10)  # centre (3), size (3), quaternion w, x, y, z (4)
    bad = bad_box_rows(arr)  # one bad annotation (non-finite, a size that is not positive) drops only itself
    warn_dropped_boxes(bad, arr, names, path, frame)
    keep = np.flatnonzero(~bad)  # box numbers in the file, for the messages
    arr, names, tracks = arr[keep], [names[i] for i in keep], [tracks[i] for i in keep]
    off = np.abs(np.linalg.norm(arr[:, 6:], axis=1) - 1) > 1e-3
    if off.any():
        i = int(np.argmax(off))
        raise DataError(f"box {keep[i]}: rotation is not a unit quaternion: {arr[i].tolist()}", path, frame)
    rot = quaternion_matrix(arr[:, 6:])
    tilt = np.arccos(np.clip(rot[:, 2, 2], -1.0, 1.0))  # angle between the box's up axis and +z
    if np.any(tilt > MAX_BOX_TILT):
        i = int(np.argmax(tilt > MAX_BOX_TILT))
        raise DataError(f"box {keep[i]}: roll/pitch tilt {tilt[i]:.3f} rad exceeds {MAX_BOX_TILT} rad "
                        "(a corrupt or mis-ordered rotation quaternion?)", path, frame)
    yaw = wrap_angle(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]))  # heading (box +x) projected onto the ground
    return Annotations(np.concatenate([arr[:, :6], yaw[:, None]], axis=1), tuple(names), None, tuple(tracks))
