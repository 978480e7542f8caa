"""The data model every loader yields: ``Frame`` (with its :class:`~hqov3d.geometry.camera.Camera` objects).

Boxes follow :mod:`hqov3d.geometry.boxes` (``(N, 7)`` ``[x, y, z_center, l, w, h, yaw]``, LiDAR frame).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hqov3d.errors import DataError
from hqov3d.geometry.boxes import as_boxes
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.transforms import check_rigid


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
