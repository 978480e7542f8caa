"""FitBox of Algorithm 1: the tightest upright box around a point cluster.

The footprint is the minimum-area rectangle of the cluster's bird's-eye-view convex hull, searched over headings in
1-degree steps on [0, 90) (a rectangle repeats every 90 degrees), then in 0.05-degree steps around the best; the
height spans the points' z. ``l`` is the
longer side and ``yaw`` points along it. Sizes are floored at ``min_size`` so one- or two-point clusters still give
a box.
"""
from __future__ import annotations

import numpy as np

from hqov3d.geometry.boxes import wrap_angle

_COARSE = np.deg2rad(np.arange(0.0, 90.0, 1.0))
_FINE = np.deg2rad(np.arange(-1.0, 1.0001, 0.05))


def _directions(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(2A,) coefficients of x and y giving, per heading, the coordinate along it (first A) and across it (last A):
    ``u = x cos + y sin``, ``v = x (-sin) + y cos``."""
    cos, sin = np.cos(angles), np.sin(angles)
    return np.concatenate([cos, -sin]), np.concatenate([sin, cos])


_COARSE_DIRS = _directions(_COARSE)


def _hull_points(xy: np.ndarray) -> np.ndarray:
    if len(xy) <= 8:
        return xy
    from scipy.spatial import ConvexHull, QhullError

    try:
        return xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):  # collinear or duplicated points
        return xy


def _best_heading(hull: np.ndarray, dirs: tuple[np.ndarray, np.ndarray]):
    """Index of the heading (``dirs``: :func:`_directions` of A headings) with the smallest-area rectangle, and the
    (H, 2A) coordinates along / across each heading and the (2A,) extents. Among equal areas (collinear or single
    points: zero) the smallest perimeter wins, so a line of points gets the box along it."""
    uv = hull[:, 0:1] * dirs[0] + hull[:, 1:2] * dirs[1]
    ext = uv.max(0) - uv.min(0)
    a = len(ext) // 2
    du, dv = ext[:a], ext[a:]
    return int(np.argmin(du * dv + 1e-6 * (du + dv))), uv, ext


def fit_box(points: np.ndarray, min_size: float = 0.1) -> np.ndarray:
    """Minimum-area upright box around (P, >=3) points (P >= 1); returns (7,) ``[x, y, z, l, w, h, yaw]``."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] == 0 or pts.shape[1] < 3:
        raise ValueError(f"fit_box needs (P >= 1, >=3) points, got {pts.shape}")
    hull = _hull_points(pts[:, :2])
    angles = _COARSE[_best_heading(hull, _COARSE_DIRS)[0]] + _FINE
    dirs = _directions(angles)
    k, uv, ext = _best_heading(hull, dirs)
    a = len(angles)
    uk, vk = uv[:, k], uv[:, a + k]
    cos, sin = dirs[0][k], dirs[1][k]
    cu, cv = (uk.max() + uk.min()) / 2, (vk.max() + vk.min()) / 2
    cx, cy = cu * cos - cv * sin, cu * sin + cv * cos
    length, width, yaw = ext[k], ext[a + k], angles[k]
    if width > length:
        length, width, yaw = width, length, yaw + np.pi / 2
    z = pts[:, 2]
    z0, z1 = z.min(), z.max()
    return np.array([cx, cy, (z0 + z1) / 2, max(length, min_size), max(width, min_size), max(z1 - z0, min_size),
                     wrap_angle(yaw)])
