"""A KITTI object folder written from another dataset's frames, its classes under names of their own (the layout most
converted and custom datasets use): what a user with such data points hqov3d at."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hqov3d.data.training_infos import FrameLabels
from hqov3d.pipeline.export_kitti import write_kitti_frame

#: Argoverse 1 classes under the names a converted dataset might give them (``bicycle`` is not KITTI's Cyclist).
ARGOVERSE_RENAMED = {"VEHICLE": "car", "LARGE_VEHICLE": "large_vehicle", "PEDESTRIAN": "pedestrian",
                     "BICYCLIST": "bicycle", "MOTORCYCLE": "motorcycle", "ON_ROAD_OBSTACLE": "obstacle",
                     "OTHER_MOVER": "moped_scooter"}


def write_kitti_layout(dataset, root: Path, names: dict[str, str]) -> int:
    """Every frame of ``dataset`` as ``root/{label_2,calib,velodyne,image_2}/<frame>.*`` (its first camera as
    image_2; the ground truth that camera sees, renamed by ``names``); returns the frames written."""
    written = 0
    for fid in dataset.frame_ids():
        frame = dataset.load_frame(fid)
        cam = next(iter(frame.cameras.values()))
        _, visible = cam.project_boxes(frame.gt_boxes)
        keep = np.asarray(visible, dtype=bool)
        boxes = frame.gt_boxes[keep]
        labels = FrameLabels(boxes, tuple(names.get(n, n.lower()) for n, k in zip(frame.gt_names, keep) if k),
                             np.ones(len(boxes)), np.zeros(len(boxes), bool), np.zeros(len(boxes), np.int64))
        write_kitti_frame(root, dataset, frame, labels, lambda name: True)
        written += 1
    return written
