"""KITTI 3D object detection: ``velodyne``/``velodyne_reduced``, ``image_2``, ``calib``, ``label_2``.

Projection follows the KITTI devkit: ``image = P2 @ R0_rect @ Tr_velo_to_cam @ velo``. ``P2 = K [I | t]``
is split into the camera matrix ``K`` and a translation ``t`` (the stereo baseline), so the camera's
``lidar2cam`` is ``[I | t] @ R0_rect @ Tr_velo_to_cam``. Labels live in rectified camera 0
(``R0_rect @ Tr_velo_to_cam`` from the velodyne frame) and are converted to hqov3d boxes on load.
A full 360-degree scan is cropped to the camera's field of view by default: KITTI labels only cover it.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from hqov3d.data.dataset import Annotations, Dataset, DatasetSummary
from hqov3d.data.errors import DataError
from hqov3d.data.frame import Camera, Frame
from hqov3d.data.io import image_size_of, read_point_file
from hqov3d.geometry.boxes import boxes_from_kitti
from hqov3d.geometry.transforms import check_rigid

log = logging.getLogger(__name__)

KITTI_CHANNELS = ("x", "y", "z", "intensity")


class KittiCalib:
    """Parsed ``calib/*.txt``.

    Attributes:
        intrinsics: (3, 3) camera matrix of the chosen camera (``P2[:, :3]`` for image_2).
        rect_from_lidar: (4, 4) velodyne -> rectified camera 0.
        lidar2cam: (4, 4) velodyne -> the chosen camera.
    """

    def __init__(self, path: Path, frame: str, camera: str = "image_2"):
        self.path = path
        if not path.is_file():
            raise DataError("calibration file does not exist", path, frame)
        values: dict[str, np.ndarray] = {}
        for line_no, line in enumerate(path.read_text().splitlines(), 1):
            if ":" not in line:
                continue
            key, _, rest = line.partition(":")
            try:
                values[key.strip()] = np.array([float(x) for x in rest.split()], dtype=np.float64)
            except ValueError as exc:
                raise DataError(f"line {line_no} ({key.strip()}): {exc}", path, frame) from exc
        proj_key = {"image_2": "P2", "image_3": "P3"}.get(camera)
        if proj_key is None:
            raise DataError(f"unknown KITTI camera {camera!r}; use image_2 or image_3", path, frame)

        def get(key: str, size: int, alt: str | None = None) -> np.ndarray:
            val = values.get(key, values.get(alt) if alt else None)
            if val is None:
                raise DataError(f"missing {key}", path, frame)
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


def parse_kitti_labels(path: Path, frame: str) -> dict[str, np.ndarray | list]:
    """Parse a ``label_2`` file (15 fields, a 16th score column optional); DontCare lines are dropped.

    Returns:
        dict with ``names`` (list), ``truncated``, ``occluded``, ``alpha`` (M,), ``bbox`` (M, 4),
        ``hwl_xyz_ry`` (M, 7) and ``score`` (M,) (NaN where absent).
    """
    rows, names = [], []
    for line_no, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) not in (15, 16):
            raise DataError(f"line {line_no}: {len(fields)} fields, expected 15 or 16", path, frame)
        if fields[0] == "DontCare":
            continue
        try:
            vals = [float(x) for x in fields[1:]]
        except ValueError as exc:
            raise DataError(f"line {line_no}: {exc}", path, frame) from exc
        if len(vals) == 14:
            vals.append(np.nan)
        names.append(fields[0])
        rows.append(vals)
    arr = np.array(rows, dtype=np.float64).reshape(-1, 15)
    if not np.all(np.isfinite(arr[:, :14])):
        raise DataError("non-finite values in labels", path, frame)
    return {"names": names, "truncated": arr[:, 0], "occluded": arr[:, 1].astype(int), "alpha": arr[:, 2],
            "bbox": arr[:, 3:7], "hwl_xyz_ry": arr[:, 7:14], "score": arr[:, 14]}


class KittiDataset(Dataset):
    """Frames of a KITTI object split (``training`` by default)."""

    kind = "kitti"

    def __init__(
        self,
        root: str | Path,
        split: str = "training",
        camera: str = "image_2",
        fov_only: bool = True,
        nonfinite: str = "error",
        image_set: str | Path | None = None,
    ):
        root = Path(root)
        split_dir = root / split if (root / split).is_dir() else root
        super().__init__(split_dir)
        self.camera = camera
        self.fov_only = fov_only
        self.nonfinite = nonfinite
        velo = split_dir / "velodyne"
        if not velo.is_dir() and (split_dir / "velodyne_reduced").is_dir():
            velo = split_dir / "velodyne_reduced"
        if not velo.is_dir():
            raise DataError("no velodyne/ or velodyne_reduced/ folder: not a KITTI object split", split_dir)
        self.velodyne_dir = velo
        if image_set is not None:
            self._ids = [s.strip() for s in Path(image_set).read_text().split() if s.strip()]
        else:
            self._ids = sorted(p.stem for p in velo.glob("*.bin"))

    def frame_ids(self) -> list[str]:
        return list(self._ids)

    def camera_names(self) -> list[str]:
        return [self.camera]

    def point_file(self, frame_id: str) -> Path:
        return self.velodyne_dir / f"{frame_id}.bin"

    def _label_path(self, frame_id: str) -> Path:
        return self.root / "label_2" / f"{frame_id}.txt"

    def calib(self, frame_id: str) -> KittiCalib:
        return KittiCalib(self.root / "calib" / f"{frame_id}.txt", frame_id, self.camera)

    def _labels(self, frame_id: str, calib: KittiCalib) -> tuple[Annotations, dict]:
        path = self._label_path(frame_id)
        if not path.is_file():
            return Annotations(np.zeros((0, 7)), ()), {"bbox": np.zeros((0, 4))}
        lab = parse_kitti_labels(path, frame_id)
        try:
            boxes = boxes_from_kitti(lab["hwl_xyz_ry"], calib.rect_from_lidar)
        except ValueError as exc:
            raise DataError(str(exc), path, frame_id) from exc
        return Annotations(boxes, tuple(lab["names"])), lab

    def annotations(self, frame_id: str) -> Annotations:
        return self._labels(frame_id, self.calib(frame_id))[0]

    def load_frame(self, frame_id: str) -> Frame:
        if frame_id not in self._ids:
            raise DataError(f"no frame {frame_id!r}", self.root)
        calib = self.calib(frame_id)
        points = read_point_file(self.point_file(frame_id), 4, frame_id, self.nonfinite)
        image_path = self.root / self.camera / f"{frame_id}.png"
        size = image_size_of(image_path)
        if size is None:
            raise DataError(f"image of camera {self.camera} is missing or unreadable (its size is needed)",
                            image_path, frame_id)
        try:
            camera = Camera(self.camera, calib.intrinsics, calib.lidar2cam, size, image_path)
        except ValueError as exc:
            raise DataError(f"bad calibration: {exc}", calib.path, frame_id) from exc
        if self.fov_only:
            points = points[camera.project_points(points).in_image]
            if len(points) == 0:
                raise DataError("no points in the camera's field of view", self.point_file(frame_id), frame_id)
        ann, lab = self._labels(frame_id, calib)
        meta = {"rect_from_lidar": calib.rect_from_lidar, "label_bbox2d": lab["bbox"], "label_bbox2d_camera": self.camera}
        for key in ("truncated", "occluded", "alpha", "score"):
            if key in lab:
                meta[f"label_{key}"] = lab[key]
        return Frame(frame_id=frame_id, points=points, point_channels=KITTI_CHANNELS,
                     cameras={self.camera: camera}, gt_boxes=ann.boxes, gt_names=ann.names,
                     source=str(self.root), dataset=self.kind, meta=meta)

    def summary(self) -> DatasetSummary:
        out = super().summary()
        out.details = {"velodyne": self.velodyne_dir.name, "fov_only": self.fov_only}
        return out
