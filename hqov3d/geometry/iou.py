"""Intersection over union: axis-aligned 2D boxes, rotated bird's-eye-view boxes and 3D boxes.

Rotated overlaps are exact polygon intersections computed by shapely's vectorised operations; pairs whose
circumscribed circles do not touch are skipped.
"""
from __future__ import annotations

import numpy as np
import shapely

from hqov3d.geometry.boxes import as_boxes, bev_corners


def as_boxes2d(boxes: np.ndarray, name: str = "boxes2d") -> np.ndarray:
    """Validate (N, 4) ``[x1, y1, x2, y2]`` boxes and return them as float64."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 4)
    if arr.ndim == 1 and arr.shape[0] == 4:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{name} must have shape (N, 4) [x1, y1, x2, y2], got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite values")
    return arr


def iou_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of axis-aligned 2D boxes.

    Args:
        a: (N, 4) ``[x1, y1, x2, y2]``.
        b: (M, 4) ``[x1, y1, x2, y2]``.

    Returns:
        (N, M) IoU in [0, 1]; 0 where both areas are empty.
    """
    a, b = as_boxes2d(a, "a"), as_boxes2d(b, "b")
    return iou_2d_paired(a[:, None, :], b[None, :, :])


def iou_2d_paired(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of 2D boxes paired element-wise (broadcasting over leading axes).

    Args:
        a: (..., 4) boxes.
        b: (..., 4) boxes, broadcastable with ``a``.

    Returns:
        (...) IoU.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area_a = np.clip(a[..., 2] - a[..., 0], 0, None) * np.clip(a[..., 3] - a[..., 1], 0, None)
    area_b = np.clip(b[..., 2] - b[..., 0], 0, None) * np.clip(b[..., 3] - b[..., 1], 0, None)
    union = area_a + area_b - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def _bev_intersection_paired(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """BEV intersection areas of (K, 7) box pairs (element-wise)."""
    out = np.zeros(a.shape[0])
    if a.shape[0] == 0:
        return out
    reach = (np.hypot(a[:, 3], a[:, 4]) + np.hypot(b[:, 3], b[:, 4])) / 2.0
    near = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]) < reach
    if np.any(near):
        poly_a = shapely.polygons(bev_corners(a[near]))
        poly_b = shapely.polygons(bev_corners(b[near]))
        out[near] = shapely.area(shapely.intersection(poly_a, poly_b))
    return out


def bev_iou_paired(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bird's-eye-view IoU of boxes paired row by row.

    Args:
        a: (K, 7) boxes.
        b: (K, 7) boxes.

    Returns:
        (K,) IoU of the rotated footprints.
    """
    a, b = as_boxes(a, "a"), as_boxes(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"paired boxes must have equal shapes, got {a.shape} and {b.shape}")
    inter = _bev_intersection_paired(a, b)
    union = a[:, 3] * a[:, 4] + b[:, 3] * b[:, 4] - inter
    return inter / union


def iou_3d_paired(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3D IoU of upright boxes paired row by row (footprint overlap times height overlap).

    Args:
        a: (K, 7) boxes.
        b: (K, 7) boxes.

    Returns:
        (K,) IoU.
    """
    a, b = as_boxes(a, "a"), as_boxes(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"paired boxes must have equal shapes, got {a.shape} and {b.shape}")
    inter_bev = _bev_intersection_paired(a, b)
    top = np.minimum(a[:, 2] + a[:, 5] / 2, b[:, 2] + b[:, 5] / 2)
    bottom = np.maximum(a[:, 2] - a[:, 5] / 2, b[:, 2] - b[:, 5] / 2)
    inter = inter_bev * np.clip(top - bottom, 0, None)
    union = np.prod(a[:, 3:6], axis=1) + np.prod(b[:, 3:6], axis=1) - inter
    return inter / union


def _pairwise(fn, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = as_boxes(a, "a"), as_boxes(b, "b")
    n, m = a.shape[0], b.shape[0]
    if n == 0 or m == 0:
        return np.zeros((n, m))
    ia, ib = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
    return fn(a[ia], b[ib]).reshape(n, m)


def bev_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise bird's-eye-view IoU.

    Args:
        a: (N, 7) boxes.
        b: (M, 7) boxes.

    Returns:
        (N, M) IoU of the rotated footprints.
    """
    return _pairwise(bev_iou_paired, a, b)


def iou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise 3D IoU of upright boxes.

    Args:
        a: (N, 7) boxes.
        b: (M, 7) boxes.

    Returns:
        (N, M) IoU.
    """
    return _pairwise(iou_3d_paired, a, b)


def nms_2d(boxes: np.ndarray, scores: np.ndarray, iou: float, labels: list[str] | None = None) -> np.ndarray:
    """Greedy 2D non-maximum suppression (within each label, as ``torchvision.ops.batched_nms``).

    Args:
        boxes: (N, 4) ``[x1, y1, x2, y2]`` boxes.
        scores: (N,) their scores; higher first, equal scores in input order.
        iou: a box overlapping a kept box (of its label) with IoU above this is dropped.
        labels: N class names; boxes of different labels never suppress each other (None: one label).

    Returns:
        (K,) int64 indices of the kept boxes, best first.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    if len(order) == 0:
        return order.astype(np.int64)
    overlap = iou_2d(boxes, boxes) > iou
    if labels is not None:
        _, label_ids = np.unique(np.asarray(labels, dtype=object).astype(str), return_inverse=True)
        overlap &= label_ids[:, None] == label_ids[None, :]
    alive = np.ones(len(boxes), dtype=bool)
    kept = []
    for i in order:  # a loop over boxes, not points: suppression depends on what was kept before
        if alive[i]:
            kept.append(i)
            alive &= ~overlap[i]
    return np.asarray(kept, dtype=np.int64)
