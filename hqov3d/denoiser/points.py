"""The returns around each box, in the box's own frame: the denoiser's fine-grained view of where the object is.

The BEV raster (0.4 m cells, CNN features at 0.8 m) cannot place a box to better than about half a metre: refining
ground-truth boxes with a BEV-only network moved them to 0.63-0.88 3D IoU on real KITTI and Argoverse frames (see
BENCHMARKS.md). The box-frame points carry the exact positions: up to ``box_points`` returns within the box's window
(``window_scale`` x its size plus ``window_margin``, as the BEV window) go to a PointNet in the model.

Per point (``POINT_FEATURES`` = 6): along and across the heading divided by the window's half length / width, the
height above the box's bottom divided by its height, the same three in metres / 4. Arrays: ``points`` (N, 3) of one
frame; boxes (B, 7); the result (B, K, 6) features and (B, K) validity.
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from hqov3d.geometry.boxes import box_frame_xy

POINT_FEATURES = 6


class FramePoints:
    """One frame's points indexed for box-window queries."""

    def __init__(self, points: np.ndarray):
        xyz = np.asarray(points, dtype=np.float64)[:, :3]
        if xyz.ndim != 2 or len(xyz) and not np.isfinite(xyz).all():
            raise ValueError("points must be finite (N, 3)")
        self.xyz = xyz
        self.tree = cKDTree(xyz[:, :2]) if len(xyz) else None

    def window_indices(self, boxes: np.ndarray, scale: float, margin: float, k: int,
                       rng: np.random.Generator) -> np.ndarray:
        """(B, k) indices of up to ``k`` points inside each of (B, 7) boxes' windows (-1: padding); a random
        subset of ``rng`` where more lie inside."""
        out = np.full((len(boxes), k), -1, dtype=np.int64)
        if self.tree is None or len(boxes) == 0:
            return out
        half_l = (scale * boxes[:, 3] + margin) / 2
        half_w = (scale * boxes[:, 4] + margin) / 2
        near = self.tree.query_ball_point(boxes[:, :2], np.hypot(half_l, half_w), return_sorted=True)
        for i, idx in enumerate(near):  # per box, not per point: each box's candidates are filtered as one array
            if not idx:
                continue
            idx = np.asarray(idx)
            along, across = box_frame_xy(self.xyz[idx, :2] - boxes[i, :2], boxes[i, 6])
            inside = (np.abs(along) <= half_l[i]) & (np.abs(across) <= half_w[i])
            idx = idx[inside]
            if len(idx) > k:
                idx = np.sort(rng.choice(idx, k, replace=False))
            out[i, : len(idx)] = idx
        return out


def box_point_features(frames: list[FramePoints], frame: torch.Tensor, boxes: torch.Tensor, scale: float,
                       margin: float, k: int, rngs: list[np.random.Generator] | None = None
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, k, POINT_FEATURES) box-frame features of the points in each box's window and their (B, k) validity, for
    (B, 7) boxes of frames ``frame`` (B,) indexing ``frames``; ``rngs[f]`` picks frame f's subsets (default: seed
    0, the same picks on every call)."""
    dev = boxes.device
    b = boxes.detach().cpu().double().numpy()
    fidx = frame.cpu().numpy()
    xyz = np.zeros((len(b), k, 3))
    valid = np.zeros((len(b), k), dtype=bool)
    for f in np.unique(fidx):
        sel = np.flatnonzero(fidx == f)
        rng = rngs[f] if rngs is not None else np.random.default_rng(0)
        idx = frames[f].window_indices(b[sel], scale, margin, k, rng)
        xyz[sel] = frames[f].xyz[np.maximum(idx, 0)] if len(frames[f].xyz) else 0.0
        valid[sel] = idx >= 0
    u, v = box_frame_xy(xyz[..., :2] - b[:, None, :2], b[:, 6:7])
    up = xyz[..., 2] - (b[:, 2] - b[:, 5] / 2)[:, None]
    half_l, half_w = (scale * b[:, 3:4] + margin) / 2, (scale * b[:, 4:5] + margin) / 2
    feats = np.stack([u / half_l, v / half_w, up / np.maximum(b[:, 5:6], 0.1), u / 4, v / 4, up / 4], -1)
    feats[~valid] = 0.0
    return (torch.as_tensor(feats, dtype=torch.float32, device=dev), torch.as_tensor(valid, device=dev))
