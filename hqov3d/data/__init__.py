"""Data model and loaders: every loader yields :class:`~hqov3d.data.frame.Frame` objects."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hqov3d.data.dataset import Annotations, Dataset, DatasetSummary
from hqov3d.data.frame import Frame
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


def open_dataset(
    path: str | Path,
    format: str = "auto",
    *,
    version: str | None = None,
    split: str | None = None,
    sweeps: int = 1,
    data_root: str | Path | None = None,
    box_convention: str = "auto",
    nonfinite: str = "error",
    kitti_fov_only: bool = True,
) -> Dataset:
    """Open any supported dataset.

    Args:
        path: nuScenes dataroot, mmdet3d/OpenPCDet info ``.pkl``, KITTI object or tracking root, Argoverse 1
            log or folder of logs.
        format: one of ``FORMATS``.
        version, split: nuScenes table version and split (predefined or from ``splits.json``); a KITTI split
            folder; KITTI tracking sequences or Argoverse logs (comma-separated).
        sweeps: LiDAR sweeps merged per frame (nuScenes, legacy infos).
        data_root: where an info file's sensor paths are relative to.
        box_convention: box layout of legacy info files (see :mod:`hqov3d.data.mmdet3d`).
        nonfinite: ``"error"`` or ``"drop"`` for NaN/inf points.
        kitti_fov_only: crop KITTI scans to the camera's field of view.
    """
    if format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
    if format == "auto":
        format = detect_format(path)
    if format == "nuscenes":
        from hqov3d.data.nuscenes import NuScenesDataset

        return NuScenesDataset(path, version=version, split=split, sweeps=sweeps, nonfinite=nonfinite)
    if format == "mmdet3d":
        from hqov3d.data.mmdet3d import Mmdet3dInfoDataset

        if split is not None:
            raise DataError(f"--split {split!r} does not apply to an info file: it holds one split already", path)

        return Mmdet3dInfoDataset(path, data_root=data_root, box_convention=box_convention, sweeps=sweeps,
                                  nonfinite=nonfinite)
    if format == "argoverse":
        from hqov3d.data.argoverse import ArgoverseDataset

        return ArgoverseDataset(path, split=split, nonfinite=nonfinite)
    if format == "kitti-tracking":
        from hqov3d.data.kitti_tracking import KittiTrackingDataset

        return KittiTrackingDataset(path, split=split, fov_only=kitti_fov_only, nonfinite=nonfinite)
    from hqov3d.data.kitti import KittiDataset

    return KittiDataset(path, split=split or "training", fov_only=kitti_fov_only, nonfinite=nonfinite)


@dataclass(frozen=True)
class DatasetSpec:
    """How to open a dataset; picklable, so worker processes open their own copy."""

    path: str
    format: str = "auto"
    version: str | None = None
    split: str | None = None
    sweeps: int = 1
    data_root: str | None = None
    box_convention: str = "auto"
    nonfinite: str = "error"
    kitti_fov_only: bool = True

    def __post_init__(self) -> None:
        from hqov3d.data.mmdet3d import BOX_CONVENTIONS

        choices = {"format": (self.format, FORMATS), "nonfinite": (self.nonfinite, ("error", "drop")),
                   "box_convention": (self.box_convention, BOX_CONVENTIONS)}
        for key, (value, allowed) in choices.items():
            if value not in allowed:
                raise ValueError(f"data.{key} must be one of {', '.join(allowed)}, got {value!r}")
        if not isinstance(self.sweeps, int) or self.sweeps < 1:
            raise ValueError(f"data.sweeps must be an integer >= 1, got {self.sweeps!r}")

    def open(self) -> Dataset:
        return open_dataset(self.path, self.format, version=self.version, split=self.split, sweeps=self.sweeps,
                            data_root=self.data_root, box_convention=self.box_convention, nonfinite=self.nonfinite,
                            kitti_fov_only=self.kitti_fov_only)


__all__ = ["DatasetSpec", "Annotations", "Camera", "DataError", "Dataset", "DatasetSummary", "FORMATS", "Frame",
           "detect_format", "open_dataset"]
