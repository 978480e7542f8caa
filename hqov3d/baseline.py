"""Find n' Propagate-style greedy box seeker: the baseline every comparison runs beside IMCV, on the same 2D boxes.

For each 2D box (after the same ground removal IMCV gets):
1. depth range from quantiles (0.0, 0.25) of the depths of the points projecting into the box, clamped to [2, 50] m;
2. ``num_centres`` (6) candidate positions on the ray through the box centre, evenly over that range;
3. anchors of the class size prior x ``num_yaws`` (10) yaws over [0, pi); each candidate is pushed along the ray so
   that its nearest face, not its centre, sits on the ray point;
4. candidates whose projection overlaps the 2D box with IoU < 0.3 are dropped; score = share of the box's points
   inside the candidate + projected IoU; the top-1 is kept with the 2D score as its confidence.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.geometry.boxes import points_in_boxes
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.projection import transform_points


@dataclass
class BaselineConfig:
    depth_quantiles: tuple[float, float] = (0.0, 0.25)
    depth_clamp: tuple[float, float] = (2.0, 50.0)
    num_centres: int = 6
    num_yaws: int = 10
    min_iou: float = 0.3


@dataclass
class BaselineResult:
    box: np.ndarray
    s_pts: float
    s_iou: float
    score: float
    candidates: int


def find_and_propagate(points: np.ndarray, depths: np.ndarray, box2d: np.ndarray, camera: Camera,
                       prior: np.ndarray, cfg: BaselineConfig) -> BaselineResult | None:
    """Greedy box search for one 2D box.

    Args:
        points: (N, 3) non-ground LiDAR points projecting into the 2D box.
        depths: (N,) their camera depths.
        box2d: (4,) the 2D box; camera: its camera; prior: (3,) class size (l, w, h).

    Returns:
        the best candidate, or None without points or when every candidate overlaps the box too little.
    """
    if len(points) == 0:
        return None
    lo, hi = np.clip(np.quantile(depths, cfg.depth_quantiles), *cfg.depth_clamp)
    ray_depths = np.linspace(lo, hi, cfg.num_centres)
    pixel = np.array([(box2d[0] + box2d[2]) / 2, (box2d[1] + box2d[3]) / 2, 1.0])
    ray_cam = np.linalg.solve(camera.intrinsics, pixel)  # z = 1
    on_ray = transform_points(ray_cam[None] * ray_depths[:, None], camera.cam2lidar)  # (C, 3)
    heading = on_ray[:, :2] - camera.center[None, :2]
    heading /= np.linalg.norm(heading, axis=1, keepdims=True) + 1e-12
    yaws = np.arange(cfg.num_yaws) * (np.pi / cfg.num_yaws)
    c_idx, y_idx = np.repeat(np.arange(len(on_ray)), len(yaws)), np.tile(np.arange(len(yaws)), len(on_ray))
    yaw, h = yaws[y_idx], heading[c_idx]
    along_l = np.abs(h[:, 0] * np.cos(yaw) + h[:, 1] * np.sin(yaw))
    along_w = np.abs(-h[:, 0] * np.sin(yaw) + h[:, 1] * np.cos(yaw))
    with np.errstate(divide="ignore"):
        shift = np.minimum(prior[0] / 2 / along_l, prior[1] / 2 / along_w)  # centre-to-face along the ray
    centres = on_ray[c_idx].copy()
    centres[:, :2] += h * shift[:, None]
    cands = np.column_stack([centres, np.tile(prior, (len(yaw), 1)), yaw])
    s_iou = camera.projected_iou(cands, box2d)
    keep = s_iou >= cfg.min_iou
    if not keep.any():
        return None
    s_pts = points_in_boxes(points, cands[keep]).mean(axis=0)
    score = s_pts + s_iou[keep]
    k = int(np.argmax(score))
    return BaselineResult(cands[keep][k], float(s_pts[k]), float(s_iou[keep][k]), float(score[k]), int(keep.sum()))
