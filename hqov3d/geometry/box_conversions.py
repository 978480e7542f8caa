"""Conversions between hqov3d boxes (:mod:`hqov3d.geometry.boxes`) and the nuScenes and KITTI label conventions."""
from __future__ import annotations

import numpy as np

from hqov3d.geometry.boxes import BOX_DIM, as_boxes, heading_vectors, wrap_angle


# ----------------------------------------------------------------------------------------------------------
# nuScenes: devkit Box objects, global frame, size as (w, l, h), orientation as a quaternion.
# ----------------------------------------------------------------------------------------------------------
def boxes_to_nuscenes(
    boxes: np.ndarray,
    lidar2global: np.ndarray,
    names: list[str] | None = None,
    scores: np.ndarray | None = None,
    velocities: np.ndarray | None = None,
) -> list:
    """Convert LiDAR-frame boxes to nuscenes-devkit ``Box`` objects in the global frame.

    Args:
        boxes: (N, 7) boxes in the LiDAR frame.
        lidar2global: (4, 4) rigid LiDAR-to-global transform (``ego2global @ lidar2ego``).
        names: N class names (default ``""``).
        scores: (N,) scores (default NaN, as the devkit does).
        velocities: (N, 2) or (N, 3) velocities in the LiDAR frame, rotated into the global frame.

    Returns:
        N ``nuscenes.utils.data_classes.Box`` objects (centre, ``wlh``, ``orientation``) in the global frame.
    """
    from nuscenes.utils.data_classes import Box
    from pyquaternion import Quaternion

    boxes = as_boxes(boxes)
    lidar2global = np.asarray(lidar2global, dtype=np.float64)
    rot = Quaternion(matrix=lidar2global[:3, :3], rtol=1e-4, atol=1e-4)
    out = []
    for i, b in enumerate(boxes):
        vel = (np.nan, np.nan, np.nan)
        if velocities is not None:
            v = np.zeros(3)
            v[: np.shape(velocities)[1]] = velocities[i]
            vel = tuple(lidar2global[:3, :3] @ v)
        box = Box(
            center=b[:3].tolist(),
            size=[b[4], b[3], b[5]],
            orientation=Quaternion(axis=[0.0, 0.0, 1.0], angle=float(b[6])),
            label=np.nan,
            score=float(scores[i]) if scores is not None else np.nan,
            velocity=vel,
            name=names[i] if names is not None else "",
        )
        box.rotate(rot)
        box.translate(lidar2global[:3, 3])
        out.append(box)
    return out


def boxes_to_global(boxes: np.ndarray, lidar2global: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`boxes_to_nuscenes` makes of (N, 7) LiDAR-frame boxes, as arrays and without the devkit (whose
    import costs a second): (N, 3) global centres, (N, 3) sizes as ``wlh`` and (N, 4) orientations (w, x, y, z).
    The arithmetic is the devkit ``Box``'s own (``rotate`` then ``translate``), so the numbers are the same."""
    from pyquaternion import Quaternion

    boxes = as_boxes(boxes)
    lidar2global = np.asarray(lidar2global, dtype=np.float64)
    rot = Quaternion(matrix=lidar2global[:3, :3], rtol=1e-4, atol=1e-4)
    rot_matrix = rot.rotation_matrix
    centres, wlh, quats = np.zeros((len(boxes), 3)), np.zeros((len(boxes), 3)), np.zeros((len(boxes), 4))
    for i, b in enumerate(boxes):  # one np.dot per box, as Box.rotate does (a batched product may round otherwise)
        centre = np.dot(rot_matrix, np.array(b[:3].tolist()))
        centre += lidar2global[:3, 3]
        centres[i], wlh[i] = centre, [b[4], b[3], b[5]]
        quats[i] = (rot * Quaternion(axis=[0.0, 0.0, 1.0], angle=float(b[6]))).elements
    return centres, wlh, quats


def boxes_from_nuscenes(nusc_boxes: list, global2lidar: np.ndarray) -> np.ndarray:
    """Convert nuscenes-devkit ``Box`` objects in the global frame to LiDAR-frame boxes.

    Args:
        nusc_boxes: N ``Box`` objects (centre, ``wlh``, ``orientation``) in the global frame.
        global2lidar: (4, 4) rigid global-to-LiDAR transform.

    Returns:
        (N, 7) boxes.
    """
    if len(nusc_boxes) == 0:
        return np.zeros((0, BOX_DIM))
    global2lidar = np.asarray(global2lidar, dtype=np.float64)
    rot, trans = global2lidar[:3, :3], global2lidar[:3, 3]
    centers = np.array([b.center for b in nusc_boxes], dtype=np.float64) @ rot.T + trans
    wlh = np.array([b.wlh for b in nusc_boxes], dtype=np.float64)
    # The box's own x axis (its heading, possibly tilted) expressed in the LiDAR frame.
    heading = np.array([b.orientation.rotation_matrix[:, 0] for b in nusc_boxes]) @ rot.T
    yaw = wrap_angle(np.arctan2(heading[:, 1], heading[:, 0]))
    return np.concatenate([centers, wlh[:, [1, 0, 2]], yaw[:, None]], axis=1)


# ----------------------------------------------------------------------------------------------------------
# KITTI: rectified camera-0 frame (x right, y down, z forward), bottom centre, (h, w, l), rotation_y.
# ----------------------------------------------------------------------------------------------------------
def boxes_to_kitti(boxes: np.ndarray, rect_from_lidar: np.ndarray) -> np.ndarray:
    """Convert LiDAR-frame boxes to KITTI label geometry.

    Args:
        boxes: (N, 7) boxes in the LiDAR (velodyne) frame.
        rect_from_lidar: (4, 4) rigid transform velodyne -> rectified camera 0 (``R0_rect @ Tr_velo_to_cam``).

    Returns:
        (N, 8) ``[h, w, l, x, y, z, rotation_y, alpha]``: location is the bottom centre in the rectified
        camera frame, ``alpha`` the observation angle ``rotation_y - atan2(x, z)`` wrapped to [-pi, pi).
    """
    boxes = as_boxes(boxes)
    rect_from_lidar = np.asarray(rect_from_lidar, dtype=np.float64)
    rot, trans = rect_from_lidar[:3, :3], rect_from_lidar[:3, 3]
    loc = boxes[:, :3] @ rot.T + trans
    loc[:, 1] += boxes[:, 5] / 2.0  # camera y points down: KITTI locates the bottom centre
    heading = heading_vectors(boxes[:, 6], rot)
    # KITTI's heading vector in the camera frame is (cos ry, 0, -sin ry).
    rotation_y = wrap_angle(np.arctan2(-heading[:, 2], heading[:, 0]))
    alpha = wrap_angle(rotation_y - np.arctan2(loc[:, 0], loc[:, 2]))
    return np.concatenate(
        [boxes[:, [5, 4, 3]], loc, rotation_y[:, None], alpha[:, None]], axis=1
    )


def boxes_from_kitti(kitti: np.ndarray, rect_from_lidar: np.ndarray) -> np.ndarray:
    """Convert KITTI label geometry to LiDAR-frame boxes.

    Args:
        kitti: (N, 7) ``[h, w, l, x, y, z, rotation_y]`` (bottom centre in the rectified camera-0 frame);
            extra columns are ignored.
        rect_from_lidar: (4, 4) rigid transform velodyne -> rectified camera 0.

    Returns:
        (N, 7) boxes in the LiDAR frame.
    """
    kitti = np.asarray(kitti, dtype=np.float64)
    if kitti.ndim != 2 or kitti.shape[1] < 7:
        raise ValueError(f"KITTI boxes must have shape (N, >=7) [h, w, l, x, y, z, ry], got {kitti.shape}")
    lidar_from_rect = np.linalg.inv(np.asarray(rect_from_lidar, dtype=np.float64))
    rot, trans = lidar_from_rect[:3, :3], lidar_from_rect[:3, 3]
    h, w, length = kitti[:, 0], kitti[:, 1], kitti[:, 2]
    centre_rect = kitti[:, 3:6].copy()
    centre_rect[:, 1] -= h / 2.0  # camera y points down: the vertical centre is above the bottom
    centre = centre_rect @ rot.T + trans
    ry = kitti[:, 6]
    heading = np.stack([np.cos(ry), np.zeros_like(ry), -np.sin(ry)], axis=1) @ rot.T
    yaw = wrap_angle(np.arctan2(heading[:, 1], heading[:, 0]))
    return np.concatenate([centre, np.stack([length, w, h], axis=1), yaw[:, None]], axis=1)
