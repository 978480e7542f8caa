"""Sensor fields of the training infos (:mod:`hqov3d.data.training_infos`): LiDAR sweeps, camera records and
per-camera instances, laid out as the consumers' own converters write them.

* **mmdetection3d v2** (``tools/dataset_converters/nuscenes_converter.py`` then ``update_infos_to_v2.py``):
  ``lidar_sweeps`` lists up to 10 previous sweeps, nearest first, each ``{timestamp (s), ego2global,
  sample_data_token, lidar_points: {lidar_path, lidar2ego, lidar2sensor}}`` where ``lidar2sensor`` is the keyframe
  LiDAR -> sweep LiDAR transform (the inverse of the converter's ``sensor2lidar``). ``lidar_path`` is relative to
  the data root: mmdetection3d keeps its file name and adds ``data_prefix['pts']`` if the path contains ``samples``,
  else ``data_prefix['sweeps']``. A frame without sweeps has no ``lidar_sweeps`` key (the converter drops empty
  lists), so ``LoadPointsFromMultiSweeps(pad_empty_sweeps=True)`` pads it. ``images[cam]`` holds ``img_path`` (a file
  name completed by ``data_prefix[cam]``), ``cam2img``, ``lidar2cam`` (through the global frame at each sensor's own
  timestamp), ``cam2ego``, ``timestamp`` (s) and ``sample_data_token``.
* ``cam_instances[cam]`` (``mmdet3d.datasets.convert_utils.get_nuscenes_2d_boxes``): every labelled instance
  (label >= 0) with a visible part in the image and its centre in front of the camera: ``bbox`` ``[x1, y1, x2, y2]``
  pixels, ``bbox_label(_3d)``, ``bbox_3d_isvalid`` True, ``bbox_3d`` ``[x, y, z, l, h, w, yaw]`` in the camera
  frame (the box centre; ``yaw = -atan2(heading_z, heading_x)``, mmdetection3d's camera-box yaw), ``center_2d``,
  ``depth``, ``velocity`` ``[vx, vz]`` in the camera frame and ``attr_label`` (index in ``NUSCENES_ATTRIBUTES``),
  plus the instance's ``is_pseudo`` and ``score``. ``bbox`` is the extent of the box's visible part
  (:meth:`hqov3d.geometry.camera.Camera.project_boxes`): the converter's for a box wholly in front of the camera;
  for a box cut by the image plane the converter takes its in-front corners only.
* **OpenPCDet** (``pcdet/datasets/nuscenes/nuscenes_utils.py`` ``fill_trainval_infos``): ``sweeps`` lists the real
  previous sweeps, at most ``max_sweeps - 1`` = 9, each ``{lidar_path, sample_data_token, transform_matrix (sweep
  LiDAR -> keyframe LiDAR), global_from_car, car_from_current, time_lag (s)}``, padded to 9 as the converter pads
  a frame with fewer (repeating its last sweep, or the keyframe itself, ``transform_matrix`` None, at a scene's
  start): ``get_lidar_with_sweeps`` draws ``MAX_SWEEPS - 1`` of them without replacement, so every frame must list
  that many. The export's summary counts the padded frames.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hqov3d.geometry.boxes import heading_vectors
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.transforms import invert_rigid

if TYPE_CHECKING:
    from hqov3d.data.nuscenes import LidarSweep

#: mmdetection3d's nuScenes attribute names; ``attr_label`` is the index, ``"None"`` (8) for no attribute.
NUSCENES_ATTRIBUTES = ("cycle.with_rider", "cycle.without_rider", "pedestrian.moving", "pedestrian.standing",
                       "pedestrian.sitting_lying_down", "vehicle.moving", "vehicle.parked", "vehicle.stopped", "None")
#: Previous sweeps mmdetection3d's nuScenes converter lists (``max_sweeps=10``).
MMDET3D_LISTED_SWEEPS = 10
#: OpenPCDet's nuScenes converter default ``max_sweeps``: it lists at most ``max_sweeps - 1`` previous sweeps.
OPENPCDET_MAX_SWEEPS = 10


def matrix_list(m: np.ndarray) -> list[list[float]]:
    """A matrix as nested float lists (how the v2 infos store transforms)."""
    return [[float(v) for v in row] for row in np.asarray(m, dtype=np.float64)]


@dataclass(frozen=True)
class CameraRecord:
    """What a v2 ``images`` entry says of one camera.

    Attributes:
        img_path: the image path as written (a file name for ``samples/<cam>/<file>``).
        camera: intrinsics and the LiDAR -> camera transform.
        cam2ego: (4, 4) camera -> ego calibration.
        timestamp: capture time, seconds.
        token: its sample_data token ("" where unknown).
    """

    img_path: str
    camera: Camera
    cam2ego: np.ndarray
    timestamp: float
    token: str


def mmdet3d_images(cameras: dict[str, CameraRecord]) -> dict[str, dict]:
    """v2 ``images``: per camera ``img_path``, ``cam2img`` (3x3), ``lidar2cam`` / ``cam2ego`` (4x4), ``timestamp``
    and ``sample_data_token``."""
    return {name: {"img_path": c.img_path, "cam2img": matrix_list(c.camera.intrinsics),
                   "sample_data_token": c.token, "timestamp": float(c.timestamp), "cam2ego": matrix_list(c.cam2ego),
                   "lidar2cam": matrix_list(c.camera.lidar2cam)} for name, c in cameras.items()}


def mmdet3d_lidar_sweeps(sweeps: list[LidarSweep], paths: list[str]) -> list[dict]:
    """v2 ``lidar_sweeps`` of the first ``MMDET3D_LISTED_SWEEPS`` sweeps (nearest first) with their ``paths``
    (relative to the data root)."""
    return [{"timestamp": float(s.record.timestamp), "ego2global": matrix_list(s.record.ego2global),
             "sample_data_token": s.record.token,
             "lidar_points": {"lidar_path": path, "lidar2ego": matrix_list(s.record.sensor2ego),
                              "lidar2sensor": matrix_list(invert_rigid(s.sweep2lidar))}}
            for s, path in zip(sweeps[:MMDET3D_LISTED_SWEEPS], paths)]


def openpcdet_sweeps(sweeps: list[LidarSweep], paths: list[str], keyframe_path: str, keyframe_token: str
                     ) -> list[dict]:
    """OpenPCDet ``sweeps``: the first ``OPENPCDET_MAX_SWEEPS - 1`` previous sweeps (nearest first), padded to that
    count as OpenPCDet's converter (``fill_trainval_infos``) pads a scene's first frames: the last real sweep
    repeated, or, without any, the keyframe itself (``transform_matrix`` None, lag 0). Its loader draws
    ``MAX_SWEEPS - 1`` of them per frame, so every frame must list that many."""
    out = [{"lidar_path": path, "sample_data_token": s.record.token,
            "transform_matrix": np.array(s.sweep2lidar, dtype=np.float64),
            "global_from_car": np.array(s.record.ego2global, dtype=np.float64),
            "car_from_current": np.array(s.record.sensor2ego, dtype=np.float64), "time_lag": float(s.time_lag)}
           for s, path in zip(sweeps[: OPENPCDET_MAX_SWEEPS - 1], paths)]
    if not out:
        out.append({"lidar_path": keyframe_path, "sample_data_token": keyframe_token, "transform_matrix": None,
                    "time_lag": 0.0})
    while len(out) < OPENPCDET_MAX_SWEEPS - 1:
        out.append(dict(out[-1]))
    return out


def mmdet3d_cam_instances(instances: list[dict], cameras: dict[str, Camera],
                          attributes: list[str] | None = None) -> dict[str, list[dict]]:
    """v2 ``cam_instances``: each camera's view of the frame's v2 ``instances`` (LiDAR-frame ``bbox_3d``).

    Args:
        instances: N v2 instances (``bbox_3d``, ``bbox_label_3d``, ``velocity``, ``is_pseudo``, ``score``).
        cameras: the frame's cameras by name.
        attributes: N nuScenes attribute names (``"None"``, the default, for none).

    Returns:
        per camera the list of records described in the module docstring, in ``instances``' order.
    """
    n = len(instances)
    boxes = np.array([i["bbox_3d"] for i in instances], dtype=np.float64).reshape(n, 7)
    labels = np.array([int(i["bbox_label_3d"]) for i in instances], dtype=np.int64)
    vel = np.array([list(i.get("velocity", (0.0, 0.0)))[:2] for i in instances], dtype=np.float64).reshape(n, 2)
    attr = [NUSCENES_ATTRIBUTES.index(a) if a in NUSCENES_ATTRIBUTES else len(NUSCENES_ATTRIBUTES) - 1
            for a in (attributes if attributes is not None else ["None"] * n)]
    out = {}
    for name, cam in cameras.items():
        rot, trans = cam.lidar2cam[:3, :3], cam.lidar2cam[:3, 3]
        box2d, visible = cam.project_boxes(boxes)
        centre = boxes[:, :3] @ rot.T + trans
        heading = heading_vectors(boxes[:, 6], rot)
        yaw = -np.arctan2(heading[:, 2], heading[:, 0])
        vel_cam = np.concatenate([vel, np.zeros((n, 1))], axis=1) @ rot.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = centre @ cam.intrinsics.T
            uv = uvw[:, :2] / uvw[:, 2:3]
        keep = np.flatnonzero(visible & (centre[:, 2] > 0) & (labels >= 0))
        out[name] = [{
            "bbox_label": int(labels[j]), "bbox_label_3d": int(labels[j]), "bbox": [float(v) for v in box2d[j]],
            "bbox_3d_isvalid": True,
            "bbox_3d": [float(v) for v in (*centre[j], *boxes[j, [3, 5, 4]], yaw[j])],
            "velocity": [float(vel_cam[j, 0]), float(vel_cam[j, 2])],
            "center_2d": [float(uv[j, 0]), float(uv[j, 1])], "depth": float(centre[j, 2]), "attr_label": attr[j],
            "is_pseudo": bool(instances[j].get("is_pseudo", False)), "score": float(instances[j].get("score", 1.0)),
        } for j in keep]
    return out
