"""Data model and loaders: every loader yields :class:`~hqov3d.data.frame.Frame` objects."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hqov3d.config import Settings, setting
from hqov3d.data.dataset import Annotations, Dataset, DatasetSummary
from hqov3d.data.frame import Frame
from hqov3d.data.legacy_boxes import BOX_CONVENTIONS
from hqov3d.errors import DataError
from hqov3d.geometry.camera import Camera

FORMATS = ("auto", "nuscenes", "mmdet3d", "kitti", "kitti-tracking", "argoverse")


def _is_argoverse_log(path: Path) -> bool:
    return (path / "lidar").is_dir() and (path / "vehicle_calibration_info.json").is_file()


def detect_format(path: str | Path) -> str:
    """Which loader reads ``path``: an info pickle (mmdet3d), a folder with nuScenes table folders, an Argoverse 1
    log (``lidar/`` + ``vehicle_calibration_info.json``) or a folder of logs, a KITTI tracking folder (``label_02/``
    or ``velodyne/<sequence>/``, directly or below ``training/``) or a KITTI object folder (``velodyne/``)."""
    path = Path(path)
    if path.is_file() and path.suffix == ".pkl":
        return "mmdet3d"
    if path.is_dir():
        from hqov3d.data.nuscenes import find_versions

        if find_versions(path):
            return "nuscenes"
        if _is_argoverse_log(path) or any(_is_argoverse_log(p) for p in path.iterdir() if p.is_dir()):
            return "argoverse"
        for sub in (path, path / "training"):
            if (sub / "label_02").is_dir() or ((sub / "velodyne").is_dir()
                                               and any(p.is_dir() for p in (sub / "velodyne").iterdir())):
                return "kitti-tracking"
            if (sub / "velodyne").is_dir() or (sub / "velodyne_reduced").is_dir():
                return "kitti"
    if not path.exists():
        raise DataError("does not exist", path)
    raise DataError("cannot tell the dataset format: expected an info .pkl, a nuScenes dataroot (with v1.0-* "
                    "table folders), an Argoverse 1 log (lidar/, vehicle_calibration_info.json), a KITTI tracking "
                    "folder (velodyne/<seq>/, calib/, label_02/) or a KITTI object folder (velodyne/, calib/, "
                    "label_2/)", path)


def open_dataset(path: str | Path, format: str = "auto", **options) -> Dataset:
    """Open any supported dataset: ``DatasetSpec(path, format, **options).open()`` (see :class:`DatasetSpec`).

    Raises:
        ConfigError: an unknown format or option value; DataError: data that cannot be read.
    """
    return DatasetSpec(str(path), format, **options).open()


@dataclass(frozen=True)
class DatasetSpec(Settings):
    """How to open a dataset; picklable, so worker processes open their own copy."""

    path: str
    format: str = setting("auto", choices=FORMATS)
    version: str | None = None
    split: str | None = None
    sweeps: int = setting(1, ge=1, le=100)
    data_root: str | None = None
    box_convention: str = setting("auto", choices=BOX_CONVENTIONS)
    nonfinite: str = setting("error", choices=("error", "drop"))
    kitti_fov_only: bool = True

    def open(self) -> Dataset:
        """The dataset (the loader of :attr:`format`; ``auto`` tells them apart by the files, :func:`detect_format`).

        Attributes of the spec: ``path`` (nuScenes dataroot, mmdet3d/OpenPCDet info ``.pkl``, KITTI object or
        tracking root, Argoverse 1 log or folder of logs), ``version`` and ``split`` (nuScenes table version and split,
        predefined or from ``splits.json``; a KITTI split folder; KITTI tracking sequences or Argoverse logs,
        comma-separated), ``sweeps`` (LiDAR sweeps merged per frame: nuScenes, legacy infos), ``data_root`` (where an
        info file's sensor paths are relative to), ``box_convention`` (legacy info files), ``nonfinite``
        (``error`` or ``drop`` NaN/inf points), ``kitti_fov_only`` (crop KITTI scans to the camera's view).
        """
        path, fmt = self.path, detect_format(self.path) if self.format == "auto" else self.format
        if fmt == "nuscenes":
            from hqov3d.data.nuscenes import NuScenesDataset

            return NuScenesDataset(path, version=self.version, split=self.split, sweeps=self.sweeps,
                                   nonfinite=self.nonfinite)
        if fmt == "mmdet3d":
            from hqov3d.data.mmdet3d import Mmdet3dInfoDataset

            if self.split is not None:
                raise DataError(f"--split {self.split!r} does not apply to an info file: it holds one split already",
                                path)
            return Mmdet3dInfoDataset(path, data_root=self.data_root, box_convention=self.box_convention,
                                      sweeps=self.sweeps, nonfinite=self.nonfinite)
        if fmt == "argoverse":
            from hqov3d.data.argoverse import ArgoverseDataset

            return ArgoverseDataset(path, split=self.split, nonfinite=self.nonfinite)
        if fmt == "kitti-tracking":
            from hqov3d.data.kitti_tracking import KittiTrackingDataset

            return KittiTrackingDataset(path, split=self.split, fov_only=self.kitti_fov_only, nonfinite=self.nonfinite)
        from hqov3d.data.kitti import KittiDataset

        return KittiDataset(path, split=self.split or "training", fov_only=self.kitti_fov_only,
                            nonfinite=self.nonfinite)


__all__ = ["DatasetSpec", "Annotations", "Camera", "DataError", "Dataset", "DatasetSummary", "FORMATS", "Frame",
           "detect_format", "open_dataset"]
