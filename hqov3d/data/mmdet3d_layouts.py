"""What the info-file layouts of :mod:`hqov3d.data.mmdet3d` record beside boxes: which datasets' v2 infos hold
LiDAR-frame boxes (:func:`check_v2_dataset`), and previous LiDAR sweeps, each layout its own way:

* **v2** (``lidar_sweeps``, mmdetection3d's ``update_infos_to_v2``; what ``hqov3d export --to mmdet3d`` writes):
  ``lidar_points.lidar_path``, ``lidar_points.lidar2sensor`` (4x4 keyframe LiDAR -> sweep LiDAR, so the sweep ->
  keyframe transform is its inverse) and ``timestamp`` in seconds (the entry's too).
* **legacy** (``sweeps``, mmdetection3d < 1.1): ``data_path``, ``sensor2lidar_rotation`` / ``_translation`` (sweep
  -> keyframe LiDAR) and ``timestamp`` in microseconds (the entry's too).
* **OpenPCDet** (``sweeps``, ``fill_trainval_infos``): ``lidar_path``, ``transform_matrix`` (sweep -> keyframe
  LiDAR; None where the converter padded with the keyframe itself) and ``time_lag`` in seconds.

All list the nearest sweep first; a missing or malformed field is a :class:`~hqov3d.errors.DataError` naming the
info file, the frame and the sweep.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hqov3d.errors import DataError
from hqov3d.geometry.transforms import invert_rigid

#: v2 info files (``metainfo['dataset']``) whose ``bbox_3d`` is a LiDAR-frame ``[x, y, z_center, l, w, h, yaw]``.
V2_DATASETS = ("nuscenes", "lyft")
#: Where each layout lists its sweeps, and the fields one sweep needs (for messages).
SWEEP_FIELDS = {
    "v2": ("lidar_sweeps", "lidar_points.lidar_path, lidar_points.lidar2sensor, timestamp (s)"),
    "legacy": ("sweeps", "data_path, sensor2lidar_rotation, sensor2lidar_translation, timestamp (us)"),
    "openpcdet": ("sweeps", "lidar_path, transform_matrix (or None), time_lag (s)"),
}
#: Point-file folders a sweep may lie in (a previous keyframe's sweep is a ``samples/`` file).
SWEEP_FOLDERS = ("sweeps/LIDAR_TOP", "samples/LIDAR_TOP")


@dataclass(frozen=True)
class InfoSweep:
    """One previous sweep of an info entry.

    Attributes:
        recorded: its point file as the info file records it.
        sweep2lidar: (4, 4) sweep LiDAR -> keyframe LiDAR, or None where its points are already in that frame.
        time_lag: keyframe time minus sweep time, seconds.
    """

    recorded: str
    sweep2lidar: np.ndarray | None
    time_lag: float


def listed_sweeps(layout: str, entry: dict) -> list:
    """The sweeps an entry lists (nearest first), whatever they hold."""
    listed = entry.get(SWEEP_FIELDS[layout][0]) or []
    return list(listed) if isinstance(listed, (list, tuple)) else [listed]


def _matrix(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (4, 4) or not np.isfinite(arr).all():
        raise ValueError(f"{name} must be a finite 4x4 matrix, got shape {arr.shape}")
    return arr


def _parse(layout: str, sweep: dict, entry: dict) -> InfoSweep:
    if layout == "v2":
        points = sweep["lidar_points"]
        return InfoSweep(str(points["lidar_path"]), invert_rigid(_matrix(points["lidar2sensor"], "lidar2sensor")),
                         float(entry["timestamp"]) - float(sweep["timestamp"]))
    if layout == "legacy":
        sweep2lidar = np.eye(4)
        sweep2lidar[:3, :3] = np.asarray(sweep["sensor2lidar_rotation"], dtype=np.float64).reshape(3, 3)
        sweep2lidar[:3, 3] = np.asarray(sweep["sensor2lidar_translation"], dtype=np.float64).reshape(3)
        return InfoSweep(str(sweep["data_path"]), _matrix(sweep2lidar, "sensor2lidar"),
                         (float(entry["timestamp"]) - float(sweep["timestamp"])) / 1e6)
    matrix = sweep["transform_matrix"]
    return InfoSweep(str(sweep["lidar_path"]), None if matrix is None else _matrix(matrix, "transform_matrix"),
                     float(sweep["time_lag"]))


def parse_sweeps(layout: str, entry: dict, count: int, path: str | Path, frame: str) -> list[InfoSweep]:
    """The first ``count`` sweeps ``entry`` lists, nearest first.

    Raises:
        DataError: a sweep lacks a field of its layout or holds a malformed one (naming the file, frame and sweep).
    """
    listed = listed_sweeps(layout, entry)[:count]
    if listed and layout != "openpcdet" and "timestamp" not in entry:
        raise DataError("the entry has no 'timestamp' (its sweeps' time lags count from it)", path, frame)
    out = []
    for i, sweep in enumerate(listed):
        try:
            if not isinstance(sweep, dict):
                raise TypeError(f"a sweep must be a dict, got {type(sweep).__name__}")
            out.append(_parse(layout, sweep, entry))
        except KeyError as exc:
            raise DataError(f"sweep {i} of '{SWEEP_FIELDS[layout][0]}' has no field {exc} (a {layout} sweep needs "
                            f"{SWEEP_FIELDS[layout][1]})", path, frame) from exc
        except (TypeError, ValueError) as exc:
            raise DataError(f"sweep {i} of '{SWEEP_FIELDS[layout][0]}' is malformed: {exc}", path, frame) from exc
    return out


def check_v2_dataset(raw: dict, path: Path) -> None:
    """Refuse a v2 info file of a dataset whose ``bbox_3d`` is not a LiDAR-frame box (``V2_DATASETS`` are).

    The dataset is ``metainfo['dataset']``; a file without one is taken as nuScenes-like unless its entries carry
    KITTI's calibration (``lidar_points['Tr_velo_to_cam']``, ``images[...]['R0_rect']``: KITTI and Waymo infos)."""
    meta = raw.get("metainfo") if isinstance(raw.get("metainfo"), dict) else {}
    name = str(meta.get("dataset", "")).lower()
    if not name:
        entries = raw.get("data_list") or []
        first = entries[0] if entries and isinstance(entries[0], dict) else {}
        images = first.get("images") if isinstance(first.get("images"), dict) else {}
        kitti_like = "Tr_velo_to_cam" in (first.get("lidar_points") or {}) or any(
            isinstance(r, dict) and "R0_rect" in r for r in images.values())
        name = "kitti-like (KITTI calibration fields)" if kitti_like else ""
    if name and name not in V2_DATASETS:
        raise DataError(f"an mmdetection3d v2 info file of dataset {name!r}: only nuScenes-like v2 infos "
                        f"({', '.join(V2_DATASETS)}; LiDAR-frame bbox_3d) are supported; KITTI and Waymo v2 infos "
                        "store bbox_3d in the rectified camera frame. Open KITTI data from its folder (training/ "
                        "with calib, velodyne, label_2) instead", path)
