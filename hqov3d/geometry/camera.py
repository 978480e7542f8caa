"""A calibrated pinhole camera: intrinsics, LiDAR -> camera extrinsics, image size; projection of points and boxes."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hqov3d.errors import DataError
from hqov3d.geometry.iou import iou_2d_paired
from hqov3d.geometry.projection import ProjectedPoints, project_boxes, project_points
from hqov3d.geometry.transforms import check_intrinsics, check_rigid, invert_rigid


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated camera of one frame.

    Attributes:
        name: channel name, e.g. ``CAM_FRONT`` or ``image_2``.
        intrinsics: (3, 3) pinhole matrix.
        lidar2cam: (4, 4) rigid LiDAR -> camera (x right, y down, z forward) transform at the image's timestamp.
        image_size: (width, height) in pixels.
        image_path: the image file, if any.
    """

    name: str
    intrinsics: np.ndarray
    lidar2cam: np.ndarray
    image_size: tuple[int, int]
    image_path: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "intrinsics", check_intrinsics(self.intrinsics, f"camera {self.name} intrinsics"))
        object.__setattr__(self, "lidar2cam", check_rigid(self.lidar2cam, f"camera {self.name} lidar2cam"))
        width, height = (int(v) for v in self.image_size)
        if width <= 0 or height <= 0:
            raise ValueError(f"camera {self.name} image size must be positive, got {self.image_size}")
        object.__setattr__(self, "image_size", (width, height))
        if self.image_path is not None:
            object.__setattr__(self, "image_path", Path(self.image_path))

    @property
    def cam2lidar(self) -> np.ndarray:
        """(4, 4) camera -> LiDAR transform."""
        return invert_rigid(self.lidar2cam)

    @property
    def center(self) -> np.ndarray:
        """(3,) optical centre in the LiDAR frame."""
        return self.cam2lidar[:3, 3]

    def project_points(self, points: np.ndarray) -> ProjectedPoints:
        """Project (N, >=3) LiDAR-frame points; see :func:`hqov3d.geometry.projection.project_points`."""
        return project_points(points, self.intrinsics, self.lidar2cam, self.image_size)

    def project_boxes(self, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """2D boxes (M, 4) of the visible part of (M, 7) boxes and a (M,) visibility mask."""
        return project_boxes(boxes, self.intrinsics, self.lidar2cam, self.image_size)

    def projected_iou(self, boxes: np.ndarray, box2d: np.ndarray) -> np.ndarray:
        """S_IoU of (M, 7) boxes: (M,) IoU of each one's projected visible part with the (4,) 2D box (or with its
        own row of (M, 4) 2D boxes), 0 where a box is not in view."""
        proj, visible = self.project_boxes(boxes)
        return np.where(visible, iou_2d_paired(proj, np.asarray(box2d, dtype=np.float64).reshape(-1, 4)), 0.0)

    def load_image(self) -> np.ndarray:
        """The image as a (H, W, 3) uint8 array.

        Raises:
            DataError: no image path, a missing or unreadable file, or a size other than ``image_size``.
        """
        from PIL import Image, UnidentifiedImageError

        if self.image_path is None:
            raise DataError(f"camera {self.name} has no image file")
        if not self.image_path.is_file():
            raise DataError(f"image of camera {self.name} does not exist", self.image_path)
        try:
            with Image.open(self.image_path) as img:
                arr = np.asarray(img.convert("RGB"))
        except (OSError, UnidentifiedImageError) as exc:
            raise DataError(f"cannot read image of camera {self.name}: {exc}", self.image_path) from exc
        if (arr.shape[1], arr.shape[0]) != self.image_size:
            raise DataError(
                f"image is {arr.shape[1]}x{arr.shape[0]} but camera {self.name} expects "
                f"{self.image_size[0]}x{self.image_size[1]}", self.image_path)
        return arr
