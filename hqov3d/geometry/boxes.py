"""The one box convention of hqov3d (its conversions at the edges: :mod:`hqov3d.geometry.box_conversions`).

A box array has shape ``(N, 7)``: ``[x, y, z, l, w, h, yaw]`` in the LiDAR frame.

* ``x, y, z``  the box's geometric centre (``z`` is the *vertical centre*, not the bottom);
* ``l``        extent along the box's heading (its local +x axis);
* ``w``        extent across the heading (local +y);
* ``h``        vertical extent (local +z, the LiDAR frame's +z);
* ``yaw``      rotation about +z from the frame's +x axis to the heading, radians, counter-clockwise seen
  from above, wrapped to ``[-pi, pi)``.

This is OpenPCDet's and mmdetection3d (>= 1.0) LiDAR convention with the centre moved to mid-height. Every
loader converts into it and every writer converts out of it; nothing in between sees another convention.
Corner order (``box_corners``): bottom face 0-3, top face 4-7, each face counter-clockwise from the
front-left corner: ``(+l/2, +w/2), (-l/2, +w/2), (-l/2, -w/2), (+l/2, -w/2)``. Seen from behind the box, its
front (+x, the heading) farther away, up and to the right::

              4 -------- 7      front face (+x): 0 3 7 4       z
             /|         /|                                      |  x (heading)
            5 -------- 6 |                                      | /
            | 0 -------|-3                                      |/
            |/         |/                                y <----o
            1 -------- 2        back face (-x): 1 2 6 5

``l`` along the local x axis, ``w`` along y (to the left), ``h`` along z; ``(x, y, z)`` is the centre.
"""
from __future__ import annotations

import numpy as np

BOX_DIM = 7

#: Unit corner offsets in the box frame, shape (8, 3); multiply by (l, w, h).
_UNIT_CORNERS = np.array(
    [
        [0.5, 0.5, -0.5], [-0.5, 0.5, -0.5], [-0.5, -0.5, -0.5], [0.5, -0.5, -0.5],
        [0.5, 0.5, 0.5], [-0.5, 0.5, 0.5], [-0.5, -0.5, 0.5], [0.5, -0.5, 0.5],
    ]
)
#: The 12 edges of a box as pairs of corner indices, shape (12, 2).
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)
#: The 6 faces as corner indices, counter-clockwise seen from outside, shape (6, 4).
BOX_FACES = np.array(
    [[0, 3, 2, 1], [4, 5, 6, 7], [0, 4, 7, 3], [1, 2, 6, 5], [0, 1, 5, 4], [3, 7, 6, 2]]
)


def as_boxes(boxes: np.ndarray, name: str = "boxes", allow_empty: bool = True) -> np.ndarray:
    """Validate and return boxes as a float64 array.

    Args:
        boxes: array-like of shape (N, 7) (a single (7,) box is promoted to (1, 7)).
        name: what to call the array in error messages.
        allow_empty: whether N = 0 is accepted.

    Returns:
        (N, 7) float64 array.

    Raises:
        ValueError: wrong shape, non-finite values or non-positive sizes.
    """
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == BOX_DIM:
        arr = arr[None]
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, BOX_DIM)
    if arr.ndim != 2 or arr.shape[1] != BOX_DIM:
        raise ValueError(f"{name} must have shape (N, 7) [x, y, z, l, w, h, yaw], got {arr.shape}")
    if not allow_empty and arr.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        raise ValueError(f"{name} has non-finite values in rows {bad[:10].tolist()}")
    if np.any(arr[:, 3:6] <= 0):
        bad = np.flatnonzero(np.any(arr[:, 3:6] <= 0, axis=1))
        raise ValueError(f"{name} has non-positive sizes in rows {bad[:10].tolist()}")
    return arr


def half_turn(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi/2, pi/2): a heading modulo a half-turn (a box and its half-turn are one solid)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi / 2) % np.pi - np.pi / 2


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (any shape) to ``[-pi, pi)``."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def heading_vectors(yaw: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) unit headings ``(cos yaw, sin yaw, 0)`` of (N,) yaws, rotated by a (3, 3) ``rotation`` if given (a
    box's heading in another frame)."""
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(len(yaw))], axis=1)
    return heading if rotation is None else heading @ np.asarray(rotation, dtype=np.float64).T


def box_frame_xy(offsets: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal offsets from box centres in the boxes' own frames: ``(..., 2)`` offsets and yaws broadcastable to
    ``offsets[..., 0]`` give (along the length, across it), each of that shape."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * offsets[..., 0] + s * offsets[..., 1], -s * offsets[..., 0] + c * offsets[..., 1]


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners of boxes in the boxes' frame.

    Args:
        boxes: (N, 7) boxes.

    Returns:
        (N, 8, 3) corners in the order documented in the module docstring.
    """
    boxes = as_boxes(boxes)
    local = _UNIT_CORNERS[None] * boxes[:, None, 3:6]
    c, s = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])  # the yaw rotation, written out: the hot paths call this
    out = np.empty_like(local)
    out[..., 0] = c * local[..., 0] - s * local[..., 1] + boxes[:, 0:1]
    out[..., 1] = s * local[..., 0] + c * local[..., 1] + boxes[:, 1:2]
    out[..., 2] = local[..., 2] + boxes[:, 2:3]
    return out


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """Bird's-eye-view footprint corners, counter-clockwise.

    Args:
        boxes: (N, 7) boxes.

    Returns:
        (N, 4, 2) xy corners.
    """
    return box_corners(boxes)[:, :4, :2]


def points_in_boxes(points: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Which points lie inside which boxes (boundary included).

    Args:
        points: (P, >=3) points; only x, y, z are used.
        boxes: (M, 7) boxes in the same frame.
        margin: metres added to every half-extent (may be negative).

    Returns:
        (P, M) boolean matrix.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must have shape (P, >=3), got {points.shape}")
    boxes = as_boxes(boxes)
    xyz = points[:, :3].astype(np.float64, copy=False)
    out = np.zeros((xyz.shape[0], boxes.shape[0]), dtype=bool)
    if boxes.shape[0] == 0 or xyz.shape[0] == 0:
        return out
    half = boxes[:, 3:6] / 2.0 + margin
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    # Chunk over boxes so that P x M temporaries stay small for large clouds.
    chunk = max(1, int(4e6 // max(xyz.shape[0], 1)))
    for start in range(0, boxes.shape[0], chunk):
        sl = slice(start, start + chunk)
        out[:, sl] = _inside(xyz, boxes[sl], c[sl], s[sl], half[sl])
    return out


def points_in_boxes_batched(points: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """:func:`points_in_boxes` of B problems at once: (B, P, 3) points against their own (B, M, 7) boxes, (B, P, M).
    Each answer is computed as :func:`points_in_boxes` computes it, so it is the same as the problem's alone."""
    points, boxes = np.asarray(points, dtype=np.float64), np.asarray(boxes, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 3 or boxes.ndim != 3 or boxes.shape[2] != BOX_DIM \
            or len(points) != len(boxes):
        raise ValueError(f"points and boxes must be (B, P, 3) and (B, M, 7), got {points.shape} and {boxes.shape}")
    return _inside(points, boxes, np.cos(boxes[..., 6]), np.sin(boxes[..., 6]), boxes[..., 3:6] / 2.0 + margin)


def _inside(xyz: np.ndarray, boxes: np.ndarray, c: np.ndarray, s: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The test of :func:`points_in_boxes`: (..., P, 3) points against (..., M, 7) boxes with their (..., M) cosines
    and sines of yaw and (..., M, 3) half extents (margin included); (..., P, M)."""
    dx = xyz[..., :, 0:1] - boxes[..., None, :, 0]
    dy = xyz[..., :, 1:2] - boxes[..., None, :, 1]
    dz = xyz[..., :, 2:3] - boxes[..., None, :, 2]
    c, s = c[..., None, :], s[..., None, :]
    local_x = dx * c + dy * s
    local_y = -dx * s + dy * c
    return ((np.abs(local_x) <= half[..., None, :, 0]) & (np.abs(local_y) <= half[..., None, :, 1])
            & (np.abs(dz) <= half[..., None, :, 2]))


def count_points_in_boxes(points: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Number of points inside each box.

    Args:
        points: (P, >=3) points.
        boxes: (M, 7) boxes.
        margin: see ``points_in_boxes``.

    Returns:
        (M,) int64 counts.
    """
    return points_in_boxes(points, boxes, margin).sum(axis=0).astype(np.int64)


def transform_boxes(boxes: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a rigid transform to boxes.

    The heading vector is rotated and projected onto the new xy plane, so a transform with a little roll or
    pitch (a LiDAR mounted slightly tilted) still gives the heading an upright box would have.

    Args:
        boxes: (N, 7) boxes in frame A.
        transform: (4, 4) rigid transform from frame A to frame B.

    Returns:
        (N, 7) boxes in frame B.
    """
    boxes = as_boxes(boxes)
    transform = np.asarray(transform, dtype=np.float64)
    if transform.shape != (4, 4):
        raise ValueError(f"transform must be (4, 4), got {transform.shape}")
    rot, trans = transform[:3, :3], transform[:3, 3]
    out = boxes.copy()
    out[:, :3] = boxes[:, :3] @ rot.T + trans
    heading = heading_vectors(boxes[:, 6], rot)
    out[:, 6] = wrap_angle(np.arctan2(heading[:, 1], heading[:, 0]))
    return out
