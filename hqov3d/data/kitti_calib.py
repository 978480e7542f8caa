"""A KITTI calibration file (object benchmark keys, or the tracking names ``R_rect``, ``Tr_velo_cam``) as the camera
matrix and the transforms the loaders use (the split of ``P2 = K [I | t]`` is described in :mod:`hqov3d.data.kitti`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hqov3d.data.io import read_text
from hqov3d.errors import DataError
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.transforms import check_rigid

_PROJECTION_KEYS = {"image_2": "P2", "image_3": "P3", "image_02": "P2", "image_03": "P3"}


class KittiCalib:
    """Parsed ``calib/*.txt`` (object benchmark keys, or the tracking names ``R_rect``, ``Tr_velo_cam``).

    Attributes:
        intrinsics: (3, 3) camera matrix of the chosen camera (``P2[:, :3]`` for image_2 / image_02).
        rect_from_lidar: (4, 4) velodyne -> rectified camera 0.
        lidar2cam: (4, 4) velodyne -> the chosen camera.
    """

    def __init__(self, path: Path, frame: str, camera: str = "image_2"):
        self.path = path
        if not path.is_file():
            raise DataError("calibration file does not exist", path, frame)
        values: dict[str, np.ndarray] = {}
        for line_no, line in enumerate(read_text(path, "calibration file", frame).splitlines(), 1):
            if ":" not in line:
                continue
            key, _, rest = line.partition(":")
            try:
                numbers = np.array([float(x) for x in rest.split()], dtype=np.float64)
            except ValueError as exc:
                raise DataError(f"line {line_no} ({key.strip()}): {exc}", path, frame) from exc
            if not np.all(np.isfinite(numbers)):  # a NaN matrix would project every point nowhere, silently
                raise DataError(f"line {line_no} ({key.strip()}): non-finite values {numbers.tolist()}", path, frame)
            values[key.strip()] = numbers
        proj_key = _PROJECTION_KEYS.get(camera)
        if proj_key is None:
            raise DataError(f"unknown KITTI camera {camera!r}; use image_2 or image_3 (tracking: image_02, "
                            "image_03)", path, frame)

        def get(key: str, size: int, alt: str | None = None) -> np.ndarray:
            val = values.get(key, values.get(alt) if alt else None)
            if val is None:
                needed = f" (the projection of camera {camera})" if key == proj_key else ""
                raise DataError(f"missing {key}" + (f" (or {alt})" if alt else "") + needed, path, frame)
            if val.size != size:
                raise DataError(f"{key} has {val.size} values, expected {size}", path, frame)
            return val

        proj = get(proj_key, 12).reshape(3, 4)
        r0 = np.eye(4)
        r0[:3, :3] = get("R0_rect", 9, "R_rect").reshape(3, 3)
        velo = np.eye(4)
        velo[:3, :] = get("Tr_velo_to_cam", 12, "Tr_velo_cam").reshape(3, 4)
        try:
            check_rigid(r0, "R0_rect")
            check_rigid(velo, "Tr_velo_to_cam")
        except ValueError as exc:
            raise DataError(str(exc), path, frame) from exc
        self.intrinsics = proj[:, :3].copy()
        if abs(np.linalg.det(self.intrinsics)) < 1e-9:
            raise DataError(f"{proj_key} has a singular camera matrix", path, frame)
        shift = np.eye(4)
        shift[:3, 3] = np.linalg.solve(self.intrinsics, proj[:, 3])
        self.rect_from_lidar = r0 @ velo
        self.lidar2cam = shift @ self.rect_from_lidar

    def camera(self, name: str, size: tuple[int, int], image_path: Path | None, frame: str) -> Camera:
        """A :class:`Camera` with this calibration (``size`` = (width, height))."""
        try:
            return Camera(name, self.intrinsics, self.lidar2cam, size, image_path)
        except ValueError as exc:
            raise DataError(f"bad calibration: {exc}", self.path, frame) from exc
