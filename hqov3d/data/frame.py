"""The data model every loader yields: ``Camera`` and ``Frame``.

Boxes follow :mod:`hqov3d.geometry.boxes` (``(N, 7)`` ``[x, y, z_center, l, w, h, yaw]``, LiDAR frame).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hqov3d.data.errors import DataError
from hqov3d.geometry.boxes import as_boxes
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


@dataclass(eq=False)
class Frame:
    """One LiDAR sweep (possibly with earlier sweeps merged in) and its cameras and annotations.

    Attributes:
        frame_id: sample token (nuScenes / mmdet3d) or frame number (KITTI).
        points: (N, C) float32 points in the LiDAR frame; the first three channels are x, y, z.
        point_channels: C channel names, e.g. ``("x", "y", "z", "intensity", "ring")``.
        cameras: cameras by name, in the dataset's order.
        gt_boxes: (M, 7) ground-truth boxes (may be empty).
        gt_names: M class names (nuScenes detection names where the data has them).
        gt_num_points: (M,) LiDAR points per box as the dataset states it, if it does.
        gt_track_ids: M ids of the same object across a sequence's frames, where the data has them.
        lidar2global: (4, 4) LiDAR -> global transform, where known (nuScenes-like data).
        timestamp: seconds, where known.
        source: the file or dataset this frame came from (for messages).
        dataset: loader kind: ``nuscenes``, ``mmdet3d``, ``kitti``, ``kitti-tracking`` or ``argoverse``.
        meta: loader-specific extras (scene name, lidar path, ...).
    """

    frame_id: str
    points: np.ndarray
    point_channels: tuple[str, ...]
    cameras: dict[str, Camera]
    gt_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    gt_names: tuple[str, ...] = ()
    gt_num_points: np.ndarray | None = None
    gt_track_ids: tuple[str, ...] | None = None
    lidar2global: np.ndarray | None = None
    timestamp: float | None = None
    source: str = ""
    dataset: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        def fail(reason: str) -> DataError:
            return DataError(reason, self.source or None, self.frame_id)

        pts = np.asarray(self.points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise fail(f"points must have shape (N, >=3), got {pts.shape}")
        if len(self.point_channels) != pts.shape[1] or tuple(self.point_channels[:3]) != ("x", "y", "z"):
            raise fail(f"point channels {self.point_channels} do not describe a (N, {pts.shape[1]}) cloud")
        if pts.shape[0] == 0:
            raise fail("empty point cloud")
        if not np.all(np.isfinite(pts)):
            raise fail(f"{int((~np.isfinite(pts)).any(axis=1).sum())} points have NaN/inf values")
        self.points = pts.astype(np.float32, copy=False)
        self.point_channels = tuple(self.point_channels)
        try:
            self.gt_boxes = as_boxes(self.gt_boxes, "gt_boxes")
        except ValueError as exc:
            raise fail(str(exc)) from exc
        self.gt_names = tuple(str(n) for n in self.gt_names)
        if len(self.gt_names) != len(self.gt_boxes):
            raise fail(f"{len(self.gt_boxes)} gt boxes but {len(self.gt_names)} names")
        if self.gt_num_points is not None:
            self.gt_num_points = np.asarray(self.gt_num_points, dtype=np.int64)
            if self.gt_num_points.shape != (len(self.gt_boxes),):
                raise fail(f"gt_num_points has shape {self.gt_num_points.shape}, expected ({len(self.gt_boxes)},)")
        if self.gt_track_ids is not None:
            self.gt_track_ids = tuple(str(t) for t in self.gt_track_ids)
            if len(self.gt_track_ids) != len(self.gt_boxes):
                raise fail(f"{len(self.gt_boxes)} gt boxes but {len(self.gt_track_ids)} track ids")
        if self.lidar2global is not None:
            try:
                self.lidar2global = check_rigid(self.lidar2global, "lidar2global")
            except ValueError as exc:
                raise fail(str(exc)) from exc

    @property
    def xyz(self) -> np.ndarray:
        """(N, 3) point coordinates."""
        return self.points[:, :3]

    def channel(self, name: str) -> np.ndarray:
        """(N,) values of one point channel."""
        if name not in self.point_channels:
            raise KeyError(f"frame {self.frame_id} has no point channel {name!r}; it has {self.point_channels}")
        return self.points[:, self.point_channels.index(name)]

    def camera(self, name: str) -> Camera:
        """The camera called ``name``.

        Raises:
            DataError: no such camera (the message lists the frame's cameras).
        """
        if name not in self.cameras:
            raise DataError(f"no camera {name!r}; this frame has {sorted(self.cameras)}", self.source or None,
                            self.frame_id)
        return self.cameras[name]
