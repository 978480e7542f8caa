"""Pinhole projection of points and boxes.

Pixel coordinates are continuous: the image spans ``[0, W] x [0, H]`` and pixel ``(i, j)`` covers
``[i, i + 1) x [j, j + 1)``. Camera frames are OpenCV-style (x right, y down, z forward).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hqov3d.geometry.boxes import BOX_EDGES, as_boxes, box_corners

#: Depth (m) of the near clipping plane used for boxes partly behind a camera.
NEAR_PLANE = 0.1
_CHUNK = 2048


class ProjectedPoints(NamedTuple):
    """Points projected into one image.

    Attributes:
        uv: (N, 2) pixel coordinates (undefined where ``depth <= 0``).
        depth: (N,) depth along the optical axis in metres.
        in_image: (N,) points in front of the camera (depth > min_depth) that land inside the image.
    """

    uv: np.ndarray
    depth: np.ndarray
    in_image: np.ndarray


def transform_points(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a 4x4 homogeneous transform.

    Args:
        points: (N, >=3) points; only x, y, z are used.
        transform: (4, 4) transform.

    Returns:
        (N, 3) float64 transformed points.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must have shape (N, >=3), got {points.shape}")
    transform = np.asarray(transform, dtype=np.float64)
    if transform.shape != (4, 4):
        raise ValueError(f"transform must be (4, 4), got {transform.shape}")
    return points[:, :3].astype(np.float64, copy=False) @ transform[:3, :3].T + transform[:3, 3]


def _pixels(points_cam: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points with z > 0 -> (..., 2) pixels."""
    proj = points_cam @ np.asarray(intrinsics, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return proj[..., :2] / proj[..., 2:3]


def project_points(
    points: np.ndarray,
    intrinsics: np.ndarray,
    lidar2cam: np.ndarray,
    image_size: tuple[int, int],
    min_depth: float = NEAR_PLANE,
) -> ProjectedPoints:
    """Project LiDAR-frame points into an image.

    Args:
        points: (N, >=3) points in the LiDAR frame.
        intrinsics: (3, 3) camera matrix.
        lidar2cam: (4, 4) LiDAR -> camera transform.
        image_size: (width, height) in pixels.
        min_depth: points at or below this depth are never ``in_image``.

    Returns:
        ``ProjectedPoints`` with (N, 2) uv, (N,) depth and (N,) in-image mask.
    """
    cam = transform_points(points, lidar2cam)
    depth = cam[:, 2]
    uv = _pixels(cam, intrinsics)
    width, height = image_size
    in_front = depth > min_depth
    uv = np.where(in_front[:, None], uv, np.nan)
    with np.errstate(invalid="ignore"):
        in_image = in_front & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    return ProjectedPoints(uv, depth, in_image)


def clip_segments_to_near_plane(start: np.ndarray, end: np.ndarray, near: float = NEAR_PLANE
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments (camera frame) cut at the plane ``z = near``: (N, 3) starts and ends -> the parts in front, as
    (N, 3) starts, (N, 3) ends and (N,) whether any part is in front."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    z0, z1 = start[:, 2:3], end[:, 2:3]
    cut_start, cut_end = z0 < near, z1 < near
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # t is only used where one end is cut
        t = (near - z0) / (z1 - z0)  # where the line meets the plane, from start (0) to end (1)
        crossing = start + t * (end - start)
    new_start = np.where(cut_start & ~cut_end, crossing, start)
    new_end = np.where(cut_end & ~cut_start, crossing, end)
    return new_start, new_end, ~(cut_start & cut_end)[:, 0]


def clip_boxes_to_near_plane(corners_cam: np.ndarray, near: float = NEAR_PLANE) -> tuple[np.ndarray, np.ndarray]:
    """Vertices of boxes cut by the plane ``z = near``: the corners in front plus the edge crossings.

    The convex hull of the returned vertices is the part of each box in front of the plane.

    Args:
        corners_cam: (M, 8, 3) box corners in a camera frame.
        near: depth of the clipping plane.

    Returns:
        vertices (M, 20, 3) and their validity mask (M, 20): 8 corners then 12 edge crossings.
    """
    z = corners_cam[..., 2]
    corner_ok = z >= near
    p0 = corners_cam[:, BOX_EDGES[:, 0]]
    p1 = corners_cam[:, BOX_EDGES[:, 1]]
    z0, z1 = p0[..., 2], p1[..., 2]
    crosses = (z0 - near) * (z1 - near) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(crosses, (near - z0) / (z1 - z0), 0.0)
    crossing = p0 + t[..., None] * (p1 - p0)
    crossing[..., 2] = np.where(crosses, near, crossing[..., 2])
    return np.concatenate([corners_cam, crossing], axis=1), np.concatenate([corner_ok, crosses], axis=1)


def _convex_extent_on_line(
    along: np.ndarray, across: np.ndarray, valid: np.ndarray, line: float, edges: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Extent of ``conv(points)`` on the line ``along == line``, per row.

    Every point of a convex hull's intersection with a line lies on a segment between two of the points that
    straddle it, so the extent is the min/max over straddling pairs of the interpolated ``across`` value. The
    points of a box's 8 projected corners need only its 12 ``edges``: the hull's boundary is the projection of the
    box's silhouette, which is made of box edges, and the extent's ends lie on the boundary.

    Args:
        along, across: (M, K) coordinates of K points per row.
        valid: (M, K) which points exist.
        line: position of the line on the ``along`` axis.
        edges: (E, 2) the index pairs to interpolate between (default: every pair).

    Returns:
        lo, hi: (M,) extent on the ``across`` axis (lo > hi where the line misses the hull).
    """
    if edges is not None:
        i, j = edges[:, 0], edges[:, 1]
        a_i, a_j, c_i, c_j = along[:, i], along[:, j], across[:, i], across[:, j]
        pair_ok = valid[:, i] & valid[:, j] & ((a_i - line) * (a_j - line) <= 0)
        denom = a_j - a_i
        safe = np.abs(denom) > 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            value = np.where(safe, c_i + (line - a_i) / np.where(safe, denom, 1.0) * (c_j - c_i), c_i)
        return np.where(pair_ok, value, np.inf).min(axis=1), np.where(pair_ok, value, -np.inf).max(axis=1)
    a_i, a_j = along[:, :, None], along[:, None, :]
    c_i, c_j = across[:, :, None], across[:, None, :]
    pair_ok = valid[:, :, None] & valid[:, None, :] & ((a_i - line) * (a_j - line) <= 0)
    denom = a_j - a_i
    safe = np.abs(denom) > 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.where(safe, c_i + (line - a_i) / np.where(safe, denom, 1.0) * (c_j - c_i), c_i)
    lo = np.where(pair_ok, value, np.inf).min(axis=(1, 2))
    hi = np.where(pair_ok, value, -np.inf).max(axis=(1, 2))
    return lo, hi


def project_boxes(
    boxes: np.ndarray,
    intrinsics: np.ndarray,
    lidar2cam: np.ndarray,
    image_size: tuple[int, int],
    near: float = NEAR_PLANE,
) -> tuple[np.ndarray, np.ndarray]:
    """2D boxes of the visible part of 3D boxes: the box is cut at the near plane, projected, and the
    projected polygon is intersected with the image rectangle before taking its extent.

    Args:
        boxes: (M, 7) boxes in the LiDAR frame.
        intrinsics: (3, 3) camera matrix.
        lidar2cam: (4, 4) LiDAR -> camera transform.
        image_size: (width, height) in pixels.
        near: depth of the near clipping plane in metres.

    Returns:
        boxes2d: (M, 4) ``[x1, y1, x2, y2]`` pixels (zeros where not visible);
        visible: (M,) whether any part of the box with positive area lands in the image.
    """
    boxes = as_boxes(boxes)
    if boxes.shape[0] > _CHUNK:  # bound the (M, 20, 20) pair temporaries
        parts = [project_boxes(boxes[i : i + _CHUNK], intrinsics, lidar2cam, image_size, near)
                 for i in range(0, boxes.shape[0], _CHUNK)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    width, height = float(image_size[0]), float(image_size[1])
    m = boxes.shape[0]
    out = np.zeros((m, 4))
    if m == 0:
        return out, np.zeros(0, dtype=bool)
    lidar2cam = np.asarray(lidar2cam, dtype=np.float64)
    corners = box_corners(boxes) @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]
    # Fast path: a box wholly in front of the near plane whose corners all land in the image projects to the
    # extent of its corners; only the others need the clipping below.
    front = (corners[..., 2] >= near).all(axis=1)
    uvc = _pixels(corners[front], intrinsics)
    in_img = ((uvc[..., 0] >= 0) & (uvc[..., 0] <= width) & (uvc[..., 1] >= 0) & (uvc[..., 1] <= height)).all(axis=1)
    easy = np.flatnonzero(front)[in_img]
    out[easy] = np.concatenate([uvc[in_img].min(axis=1), uvc[in_img].max(axis=1)], axis=1)
    visible_easy = np.zeros(m, dtype=bool)
    visible_easy[easy] = (out[easy, 2] > out[easy, 0]) & (out[easy, 3] > out[easy, 1])
    # Boxes in front but crossing the image border: clip the hull of their 8 corners (28 pairs per line).
    border = np.flatnonzero(front)[~in_img]
    if len(border):
        out[border], visible_easy[border] = _extent_in_image(
            corners[border], np.ones((len(border), 8), bool), intrinsics, width, height, BOX_EDGES)
    # Boxes crossing the near plane: their clipped solid has up to 20 vertices.
    cut = np.flatnonzero(~front)
    if len(cut):
        verts, valid = clip_boxes_to_near_plane(corners[cut], near)
        out[cut], visible_easy[cut] = _extent_in_image(verts, valid, intrinsics, width, height)
    return out, visible_easy


def _extent_in_image(verts: np.ndarray, valid: np.ndarray, intrinsics: np.ndarray, width: float, height: float,
                     edges: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Extent of ``conv(projected vertices) & image`` for (M, K, 3) camera-frame vertices in front of the camera,
    with (M, K) validity (``edges``: see :func:`_convex_extent_on_line`); returns (M, 4) extents and (M,) whether
    the intersection has area."""
    m = verts.shape[0]
    out = np.zeros((m, 4))
    uv = _pixels(verts, intrinsics)
    uv = np.where(valid[..., None], uv, 0.0)
    u, v = uv[..., 0], uv[..., 1]

    inside = valid & (u >= 0) & (u <= width) & (v >= 0) & (v <= height)
    x1 = np.where(inside, u, np.inf).min(axis=1)
    x2 = np.where(inside, u, -np.inf).max(axis=1)
    y1 = np.where(inside, v, np.inf).min(axis=1)
    y2 = np.where(inside, v, -np.inf).max(axis=1)
    # Where the polygon crosses an image border, the crossing segment (clipped to the border) adds extent.
    for along, across, line, limit, is_u in (
        (u, v, 0.0, height, True), (u, v, width, height, True),
        (v, u, 0.0, width, False), (v, u, height, width, False),
    ):
        # Only polygons with vertices on both sides of (or on) the line can meet it.
        rows = np.flatnonzero((valid & (along <= line)).any(axis=1) & (valid & (along >= line)).any(axis=1))
        if len(rows) == 0:
            continue
        lo, hi = np.full(m, np.inf), np.full(m, -np.inf)
        lo[rows], hi[rows] = _convex_extent_on_line(along[rows], across[rows], valid[rows], line, edges)
        lo, hi = np.maximum(lo, 0.0), np.minimum(hi, limit)
        hit = lo <= hi
        if is_u:
            x1 = np.where(hit, np.minimum(x1, line), x1)
            x2 = np.where(hit, np.maximum(x2, line), x2)
            y1 = np.where(hit, np.minimum(y1, lo), y1)
            y2 = np.where(hit, np.maximum(y2, hi), y2)
        else:
            y1 = np.where(hit, np.minimum(y1, line), y1)
            y2 = np.where(hit, np.maximum(y2, line), y2)
            x1 = np.where(hit, np.minimum(x1, lo), x1)
            x2 = np.where(hit, np.maximum(x2, hi), x2)
    visible = np.isfinite(x1) & np.isfinite(y1) & (x2 > x1) & (y2 > y1)
    out[visible] = np.stack([x1, y1, x2, y2], axis=1)[visible]
    return out, visible
