"""Synthetic LiDAR scenes the localizer and selector tests share: a front camera, a road and the faces of a box that
the sensor sees."""
from __future__ import annotations

import numpy as np

from hqov3d.geometry.camera import Camera

K = np.array([[1000.0, 0.0, 800.0], [0.0, 1000.0, 450.0], [0.0, 0.0, 1.0]])
# LiDAR x forward, y left, z up -> camera x right, y down, z forward.
LIDAR2CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
CAMERA = Camera("CAM", K, LIDAR2CAM, (1600, 900))


def road_points(rng: np.random.Generator, slope: float = 0.03) -> np.ndarray:
    """20000 returns of a road 1.8 m below the sensor, rising by ``slope`` along x, with 2 cm noise."""
    xy = rng.uniform(-40, 40, (20000, 2))
    z = -1.8 + slope * xy[:, 0] + rng.normal(0, 0.02, len(xy))
    return np.column_stack([xy, z])


def surface_points(box: np.ndarray, rng: np.random.Generator, n: int = 300) -> np.ndarray:
    """``n`` points on the faces of ``box`` that face the LiDAR at the origin."""
    local = rng.uniform(-0.5, 0.5, (n, 3))
    axis = rng.integers(0, 2, n)
    c, s = np.cos(box[6]), np.sin(box[6])
    to_sensor = -np.array([c * box[0] + s * box[1], -s * box[0] + c * box[1]])
    local[np.arange(n), axis] = 0.5 * np.sign(to_sensor[axis])
    local *= box[3:6]
    return np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1) + box[:3]
