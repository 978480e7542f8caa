"""Training-set writers at the edge: mmdetection3d v2 infos, OpenPCDet nuScenes infos, KITTI ``label_2`` files.

Each takes one frame's labels as ``(N, 7)`` LiDAR-frame boxes with names, scores and a pseudo flag, and writes
them in the layout a downstream detector (TransFusion / CenterPoint in mmdetection3d or OpenPCDet) trains on:

* **mmdetection3d v2** (``{'metainfo', 'data_list'}``, info_version 1.1, like the shared nuScenes demo file):
  every instance carries ``bbox_3d`` ``[x, y, z_center, l, w, h, yaw]``, ``bbox_label(_3d)``, ``bbox_3d_isvalid``
  (``num_lidar_pts > 0``, the devkit's valid flag), ``num_lidar_pts``, ``num_radar_pts``, ``velocity`` and two
  extra keys, ``is_pseudo`` and ``score`` (1.0 for ground truth). mmdet3d reads an instance's keys from the
  first instance of a frame, so every instance has the same keys. ``metainfo['pseudo_labels']`` says how the
  labels were made. Sweeps, cameras and ``cam_instances``: :mod:`hqov3d.data.training_sensors`.
* **OpenPCDet nuScenes** (a list of frame dicts, as ``nuscenes_utils.fill_trainval_infos`` writes):
  ``gt_boxes`` (N, 9) ``[x, y, z, l, w, h, yaw, vx, vy]`` (velocities 0: hqov3d boxes are static),
  ``gt_names``, ``num_lidar_pts``, ``num_radar_pts``, ``ref_from_car``, ``car_from_global``, ``timestamp`` in
  seconds, plus ``is_pseudo`` and ``gt_scores``. ``sweeps``: the real previous sweeps (at most 9), padded to 9 as
  OpenPCDet's converter pads a scene's first frames (:func:`hqov3d.data.training_sensors.openpcdet_sweeps`).
* **KITTI**: ``label_2/<frame>.txt`` with 15 fields per object and a 16th score column, DontCare lines last (the
  KITTI converters of OpenPCDet and mmdetection3d index objects on that assumption).

All are plain builtins / numpy, so they load through :func:`hqov3d.data.io.load_pickle_safely`.
"""
from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hqov3d.data.training_sensors import matrix_list
from hqov3d.files import write_atomic
from hqov3d.geometry.boxes import as_boxes
from hqov3d.geometry.transforms import invert_rigid

EXPORT_FORMATS = ("mmdet3d", "openpcdet", "kitti")
#: ``metainfo['version']`` of an hqov3d mmdet3d export (how ``export`` tells its own earlier output).
EXPORT_VERSION = "hqov3d-export"
#: mmdetection3d's ``NuScenesDataset.METAINFO['classes']``: its label indices are positions in this tuple, whatever
#: a file's own ``metainfo`` says.
MMDET3D_NUSCENES_CLASSES = ("car", "truck", "trailer", "bus", "construction_vehicle", "bicycle", "motorcycle",
                            "pedestrian", "traffic_cone", "barrier")


@dataclass(frozen=True)
class FrameLabels:
    """One frame's training labels.

    Attributes:
        boxes: (N, 7) LiDAR-frame boxes.
        names: N class names.
        scores: (N,) confidence; 1.0 for ground truth.
        pseudo: (N,) True for pseudo-labels.
        num_points: (N,) LiDAR points of the keyframe inside each box.
    """

    boxes: np.ndarray
    names: tuple[str, ...]
    scores: np.ndarray
    pseudo: np.ndarray
    num_points: np.ndarray

    def __post_init__(self) -> None:
        n = len(as_boxes(self.boxes, "FrameLabels.boxes"))
        for field, value in (("names", self.names), ("scores", self.scores), ("pseudo", self.pseudo),
                             ("num_points", self.num_points)):
            if len(value) != n:
                raise ValueError(f"FrameLabels.{field} has {len(value)} entries for {n} boxes")


def mmdet3d_instances(labels: FrameLabels, categories: dict[str, int],
                      velocities: np.ndarray | None = None) -> list[dict]:
    """v2 ``instances`` of one frame; ``categories`` maps names to label indices (unknown names: -1)."""
    vel = np.zeros((len(labels.boxes), 2)) if velocities is None else np.asarray(velocities, dtype=np.float64)
    out = []
    for box, name, score, pseudo, pts, v in zip(labels.boxes, labels.names, labels.scores, labels.pseudo,
                                               labels.num_points, vel):
        label = int(categories.get(name, -1))
        out.append({"bbox_label": label, "bbox_3d": [float(x) for x in box], "bbox_3d_isvalid": bool(pts > 0),
                    "bbox_label_3d": label, "num_lidar_pts": int(pts), "num_radar_pts": 0,
                    "velocity": [float(v[0]), float(v[1])], "is_pseudo": bool(pseudo), "score": float(score)})
    return out


def mmdet3d_entry(sample_idx: int, token: str, timestamp: float, ego2global: np.ndarray, lidar_points: dict,
                  images: dict[str, dict], instances: list[dict], cam_instances: dict[str, list[dict]],
                  lidar_sweeps: list[dict] | None = None) -> dict:
    """A v2 ``data_list`` entry for a frame that has no info entry of its own.

    Args:
        sample_idx, token: the entry's index and sample token.
        timestamp: the keyframe's time in seconds.
        ego2global: (4, 4) ego pose at the keyframe LiDAR's timestamp.
        lidar_points: ``{num_pts_feats, lidar_path, lidar2ego}``.
        images, cam_instances, lidar_sweeps: as :mod:`hqov3d.data.training_sensors` builds them; an empty
            ``lidar_sweeps`` is left out, as mmdetection3d's converter leaves it out.
    """
    entry = {"sample_idx": int(sample_idx), "token": token, "timestamp": float(timestamp),
             "ego2global": matrix_list(ego2global), "images": images, "lidar_points": lidar_points,
             "instances": instances, "cam_instances": cam_instances}
    if lidar_sweeps:
        entry["lidar_sweeps"] = lidar_sweeps
    return entry


def write_mmdet3d_infos(path: str | Path, entries: list[dict], categories: dict[str, int], metainfo: dict,
                        dataset: str = "nuscenes") -> None:
    """The v2 info file: ``metainfo`` (``categories``, ``dataset``: ``nuscenes`` or ``kitti``, ``info_version``, and
    the given keys) and ``data_list``."""
    payload = {"metainfo": {"categories": dict(categories), "dataset": dataset, "info_version": "1.1",
                            **metainfo}, "data_list": entries}
    write_atomic(path, pickle.dumps(payload, protocol=4))


def openpcdet_info(token: str, lidar_path: str, timestamp: float, lidar2ego: np.ndarray, ego2global: np.ndarray,
                   labels: FrameLabels, sweeps: list[dict]) -> dict:
    """One OpenPCDet nuScenes info dict; ``lidar2ego`` / ``ego2global`` (4, 4) give ``ref_from_car`` and
    ``car_from_global``, ``sweeps`` comes from :func:`hqov3d.data.training_sensors.openpcdet_sweeps`."""
    n = len(labels.boxes)
    gt_boxes = np.concatenate([np.asarray(labels.boxes, dtype=np.float64).reshape(-1, 7), np.zeros((n, 2))], axis=1)
    return {"lidar_path": lidar_path, "token": token, "sweeps": list(sweeps), "timestamp": float(timestamp),
            "ref_from_car": invert_rigid(lidar2ego), "car_from_global": invert_rigid(ego2global),
            "gt_boxes": gt_boxes, "gt_boxes_velocity": np.zeros((n, 3)), "gt_names": np.array(labels.names, dtype=str),
            "gt_boxes_token": np.array([""] * n, dtype=str), "num_lidar_pts": labels.num_points.astype(np.int64),
            "num_radar_pts": np.zeros(n, dtype=np.int64), "is_pseudo": labels.pseudo.astype(bool),
            "gt_scores": labels.scores.astype(np.float32)}


def write_openpcdet_infos(path: str | Path, infos: list[dict]) -> None:
    write_atomic(path, pickle.dumps(infos, protocol=4))
