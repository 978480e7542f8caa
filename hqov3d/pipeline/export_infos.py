"""``hqov3d export --to mmdet3d / openpcdet`` for frames that have no info entry of their own (a nuScenes dataroot,
``hqov3d synth`` output, legacy / OpenPCDet info files, KITTI object and tracking data): one entry per frame from
its sensor records.

The LiDAR calibration, ego poses, camera records and previous sweeps come from ``Frame.meta`` where the loader
gives them (:mod:`hqov3d.data.nuscenes`: ``sensors``, ``lidar_sweeps``, ``ann_attributes``). Without them the LiDAR
frame doubles as the ego frame (``lidar2ego`` = identity, ``ego2global`` = the LiDAR pose, ``cam2ego`` =
``cam2lidar``), which keeps ``ego2global @ lidar2ego`` and every ``lidar2cam`` exact, and no sweeps are listed.
"""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.nuscenes import LIDAR_CHANNEL
from hqov3d.data.training_infos import (
    EXPORT_VERSION,
    FrameLabels,
    mmdet3d_entry,
    mmdet3d_instances,
    openpcdet_info,
)
from hqov3d.data.training_sensors import (
    CameraRecord,
    matrix_list,
    mmdet3d_cam_instances,
    mmdet3d_images,
    mmdet3d_lidar_sweeps,
    openpcdet_sweeps,
)
from hqov3d.errors import DataError
from hqov3d.geometry.box_conversions import boxes_to_kitti


def relative_path(path: Path, roots: list[Path]) -> str:
    """``path`` relative to the first of ``roots`` that holds it, else absolute."""
    for root in roots:
        try:
            return str(Path(path).resolve().relative_to(Path(root).resolve()))
        except ValueError:
            continue
    return str(Path(path).resolve())


def mmdet3d_path(path: Path, roots: list[Path]) -> str:
    """As mmdetection3d's converter writes paths: a bare file name for ``samples/<channel>/<file>`` (its configs'
    ``data_prefix`` adds the folder), else the path relative to the data root."""
    rel = relative_path(path, roots)
    parts = Path(rel).parts
    return parts[-1] if len(parts) == 3 and parts[0] == "samples" else rel


def lidar_pose(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) ``lidar2ego`` and ``ego2global`` of the keyframe LiDAR (see the module docstring without records)."""
    record = frame.meta.get("sensors", {}).get(LIDAR_CHANNEL)
    if record is not None:
        return record.sensor2ego, record.ego2global
    return np.eye(4), frame.lidar2global if frame.lidar2global is not None else np.eye(4)


def gt_attributes(frame: Frame, is_base, labels: FrameLabels) -> list[str]:
    """nuScenes attribute names of ``labels`` (base GT first, in the frame's order, then pseudo-labels: "None")."""
    given = frame.meta.get("ann_attributes")
    base_attrs = [a for a, name in zip(given, frame.gt_names) if is_base(name)] \
        if given is not None and len(given) == len(frame.gt_names) else []
    n_base = int((~labels.pseudo).sum())
    base_attrs = base_attrs if len(base_attrs) == n_base else ["None"] * n_base
    return base_attrs + ["None"] * int(labels.pseudo.sum())


def mmdet3d_frame_entry(point_file: Path, roots: list[Path], index: int, frame: Frame, instances: list[dict],
                        attributes: list[str]) -> dict:
    """The v2 ``data_list`` entry of a loaded frame whose v2 ``instances`` (and their attribute names) are given."""
    lidar2ego, ego2global = lidar_pose(frame)
    sensors = frame.meta.get("sensors", {})
    cameras = {}
    for name, cam in frame.cameras.items():
        rec = sensors.get(name)
        cameras[name] = CameraRecord(
            mmdet3d_path(cam.image_path, roots) if cam.image_path else "", cam,
            rec.sensor2ego if rec is not None else lidar2ego @ cam.cam2lidar,
            rec.timestamp if rec is not None else frame.timestamp or 0.0, rec.token if rec is not None else "")
    sweeps = frame.meta.get("lidar_sweeps", [])
    lidar_points = {"num_pts_feats": int(frame.points.shape[1]), "lidar_path": mmdet3d_path(point_file, roots),
                    "lidar2ego": matrix_list(lidar2ego)}
    return mmdet3d_entry(index, frame.frame_id, frame.timestamp or 0.0, ego2global, lidar_points,
                         mmdet3d_images(cameras), instances,
                         mmdet3d_cam_instances(instances, frame.cameras, attributes),
                         mmdet3d_lidar_sweeps(sweeps, [relative_path(s.record.path, roots) for s in sweeps]))


def openpcdet_frame_info(point_file: Path, roots: list[Path], frame: Frame, labels: FrameLabels) -> dict:
    """The OpenPCDet nuScenes info of a loaded frame, with its real previous sweeps (paths relative to the root)."""
    lidar2ego, ego2global = lidar_pose(frame)
    sweeps = frame.meta.get("lidar_sweeps", [])
    keyframe = relative_path(point_file, roots)
    keyframe_token = frame.meta["sensors"]["LIDAR_TOP"].token if "LIDAR_TOP" in frame.meta.get("sensors", {}) else ""
    return openpcdet_info(frame.frame_id, keyframe, frame.timestamp or 0.0, lidar2ego, ego2global, labels,
                          openpcdet_sweeps(sweeps, [relative_path(s.record.path, roots) for s in sweeps], keyframe,
                                           keyframe_token))


def padded_openpcdet_frames(infos: list[dict], log) -> int:
    """How many frames of ``infos`` list fewer real previous sweeps than OpenPCDet's maximum (padded as its
    converter pads them: a scene's first frames, or data without sweep files); logged."""
    padded = sum(len({s["sample_data_token"] for s in i["sweeps"]}) < len(i["sweeps"]) for i in infos)
    if padded:
        log.info("%d of %d frames have fewer than %d previous sweeps: padded as OpenPCDet's converter pads them "
                 "(the last sweep repeated, or the keyframe)", padded, len(infos), len(infos[0]["sweeps"]))
    return padded


def v2_source_entry(dataset, frame, labels: FrameLabels, cats: dict[str, int], base) -> dict:
    """A v2 source's own entry with the export's ``instances`` (``labels`` named as ``cats`` knows them): base-class
    ground truth keeps the file's velocity (matched by its position in the file: ``frame.meta['ann_indices']``, so a
    dropped bad box shifts nothing) and per-camera items; pseudo-labels get velocity 0 and their own
    ``cam_instances`` items (:func:`hqov3d.data.training_sensors.mmdet3d_cam_instances`); ``base``: name -> whether
    it is a base class."""
    entry = copy.deepcopy(dataset.info_entry(frame.frame_id))
    source = entry.get("instances", [])
    gt_rows = [int(i) for i, name in zip(frame.meta["ann_indices"], frame.gt_names) if base(name)]
    velocity = np.zeros((len(labels.boxes), 2))  # pseudo-labels: hqov3d boxes are static
    for row, i in enumerate(gt_rows):  # base instances come first, in the frame's order
        velocity[row] = np.asarray(source[i].get("velocity", (0.0, 0.0)), dtype=np.float64).reshape(-1)[:2]
    instances = mmdet3d_instances(labels, cats, velocity)
    entry["instances"] = instances
    pseudo = mmdet3d_cam_instances([i for i in instances if i["is_pseudo"]], frame.cameras)
    given = entry.get("cam_instances") or {}
    entry["cam_instances"] = {cam: [{**c, "is_pseudo": False, "score": 1.0} for c in given.get(cam, []) if base(
        dataset.categories.get(int(c.get("bbox_label_3d", -1)), "other"))] + pseudo.get(cam, [])
        for cam in list(given) + [c for c in frame.cameras if c not in given]}
    return entry


#: mmdetection3d's ``KittiDataset`` label order (``update_infos_to_v2``'s KITTI classes); other names join after.
MMDET3D_KITTI_CLASSES = ("Pedestrian", "Cyclist", "Car", "Van", "Truck", "Person_sitting", "Tram", "Misc")


def kitti_mmdet3d_entry(point_file: Path, root: Path, index: int, frame: Frame, labels: FrameLabels,
                        cats: dict[str, int]) -> dict:
    """The v2 ``data_list`` entry of a KITTI (object or tracking) frame as mmdetection3d's KITTI converter writes it.

    ``instances[i]['bbox_3d']`` is ``[x, y, z, l, h, w, rotation_y]`` with the bottom centre in the rectified camera-0
    frame (``CameraInstance3DBoxes``; ``KittiDataset`` turns it to LiDAR with ``images.CAM2.lidar2cam``);
    ``images.CAM2``: ``cam2img`` = P2 (4, 4), ``lidar2cam`` = ``R0_rect @ Tr_velo_to_cam``, ``lidar2img``. The
    calibration is stored composed: ``images.R0_rect`` is the identity and ``lidar_points.Tr_velo_to_cam`` the
    product, which gives every transform mmdetection3d derives. Paths: bare file names for KITTI object data (the
    converter's; its configs' ``data_prefix`` completes them), else relative to ``root``. ``sample_idx``: the frame
    id as a number where it is one (KITTI object), else ``index``. ``is_pseudo`` and ``score`` as in
    :func:`hqov3d.data.training_infos.mmdet3d_instances`; ``cam_instances['CAM2']`` repeats the instances (the
    mono-3D pipelines read it)."""
    cam = next(iter(frame.cameras.values()))
    rect = np.asarray(frame.meta.get("rect_from_lidar", cam.lidar2cam), dtype=np.float64)
    p2 = np.eye(4)
    p2[:3] = cam.intrinsics @ (cam.lidar2cam @ np.linalg.inv(rect))[:3]
    kitti = boxes_to_kitti(labels.boxes, rect) if len(labels.boxes) else np.zeros((0, 8))
    box2d = cam.project_boxes(labels.boxes)[0] if len(labels.boxes) else np.zeros((0, 4))
    bottom = kitti[:, 3:6] - np.c_[np.zeros(len(kitti)), kitti[:, 0] / 2, np.zeros(len(kitti))]  # the box centre
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = np.c_[bottom, np.ones(len(bottom))] @ p2[:3].T
        uv = uvw[:, :2] / uvw[:, 2:3]
    instances = []
    for i, name in enumerate(labels.names):
        h, w, length, x, y, z, ry, alpha = (float(v) for v in kitti[i])
        label = int(cats.get(name, -1))
        instances.append({"bbox": [float(v) for v in box2d[i]], "bbox_label": label,
                          "bbox_3d": [x, y, z, length, h, w, ry], "bbox_label_3d": label,
                          "depth": float(uvw[i, 2]), "center_2d": [float(uv[i, 0]), float(uv[i, 1])],
                          "num_lidar_pts": int(labels.num_points[i]), "truncated": 0.0, "occluded": 0,
                          "alpha": alpha, "difficulty": 0, "is_pseudo": bool(labels.pseudo[i]),
                          "score": float(labels.scores[i]), "index": i, "group_id": i})
    native = frame.dataset == "kitti"

    def path(p: Path | None) -> str:
        return "" if p is None else Path(p).name if native else relative_path(Path(p), [root])

    width, height = cam.image_size
    image = {"img_path": path(cam.image_path), "height": int(height), "width": int(width),
             "cam2img": matrix_list(p2), "lidar2cam": matrix_list(rect), "lidar2img": matrix_list(p2 @ rect)}
    fid = frame.frame_id
    return {"sample_idx": int(fid) if fid.isascii() and fid.isdigit() else int(index), "token": fid,
            "images": {"CAM2": image, "R0_rect": matrix_list(np.eye(4))},
            "lidar_points": {"num_pts_feats": int(frame.points.shape[1]), "lidar_path": path(point_file),
                             "Tr_velo_to_cam": matrix_list(rect), "Tr_imu_to_velo": matrix_list(np.eye(4))},
            "instances": instances, "cam_instances": {"CAM2": [dict(i) for i in instances]}}


def check_info_target(out: Path, overwrite: bool) -> None:
    """Refuse to replace an existing file at ``out`` unless ``overwrite`` is set and it is an earlier hqov3d export
    (its ``<out>.summary.json`` lies beside it, or its ``metainfo['version']`` is ``EXPORT_VERSION``)."""
    if not out.exists() and not out.is_symlink():
        return
    if not out.is_file():
        raise DataError("exists and is not a file: an info export is one .pkl file; choose another --out", out)
    ours = out.with_name(out.name + ".summary.json").is_file()
    if not ours:
        try:
            raw = load_pickle_safely(out)
        except DataError:
            raw = None
        ours = isinstance(raw, dict) and isinstance(raw.get("metainfo"), dict) \
            and raw["metainfo"].get("version") == EXPORT_VERSION
    if not ours:
        raise DataError("exists and is not an hqov3d export (no .summary.json beside it, no metainfo version "
                        f"{EXPORT_VERSION!r}): refusing to replace it; choose another --out", out)
    if not overwrite:
        raise DataError("exists (an earlier hqov3d export): pass --overwrite to replace it", out)
