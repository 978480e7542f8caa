"""The terms of the continuous fit's objective (:mod:`hqov3d.selector.continuous`): point coverage, free space along
the sensor's rays and the distance of the returns to the faces the sensor sees, for boxes and weighted points with
any leading (batch) axes."""
from __future__ import annotations

import numpy as np

from hqov3d.geometry.boxes import box_frame_xy


def _weighted_mean(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(..., K) from (..., K, N) values and (..., N) weights."""
    return (values @ weights[..., :, None])[..., 0]


def ray_lengths_inside(points: np.ndarray, boxes: np.ndarray, sensor: np.ndarray) -> np.ndarray:
    """(..., K, N) length of each (..., N, 3) point's ray from the (3,) sensor that runs inside each of (..., K, 7)
    boxes, counted only where the ray leaves the box before its return (slab method in the box's frame)."""
    boxes = boxes[..., :, None, :]  # (..., K, 1, 7)
    u, v = box_frame_xy(points[..., None, :, :2] - boxes[..., :2], boxes[..., 6])  # (..., K, N)
    su, sv = box_frame_xy(np.asarray(sensor, dtype=np.float64)[:2] - boxes[..., :2], boxes[..., 6])  # (..., K, 1)
    s = np.stack([su, sv, sensor[2] - boxes[..., 2]], axis=-1)  # (..., K, 1, 3)
    p = np.stack([u, v, points[..., None, :, 2] - boxes[..., 2]], axis=-1)  # (..., K, N, 3)
    half = boxes[..., 3:6] / 2
    d = p - s
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - s) / d, (half - s) / d
    parallel = d == 0
    inside_slab = np.abs(s) <= half  # a ray parallel to a slab is inside it for every t or none
    lo = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=-1)
    hi = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=-1)
    t_in, t_out = np.maximum(lo, 0.0), np.minimum(hi, 1.0)
    through = hi < 1.0  # the ray left the box before its return: the sensor saw through it
    return np.where(through, np.maximum(t_out - t_in, 0.0), 0.0) * np.linalg.norm(d, axis=-1)


def fit_terms(points: np.ndarray, weights: np.ndarray, boxes: np.ndarray, sensor: np.ndarray, margin: float,
              cap: float, context: np.ndarray | None = None, context_weights: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point coverage, free-space and edge terms of (..., K, 7) boxes for (..., N, 3) cluster points with (..., N)
    weights (leading axes: problems fitted together; padding points have weight 0).

    Returns:
        s_pts: (..., K) weighted share of the points inside (within ``margin``);
        free: (..., K) weighted mean over the (..., C, 3) ``context`` points (the other returns in the detection's
            view) of the capped length of their sensor rays through the box, over ``cap`` (zeros without context);
        edge: (..., K) weighted mean of the capped BEV distance to the nearest face the sensor sees, over ``cap``.
    """
    box = boxes[..., :, None, :]  # (..., K, 1, 7)
    u, v = box_frame_xy(points[..., None, :, :2] - box[..., :2], box[..., 6])  # (..., K, N)
    su, sv = box_frame_xy(np.asarray(sensor, dtype=np.float64)[:2] - box[..., :2], box[..., 6])  # (..., K, 1)
    a, b, hz = box[..., 3] / 2, box[..., 4] / 2, box[..., 5] / 2
    dz = np.abs(points[..., None, :, 2] - box[..., 2])
    inside = (np.abs(u) <= a + margin) & (np.abs(v) <= b + margin) & (dz <= hz + margin)
    s_pts = _weighted_mean(inside.astype(np.float64), weights)
    if context is None or context.shape[-2] == 0:
        free = np.zeros(s_pts.shape)
    else:
        if context_weights is None:
            context_weights = np.full(context.shape[:-1], 1.0 / context.shape[-2])
        free = _weighted_mean(np.minimum(ray_lengths_inside(context, boxes, sensor), cap), context_weights) / cap
    # Faces the sensor sees: at most one per axis, the one on the sensor's side when the sensor is beyond it.
    # Distance from each point to the nearest seen face (segment), capped; no face seen (sensor inside): the cap.
    dist = np.full_like(u, cap)
    for coord, across, half, half_across, s_coord in ((u, v, a, b, su), (v, u, b, a, sv)):
        sign = np.where(s_coord >= 0, 1.0, -1.0)
        seen = np.abs(s_coord) > half
        d = np.hypot(coord - sign * half, np.maximum(np.abs(across) - half_across, 0.0))
        dist = np.where(seen, np.minimum(dist, d), dist)
    return s_pts, free, _weighted_mean(dist, weights) / cap
