"""Training-set writers at the edge: mmdetection3d v2 infos, OpenPCDet nuScenes infos, KITTI ``label_2`` files.

Each takes one frame's labels as ``(N, 7)`` LiDAR-frame boxes with names, scores and a pseudo flag, and writes
them in the layout a downstream detector (TransFusion / CenterPoint in mmdetection3d or OpenPCDet) trains on:

* **mmdetection3d v2** (``{'metainfo', 'data_list'}``, info_version 1.1, like the shared nuScenes demo file):
  every instance carries ``bbox_3d`` ``[x, y, z_center, l, w, h, yaw]``, ``bbox_label(_3d)``, ``bbox_3d_isvalid``
  (``num_lidar_pts > 0``, the devkit's valid flag), ``num_lidar_pts``, ``num_radar_pts``, ``velocity`` and two
  extra keys, ``is_pseudo`` and ``score`` (1.0 for ground truth). mmdet3d reads an instance's keys from the
  first instance of a frame, so every instance has the same keys. ``metainfo['pseudo_labels']`` says how the
  labels were made.
* **OpenPCDet nuScenes** (a list of frame dicts, as ``nuscenes_utils.fill_trainval_infos`` writes):
  ``gt_boxes`` (N, 9) ``[x, y, z, l, w, h, yaw, vx, vy]`` (velocities 0: hqov3d boxes are static),
  ``gt_names``, ``num_lidar_pts``, ``num_radar_pts``, ``ref_from_car``, ``car_from_global``, ``timestamp`` in
  seconds, plus ``is_pseudo`` and ``gt_scores``. ``sweeps`` lists the keyframe itself ``max_sweeps - 1`` times, as
  OpenPCDet's converter does at the start of a scene (so ``MAX_SWEEPS`` > 1 configs run; they see one sweep).
* **KITTI**: ``label_2/<frame>.txt`` with 15 fields per object and a 16th score column, DontCare lines last (the
  KITTI converters of OpenPCDet and mmdetection3d index objects on that assumption).

All are plain builtins / numpy, so they load through :func:`hqov3d.data.io.load_pickle_safely`.
"""
from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hqov3d.files import write_atomic
from hqov3d.geometry.boxes import as_boxes
from hqov3d.geometry.transforms import invert_rigid

EXPORT_FORMATS = ("mmdet3d", "openpcdet", "kitti")
#: mmdetection3d's ``NuScenesDataset.METAINFO['classes']``: its label indices are positions in this tuple, whatever
#: a file's own ``metainfo`` says.
MMDET3D_NUSCENES_CLASSES = ("car", "truck", "trailer", "bus", "construction_vehicle", "bicycle", "motorcycle",
                            "pedestrian", "traffic_cone", "barrier")
#: OpenPCDet's nuScenes converter always lists ``max_sweeps - 1`` sweeps (default 10 sweeps in all).
OPENPCDET_MAX_SWEEPS = 10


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


def _mat(m: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(m, dtype=np.float64)]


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


def mmdet3d_entry(sample_idx: int, token: str, timestamp: float, lidar2global: np.ndarray, lidar_path: str,
                  num_pts_feats: int, cameras: dict, instances: list[dict]) -> dict:
    """A v2 ``data_list`` entry for a frame that has no info entry of its own.

    The ego frame is taken to be the LiDAR frame (``lidar2ego`` = identity, ``ego2global`` = the LiDAR pose), which
    keeps ``ego2global @ lidar2ego`` and every ``lidar2cam`` exact. ``cameras`` maps names to
    ``(image path, 3x3 intrinsics, 4x4 lidar2cam)``.
    """
    images = {name: {"img_path": path, "cam2img": _mat(k), "cam2ego": _mat(invert_rigid(l2c)),
                     "sample_data_token": "", "timestamp": float(timestamp), "lidar2cam": _mat(l2c)}
              for name, (path, k, l2c) in cameras.items()}
    return {"sample_idx": int(sample_idx), "token": token, "timestamp": float(timestamp),
            "ego2global": _mat(lidar2global), "images": images,
            "lidar_points": {"num_pts_feats": int(num_pts_feats), "lidar_path": lidar_path,
                             "lidar2ego": _mat(np.eye(4))},
            "instances": instances, "cam_instances": {name: [] for name in cameras}}


def write_mmdet3d_infos(path: str | Path, entries: list[dict], categories: dict[str, int], metainfo: dict) -> None:
    payload = {"metainfo": {"categories": dict(categories), "dataset": "nuscenes", "info_version": "1.1",
                            **metainfo}, "data_list": entries}
    write_atomic(path, pickle.dumps(payload, protocol=4))


def openpcdet_info(token: str, lidar_path: str, timestamp: float, lidar2global: np.ndarray,
                   labels: FrameLabels) -> dict:
    """One OpenPCDet nuScenes info dict (the LiDAR frame doubles as the car frame, as in :func:`mmdet3d_entry`)."""
    n = len(labels.boxes)
    gt_boxes = np.concatenate([np.asarray(labels.boxes, dtype=np.float64).reshape(-1, 7), np.zeros((n, 2))], axis=1)
    keyframe = {"lidar_path": lidar_path, "sample_data_token": "", "transform_matrix": None, "time_lag": 0.0}
    return {"lidar_path": lidar_path, "token": token,
            "sweeps": [dict(keyframe) for _ in range(OPENPCDET_MAX_SWEEPS - 1)],
            "timestamp": float(timestamp),
            "ref_from_car": np.eye(4), "car_from_global": invert_rigid(np.asarray(lidar2global, dtype=np.float64)),
            "gt_boxes": gt_boxes, "gt_boxes_velocity": np.zeros((n, 3)), "gt_names": np.array(labels.names, dtype=str),
            "gt_boxes_token": np.array([""] * n, dtype=str), "num_lidar_pts": labels.num_points.astype(np.int64),
            "num_radar_pts": np.zeros(n, dtype=np.int64), "is_pseudo": labels.pseudo.astype(bool),
            "gt_scores": labels.scores.astype(np.float32)}


def write_openpcdet_infos(path: str | Path, infos: list[dict]) -> None:
    write_atomic(path, pickle.dumps(infos, protocol=4))
