"""The synthetic ego vehicle's sensors: a nuScenes-like 32-beam LiDAR and six cameras.

Mounting positions, orientations, intrinsics and capture-time offsets are those of a nuScenes vehicle
(rounded from a v1.0-mini calibration): the LiDAR frame has +y forward and +x to the right, and each camera
fires a few tens of milliseconds before the LiDAR sweep's timestamp, so the ego moves between the sensors.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hqov3d.config import Settings, setting
from hqov3d.errors import ConfigError
from hqov3d.geometry.transforms import pose_matrix

IMAGE_SIZE = (1600, 900)

#: channel -> (translation in ego, rotation quaternion wxyz (camera -> ego), (fx, fy, cx, cy), time offset s)
CAMERA_RIG: dict[str, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], float]] = {
    "CAM_FRONT": ((1.7008, 0.0159, 1.511), (-0.4998, 0.50303, -0.49978, 0.49737),
                  (1266.42, 1266.42, 816.27, 491.51), -0.0355),
    "CAM_FRONT_RIGHT": ((1.5508, -0.4934, 1.4957), (0.20603, -0.20269, 0.68245, -0.67136),
                        (1260.85, 1260.85, 807.97, 495.33), -0.0276),
    "CAM_BACK_RIGHT": ((1.0149, -0.4806, 1.5624), (-0.12281, 0.1324, 0.70043, -0.6905),
                       (1259.51, 1259.51, 807.25, 501.2), -0.0201),
    "CAM_BACK": ((0.0283, 0.0035, 1.5791), (0.50379, -0.4974, -0.49419, 0.50455),
                 (809.22, 809.22, 829.22, 481.78), -0.0104),
    "CAM_BACK_LEFT": ((1.0357, 0.4848, 1.591), (-0.69242, 0.70316, 0.11648, -0.11203),
                      (1256.74, 1256.74, 792.11, 492.78), -0.0005),
    "CAM_FRONT_LEFT": ((1.5239, 0.4946, 1.5093), (0.67573, -0.67363, 0.21214, -0.21123),
                       (1272.6, 1272.6, 826.62, 479.75), -0.0431),
}

#: LIDAR_TOP -> ego: +90 degrees about z (lidar +y = ego forward), 1.84 m up.
LIDAR_TRANSLATION = (0.9437, 0.0, 1.8402)
LIDAR_ROTATION = (0.70710678, 0.0, 0.0, -0.70710678)


@dataclass(frozen=True)
class LidarSpec(Settings):
    """A spinning multi-beam LiDAR (defaults: Velodyne HDL-32E as on nuScenes' vehicles).

    Attributes:
        elevations_deg: beam elevations, lowest first.
        azimuth_steps: firings per revolution and beam.
        min_range, max_range: metres; returns outside are lost.
        range_noise: standard deviation of the range error, metres.
        dropout: probability that a return is lost regardless of the surface.
        reference_range: range (m) at which a surface of reflectivity 1 at normal incidence returns with
            certainty; weaker returns fall off with the square of the range.
    """

    elevations_deg: tuple[float, ...] = setting(tuple(np.linspace(-30.67, 10.67, 32).round(3)), ge=-90.0, le=90.0)
    azimuth_steps: int = setting(1084, ge=1, le=100_000)
    min_range: float = setting(1.0, ge=0.0)
    max_range: float = setting(80.0, gt=0.0)
    range_noise: float = setting(0.02, ge=0.0)
    dropout: float = setting(0.01, ge=0.0, le=1.0)
    reference_range: float = setting(45.0, gt=0.0)

    def check(self) -> None:
        if not self.elevations_deg or not self.min_range < self.max_range:
            raise ConfigError("elevations_deg needs a beam, and min_range must be below max_range")

    def directions(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit ray directions in the LiDAR frame, beam-major within each azimuth column.

        Returns:
            dirs (A*B, 3), column index (A*B,), beam index (A*B,) with A azimuth steps and B beams.
        """
        beams = len(self.elevations_deg)
        az = np.arange(self.azimuth_steps) * (2 * np.pi / self.azimuth_steps)
        az = az[:, None] + rng.normal(0, 0.0005, (self.azimuth_steps, beams))
        el = np.deg2rad(np.asarray(self.elevations_deg))[None, :] + rng.normal(0, 0.0003, az.shape)
        dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
        col = np.repeat(np.arange(self.azimuth_steps), beams)
        beam = np.tile(np.arange(beams), self.azimuth_steps)
        return dirs.reshape(-1, 3), col, beam


@dataclass(frozen=True)
class CameraSpec:
    """One camera of the rig: name, intrinsics, camera->ego transform and capture-time offset."""

    name: str
    intrinsics: np.ndarray
    cam2ego: np.ndarray
    time_offset: float
    image_size: tuple[int, int] = IMAGE_SIZE
    rotation_wxyz: tuple[float, ...] = field(default=(1.0, 0.0, 0.0, 0.0))
    translation: tuple[float, ...] = field(default=(0.0, 0.0, 0.0))


def camera_specs() -> list[CameraSpec]:
    """The six cameras in nuScenes' order."""
    out = []
    for name, (trans, rot, (fx, fy, cx, cy), offset) in CAMERA_RIG.items():
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        out.append(CameraSpec(name, k, pose_matrix(trans, rot), offset, IMAGE_SIZE, rot, trans))
    return out


def lidar2ego() -> np.ndarray:
    """(4, 4) LIDAR_TOP -> ego transform."""
    return pose_matrix(LIDAR_TRANSLATION, LIDAR_ROTATION)
