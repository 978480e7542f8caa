"""GT2D: 2D boxes from ground truth, the paper's oracle setting.

KITTI frames use their label files' 2D boxes in the camera those boxes were drawn in (``meta["label_bbox2d"]``,
``meta["label_bbox2d_camera"]``); other cameras (a KITTI tracking frame with only the right image, nuScenes-like
frames) get each requested GT box projected (the visible part, cut at the near plane and clipped to the image); an
object seen by two cameras gives a box in each. Objects with fewer than ``min_points`` LiDAR points are left out: no
LiDAR method can place them and the devkit's evaluation ignores them.
"""
from __future__ import annotations

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.seeker.types import Detection2D


class GroundTruthSeeker:
    def __init__(self, min_box_pixels: float = 4.0, min_points: int = 1):
        self.min_box_pixels = min_box_pixels
        self.min_points = min_points

    def detect(self, frame: Frame, classes: dict[str, str]) -> list[Detection2D]:
        wanted = np.array([n in classes for n in frame.gt_names], dtype=bool)
        if not wanted.any():
            return []
        num = frame.gt_num_points
        if num is None:
            num = count_points_in_boxes(frame.xyz, frame.gt_boxes)
        wanted &= num >= self.min_points
        out: list[Detection2D] = []
        label_boxes = frame.meta.get("label_bbox2d")
        label_camera = frame.meta.get("label_bbox2d_camera")
        for name, cam in frame.cameras.items():
            if label_boxes is not None and name == label_camera:
                boxes2d, visible = np.asarray(label_boxes, dtype=np.float64), np.ones(len(label_boxes), bool)
            else:
                boxes2d, visible = cam.project_boxes(frame.gt_boxes)
            for i in np.flatnonzero(wanted & visible):
                b = boxes2d[i]
                if min(b[2] - b[0], b[3] - b[1]) < self.min_box_pixels:
                    continue
                label = frame.gt_names[i]
                out.append(Detection2D(name, b.copy(), 1.0, label, classes[label], gt_index=int(i)))
        return out
