"""mmdetection3d / OpenPCDet nuScenes info files.

Three layouts are read, each loaded through the restricted unpickler (numpy arrays and builtins only):

* **v2** (mmdet3d >= 1.1, ``{'metainfo', 'data_list'}``) of nuScenes-like data (``metainfo['dataset']``: see
  :func:`hqov3d.data.mmdet3d_layouts.check_v2_dataset`; KITTI and Waymo v2 infos, whose ``bbox_3d`` is in the
  rectified camera frame, are refused): ``instances[i]['bbox_3d']`` is ``[x, y, z_center, l, w, h, yaw]`` in the
  LiDAR frame, labels index ``metainfo['categories']`` (-1: none of them, named ``other`` here), calibration per
  camera as ``cam2img`` and ``lidar2cam``.
* **legacy** (mmdet3d < 1.1, ``{'infos', 'metadata'}``): ``gt_boxes`` with names in ``gt_names`` and
  calibration as ``cams[...]['sensor2lidar_rotation/translation']``. Before mmdet3d 1.0 the boxes were
  ``[x, y, z_center, w, l, h, -yaw - pi/2]`` (convention ``mmdet3d-v0``); from 1.0 ``[x, y, z, l, w, h, yaw]``
  (``lwh``). The file does not say which, so ``auto`` compares each convention's heading with the annotated
  velocities of moving objects and falls back to ``mmdet3d-v0`` (with a warning) if too few objects move
  (:mod:`hqov3d.data.legacy_boxes`; its names are importable from here too).
* **OpenPCDet** (a plain list of dicts): ``gt_boxes`` ``[x, y, z, l, w, h, yaw, (vx, vy)]``, pose as
  ``ref_from_car`` / ``car_from_global``; no camera calibration.

Previous sweeps (``sweeps > 1``) are read as each layout lists them (:mod:`hqov3d.data.mmdet3d_layouts`): the first
``sweeps - 1`` listed. ``Frame.meta['ann_indices']`` holds the positions in the entry's annotations of the boxes
kept (a bad box is dropped with a warning); :meth:`Mmdet3dInfoDataset.info_entry` gives an entry as the file holds it.

Sensor paths are resolved against ``data_root`` (default: the info file's folder and its parent) trying the
recorded path, its ``samples/...`` tail and ``samples/<channel>/<file name>``.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from hqov3d.classes import NUSCENES_CLASSES
from hqov3d.data.dataset import Annotations, Dataset, DatasetSummary, bad_box_rows, drop_bad_boxes
from hqov3d.data.frame import Frame
from hqov3d.data.io import image_size_of, load_pickle_safely, read_point_file, resolve_data_path
from hqov3d.data.legacy_boxes import BOX_CONVENTIONS, convert_legacy_boxes, detect_legacy_convention
from hqov3d.data.mmdet3d_layouts import (
    SWEEP_FIELDS,
    SWEEP_FOLDERS,
    check_v2_dataset,
    listed_sweeps,
    parse_sweeps,
)
from hqov3d.errors import DataError
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.transforms import invert_rigid, pose_matrix

log = logging.getLogger(__name__)

NUSCENES_IMAGE_SIZE = (1600, 900)
NUSCENES_CHANNELS = ("x", "y", "z", "intensity", "ring")


class Mmdet3dInfoDataset(Dataset):
    """Frames from an mmdetection3d (v2 or legacy) or OpenPCDet nuScenes info pickle."""

    kind = "mmdet3d"

    def __init__(
        self,
        info_path: str | Path,
        data_root: str | Path | None = None,
        box_convention: str = "auto",
        sweeps: int = 1,
        nonfinite: str = "error",
    ):
        info_path = Path(info_path)
        super().__init__(info_path)
        if box_convention not in BOX_CONVENTIONS:
            raise ValueError(f"box_convention must be one of {BOX_CONVENTIONS}, got {box_convention!r}")
        if sweeps < 1:
            raise ValueError(f"sweeps must be >= 1, got {sweeps}")
        self.sweeps = sweeps
        self._has_sweeps: bool | None = None  # whether any entry lists sweeps (looked up on the first merge)
        self.nonfinite = nonfinite
        self.roots = [Path(data_root)] if data_root is not None else [info_path.parent, info_path.parent.parent]
        raw = load_pickle_safely(info_path)
        self.vocabulary = NUSCENES_CLASSES
        self.categories: dict[int, str] = {}
        if isinstance(raw, dict) and "data_list" in raw:
            self.layout = "v2"
            self.entries = list(raw["data_list"])
            check_v2_dataset(raw, info_path)
            cats = raw.get("metainfo", {}).get("categories", {})
            self.categories = {int(v): str(k) for k, v in cats.items()}
            # the file's own label map is its vocabulary (a KITTI info file names Car, Pedestrian, ...)
            self.vocabulary = tuple(self.categories[i] for i in sorted(self.categories)) or NUSCENES_CLASSES
            self.convention = "lwh"
        elif isinstance(raw, dict) and "infos" in raw:
            self.layout = "legacy"
            self.entries = list(raw["infos"])
            if box_convention == "auto":
                found = detect_legacy_convention(self.entries)
                if found is None:
                    log.warning("%s: cannot tell the box convention from velocities; assuming mmdet3d-v0 "
                                "(w, l, h, -yaw - pi/2). Pass box_convention='lwh' for mmdet3d 1.0 infos.",
                                info_path)
                    found = "mmdet3d-v0"
                box_convention = found
            self.convention = box_convention
        elif isinstance(raw, list) and (not raw or isinstance(raw[0], dict)):
            self.layout = "openpcdet"
            self.entries = raw
            self.convention = "lwh" if box_convention == "auto" else box_convention
        else:
            raise DataError("not an mmdetection3d/OpenPCDet info file (expected 'data_list', 'infos' or a list "
                            "of frame dicts)", info_path)
        self._index: dict[str, int] = {}
        for i, entry in enumerate(self.entries):
            token = self._token(entry, i)
            if token in self._index:
                raise DataError(f"duplicated sample token {token} (entries {self._index[token]} and {i})",
                                info_path)
            self._index[token] = i
        #: entries without camera records: they load as frames without cameras (nothing to find objects in)
        self.without_cameras = sum(not entry.get("images", entry.get("cams")) for entry in self.entries)
        if self.without_cameras:
            log.warning("%s: %d of %d frames have no camera entries ('images' or 'cams'%s): they load without "
                        "cameras, so no image detections and no proposals for them", info_path, self.without_cameras,
                        len(self.entries), "; an OpenPCDet info file has none" if self.layout == "openpcdet" else "")

    # ---------------------------------------------------------------------------------------------- ids
    def _token(self, entry: dict, index: int) -> str:
        token = entry.get("token", entry.get("sample_idx"))
        if token is None:
            raise DataError(f"entry {index} has no 'token'", self.root)
        return str(token)

    def frame_ids(self) -> list[str]:
        return list(self._index)

    def info_entry(self, frame_id: str) -> dict:
        """The frame's entry as the info file holds it (not a copy: do not change it)."""
        if frame_id not in self._index:
            raise DataError(f"no frame {frame_id!r} in this info file", self.root)
        return self.entries[self._index[frame_id]]

    def camera_names(self) -> list[str]:
        if not self.entries:
            return []
        entry = self.entries[0]
        return list(entry.get("images", entry.get("cams", {})).keys())

    def point_file(self, frame_id: str) -> Path:
        entry = self.info_entry(frame_id)
        if self.layout == "v2":
            recorded = entry["lidar_points"]["lidar_path"]
        else:
            recorded = entry["lidar_path"]
        return resolve_data_path(recorded, self.roots, ("samples/LIDAR_TOP",))

    # ---------------------------------------------------------------------------------------------- gt
    def annotations(self, frame_id: str) -> Annotations:
        return drop_bad_boxes(self._raw_annotations(frame_id), self.root, frame_id)  # a bad box drops only itself

    def _raw_annotations(self, frame_id: str) -> Annotations:
        entry = self.info_entry(frame_id)
        try:
            if self.layout == "v2":
                inst = entry.get("instances", [])
                boxes = np.array([i["bbox_3d"] for i in inst], dtype=np.float64).reshape(-1, 7)
                names = tuple(self.categories.get(int(i["bbox_label_3d"]), "other") for i in inst)
                num = np.array([i.get("num_lidar_pts", -1) for i in inst], dtype=np.int64)
                ann = Annotations(boxes, names, num if len(num) and (num >= 0).all() else None)
            else:
                boxes = convert_legacy_boxes(entry.get("gt_boxes", np.zeros((0, 7))), self.convention)
                names = tuple(str(n) for n in entry.get("gt_names", []))
                num = entry.get("num_lidar_pts")
                ann = Annotations(boxes, names, None if num is None else np.asarray(num, dtype=np.int64))
        except (KeyError, ValueError, TypeError) as exc:
            raise DataError(f"malformed annotations: {type(exc).__name__}: {exc}", self.root, frame_id) from exc
        return ann

    # ---------------------------------------------------------------------------------------------- frames
    def _lidar2global(self, entry: dict) -> np.ndarray | None:
        if self.layout == "v2":
            ego2global = np.asarray(entry["ego2global"], dtype=np.float64)
            lidar2ego = np.asarray(entry["lidar_points"]["lidar2ego"], dtype=np.float64)
            return ego2global @ lidar2ego
        if self.layout == "legacy":
            lidar2ego = pose_matrix(entry["lidar2ego_translation"], entry["lidar2ego_rotation"])
            ego2global = pose_matrix(entry["ego2global_translation"], entry["ego2global_rotation"])
            return ego2global @ lidar2ego
        if "ref_from_car" in entry and "car_from_global" in entry:
            return invert_rigid(np.asarray(entry["ref_from_car"]) @ np.asarray(entry["car_from_global"]))
        return None

    def lidar2global(self, frame_id: str) -> np.ndarray | None:
        try:
            return self._lidar2global(self.info_entry(frame_id))
        except (KeyError, ValueError) as exc:
            raise DataError(f"bad pose: {exc}", self.root, frame_id) from exc

    def _cameras(self, entry: dict, frame_id: str) -> dict[str, Camera]:
        cams: dict[str, Camera] = {}
        records = entry.get("images", entry.get("cams", {})) or {}
        for name, rec in records.items():
            try:
                if self.layout == "v2":
                    intr = np.asarray(rec["cam2img"], dtype=np.float64)
                    if intr.shape == (4, 4) and np.allclose(intr[3], [0, 0, 0, 1]) and np.allclose(intr[:3, 3], 0):
                        intr = intr[:3, :3]
                    lidar2cam = np.asarray(rec["lidar2cam"], dtype=np.float64)
                    recorded = rec["img_path"]
                else:
                    intr = np.asarray(rec["cam_intrinsic"], dtype=np.float64)
                    cam2lidar = np.eye(4)
                    cam2lidar[:3, :3] = np.asarray(rec["sensor2lidar_rotation"], dtype=np.float64)
                    cam2lidar[:3, 3] = np.asarray(rec["sensor2lidar_translation"], dtype=np.float64).reshape(3)
                    lidar2cam = invert_rigid(cam2lidar)
                    recorded = rec["data_path"]
                path = resolve_data_path(recorded, self.roots, (f"samples/{name}",))
                size = image_size_of(path, frame_id)
                if size is None:
                    log.warning("%s: frame %s: image %s not found; using the nuScenes size %s",
                                self.root, frame_id, path, NUSCENES_IMAGE_SIZE)
                    size = NUSCENES_IMAGE_SIZE
                cams[name] = Camera(name, intr, lidar2cam, size, path)
            except DataError:
                raise
            except (KeyError, TypeError) as exc:
                raise DataError(f"camera {name}: missing calibration field {exc}", self.root, frame_id) from exc
            except ValueError as exc:
                raise DataError(f"bad calibration: {exc}", self.root, frame_id) from exc
        return cams

    def _read_sweeps(self, entry: dict, frame_id: str, key_points: np.ndarray) -> np.ndarray:
        """The keyframe and the first ``sweeps - 1`` listed sweeps in its LiDAR frame, with a time-lag channel."""
        if self._has_sweeps is None:
            self._has_sweeps = any(listed_sweeps(self.layout, e) for e in self.entries)
        if not self._has_sweeps:
            raise DataError(f"{self.sweeps} sweeps requested but the info file records none (no "
                            f"'{SWEEP_FIELDS[self.layout][0]}' in any entry)", self.root, frame_id)
        stacked = [np.concatenate([key_points, np.zeros((len(key_points), 1), np.float32)], axis=1)]
        for sweep in parse_sweeps(self.layout, entry, self.sweeps - 1, self.root, frame_id):
            path = resolve_data_path(sweep.recorded, self.roots, SWEEP_FOLDERS)
            try:
                pts = read_point_file(path, key_points.shape[1], frame_id, self.nonfinite)
            except DataError as exc:
                log.warning("skipping sweep: %s", exc)
                continue
            xyz = pts[:, :3].astype(np.float64)
            if sweep.sweep2lidar is not None:
                xyz = xyz @ sweep.sweep2lidar[:3, :3].T + sweep.sweep2lidar[:3, 3]
            lag = np.full((len(pts), 1), sweep.time_lag, np.float32)
            stacked.append(np.concatenate([xyz.astype(np.float32), pts[:, 3:], lag], axis=1))
        return np.concatenate(stacked)

    def load_frame(self, frame_id: str) -> Frame:
        entry = self.info_entry(frame_id)
        num_feats = int(entry.get("lidar_points", {}).get("num_pts_feats", 5)) if self.layout == "v2" else 5
        path = self.point_file(frame_id)
        points = read_point_file(path, num_feats, frame_id, self.nonfinite)
        channels = NUSCENES_CHANNELS[:num_feats] if num_feats <= 5 else \
            NUSCENES_CHANNELS + tuple(f"c{i}" for i in range(5, num_feats))
        if self.sweeps > 1:
            points = self._read_sweeps(entry, frame_id, points)
            channels = channels + ("time_lag",)
        raw_ann = self._raw_annotations(frame_id)
        ann = drop_bad_boxes(raw_ann, self.root, frame_id)
        try:
            lidar2global = self._lidar2global(entry)
        except (KeyError, ValueError) as exc:
            raise DataError(f"bad pose: {exc}", self.root, frame_id) from exc
        timestamp = entry.get("timestamp")
        if timestamp is not None and self.layout == "legacy":
            timestamp = float(timestamp) / 1e6  # legacy mmdet3d infos store microseconds, OpenPCDet's seconds
        meta = {"lidar_path": str(path), "layout": self.layout, "box_convention": self.convention,
                "ann_indices": np.flatnonzero(~bad_box_rows(raw_ann.boxes))}
        return Frame(
            frame_id=frame_id, points=points, point_channels=channels,
            cameras=self._cameras(entry, frame_id), gt_boxes=ann.boxes, gt_names=ann.names,
            gt_num_points=ann.num_points, lidar2global=lidar2global,
            timestamp=None if timestamp is None else float(timestamp),
            source=str(self.root), dataset=self.kind, meta=meta,
        )

    def summary(self) -> DatasetSummary:
        out = super().summary()
        out.details.update({"layout": self.layout, "convention": self.convention})
        if self.without_cameras:
            out.details["images"] = f"{self.without_cameras} of {len(self.entries)} frames have no camera entries"
        return out

