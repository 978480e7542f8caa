"""Ground truth as every evaluation sees it: the requested classes under the names the user typed, with LiDAR point
counts (counted in the frame where the dataset does not state them), so quality tables and mAP count the same boxes."""
from __future__ import annotations

import numpy as np

from hqov3d.classes import NUSCENES_CLASSES, ClassMap, UnknownClassError
from hqov3d.data.dataset import Dataset
from hqov3d.geometry.boxes import count_points_in_boxes


def frame_ground_truth(dataset: Dataset, frame_id: str, cmap: ClassMap,
                       min_points: int = 1) -> tuple[np.ndarray, list[str], np.ndarray]:
    """The frame's boxes of the requested classes with at least ``min_points`` LiDAR points.

    Returns:
        (G, 7) boxes, G user class names and (G,) point counts.
    """
    ann = dataset.annotations(frame_id)
    names = cmap.user_names(ann.names)
    keep = np.array([n is not None for n in names], dtype=bool)
    if not keep.any():
        return np.zeros((0, 7)), [], np.zeros(0, np.int64)
    num = ann.num_points
    if num is None:  # KITTI / Argoverse labels do not say: count the returns (the devkit drops empty boxes too)
        num = np.zeros(len(ann.boxes), np.int64)
        num[keep] = count_points_in_boxes(dataset.load_frame(frame_id).xyz, ann.boxes[keep])
    keep &= np.asarray(num) >= min_points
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
