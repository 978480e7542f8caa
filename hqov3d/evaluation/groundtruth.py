"""Ground truth as every evaluation sees it: the requested classes under the names the user typed, with LiDAR point
counts (counted in the frame where the dataset does not state them), so quality tables and mAP count the same boxes.

Pseudo-labels start from 2D boxes, so only objects that some camera of the frame sees can be found: by default the
ground truth is what at least one camera sees (its box projects into the image). On nuScenes the six cameras see
all around and nothing changes; on Argoverse, whose shared log has only the front stereo camera while its amodal
boxes go all around, this keeps the 360-degree labels out of the denominator. KITTI labels cover the camera only.
"""
from __future__ import annotations

import numpy as np

from hqov3d.classes import NUSCENES_CLASSES, ClassMap
from hqov3d.data.dataset import Dataset
from hqov3d.errors import UnknownClassError
from hqov3d.geometry.boxes import count_points_in_boxes


def in_camera_view(frame, boxes: np.ndarray) -> np.ndarray:
    """(M,) which of (M, 7) boxes some camera of the frame sees (all, for a frame without cameras)."""
    if not frame.cameras:
        return np.ones(len(boxes), bool)
    seen = np.zeros(len(boxes), bool)
    for cam in frame.cameras.values():
        seen |= cam.project_boxes(boxes)[1]
    return seen


def frame_ground_truth(dataset: Dataset, frame_id: str, cmap: ClassMap, min_points: int = 1,
                       camera_view: bool = True) -> tuple[np.ndarray, list[str], np.ndarray]:
    """The frame's boxes of the requested classes with at least ``min_points`` LiDAR points (and, with
    ``camera_view``, seen by a camera of the frame).

    Returns:
        (G, 7) boxes, G user class names and (G,) point counts.
    """
    ann = dataset.annotations(frame_id)
    names = cmap.user_names(ann.names)
    keep = np.array([n is not None for n in names], dtype=bool)
    if not keep.any():
        return np.zeros((0, 7)), [], np.zeros(0, np.int64)
    num = ann.num_points
    frame = None
    if num is None:  # KITTI / Argoverse labels do not say: count the returns (the devkit drops empty boxes too)
        frame = dataset.load_frame(frame_id)
        num = np.zeros(len(ann.boxes), np.int64)
        num[keep] = count_points_in_boxes(frame.xyz, ann.boxes[keep])
    keep &= np.asarray(num) >= min_points
    if camera_view and keep.any():
        frame = frame or dataset.load_frame(frame_id)
        keep[keep] = in_camera_view(frame, ann.boxes[keep])
    return ann.boxes[keep], [n for n, k in zip(names, keep) if k], np.asarray(num, dtype=np.int64)[keep]


def devkit_slots(cmap: ClassMap) -> dict[str, str]:
    """User class -> one of the devkit's ten detection names (its own nuScenes name where free).

    nuscenes-devkit's boxes admit only its ten names, and two user classes may share one (KITTI ``Car`` and ``Van``
    are both ``car``): each class gets a slot of its own for the run and is reported under its own name.

    Raises:
        UnknownClassError: more than ten classes.
    """
    if len(cmap.classes) > len(NUSCENES_CLASSES):
        raise UnknownClassError(f"at most {len(NUSCENES_CLASSES)} classes can be scored at once, got "
                                f"{len(cmap.classes)}")
    slots: dict[str, str] = {}
    for cls in cmap.classes:
        nus = cmap.nuscenes_name(cls)
        if nus is not None and nus not in slots.values():
            slots[cls] = nus
    free = [n for n in NUSCENES_CLASSES if n not in slots.values()]
    for cls in cmap.classes:
        if cls not in slots:
            slots[cls] = free.pop(0)
    return {c: slots[c] for c in cmap.classes}
