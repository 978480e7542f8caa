"""nuScenes through nuscenes-devkit: keyframes with LIDAR_TOP and the six cameras.

* ``lidar2cam`` of each camera goes through the global frame at each sensor's own timestamp
  (``cam <- ego(t_cam) <- global <- ego(t_lidar) <- lidar``), which is what nuScenes' own projection does:
  the ego vehicle moves between the LiDAR's and the cameras' capture times.
* ``sweeps > 1`` merges the previous ``sweeps - 1`` LiDAR sweeps, motion-compensated into the keyframe's LiDAR
  frame through their ego poses, and adds a ``time_lag`` channel (seconds before the keyframe), as mmdet3d and
  OpenPCDet do. Keyframe-only annotations stay in the keyframe frame.
* ``Frame.meta`` also carries what the training-info exports write (:mod:`hqov3d.data.training_sensors`):
  ``sensors`` (a :class:`SensorRecord` per channel of the sample), ``lidar_sweeps`` (:class:`LidarSweep` s, up to
  ``LISTED_SWEEPS`` previous sweeps nearest first whatever ``sweeps`` is, with the transforms ``sweeps > 1`` uses)
  and ``ann_attributes`` (each kept annotation's first attribute name; ``"None"`` where it has none).
* GT names are nuScenes detection names (devkit's ``category_to_detection_name``); categories without one
  keep their category name (``movable_object.debris``...).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Iterator

import numpy as np

from hqov3d.classes import NUSCENES_CLASSES
from hqov3d.data.dataset import Annotations, Dataset, DatasetSummary, bad_box_rows
from hqov3d.data.frame import Frame
from hqov3d.data.io import read_json, read_point_file
from hqov3d.errors import DataError
from hqov3d.geometry.box_conversions import boxes_from_nuscenes
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.transforms import invert_rigid, pose_matrix

log = logging.getLogger(__name__)

LIDAR_CHANNEL = "LIDAR_TOP"
POINT_CHANNELS = ("x", "y", "z", "intensity", "ring")
#: Previous sweeps listed in ``Frame.meta["lidar_sweeps"]``: mmdetection3d's converter lists 10, OpenPCDet's 9.
LISTED_SWEEPS = 10


@dataclass(frozen=True)
class SensorRecord:
    """One ``sample_data`` row with its calibration and ego pose.

    Attributes:
        token: the sample_data token.
        path: its file.
        timestamp: seconds.
        sensor2ego: (4, 4) sensor -> ego (its calibrated_sensor).
        ego2global: (4, 4) ego -> global at its timestamp (its ego_pose).
    """

    token: str
    path: Path
    timestamp: float
    sensor2ego: np.ndarray
    ego2global: np.ndarray


@dataclass(frozen=True)
class LidarSweep:
    """A LiDAR sweep before a keyframe, as ``sweeps > 1`` merges it.

    Attributes:
        record: its sample_data row.
        time_lag: keyframe time minus sweep time, seconds.
        sweep2lidar: (4, 4) sweep LiDAR -> keyframe LiDAR, through the global frame at each one's ego pose.
    """

    record: SensorRecord
    time_lag: float
    sweep2lidar: np.ndarray


def find_versions(dataroot: Path) -> list[str]:
    """Table folders (``v1.0-mini``...) below a nuScenes dataroot."""
    return sorted(p.name for p in dataroot.iterdir() if p.is_dir() and (p / "sample.json").is_file()) \
        if dataroot.is_dir() else []


def _table_error(tables: Path, exc: Exception) -> DataError:
    """Why the devkit could not load a table folder: its first table that is no UTF-8 JSON or is nested too deeply
    (named: the devkit's own error does not say which), else ``exc``."""
    for path in sorted(tables.glob("*.json")):
        try:
            read_json(path, "nuScenes table")
        except DataError as bad:
            return bad
    return DataError(f"nuscenes-devkit cannot load version {tables.name}: {type(exc).__name__}: {exc}", tables.parent)


class NuScenesDataset(Dataset):
    """Keyframes of a nuScenes release (or anything in its layout, such as ``hqov3d synth`` output).

    Args:
        dataroot: folder with the version folders, ``samples/`` and ``sweeps/``.
        version: table folder; default: the only one present.
        split: a predefined devkit split (``mini_val``...), a custom split of ``<version>/splits.json``, or
            None for all scenes.
        sweeps: LiDAR sweeps per frame (1 = keyframe only).
        nonfinite: ``"error"`` or ``"drop"`` for NaN/inf points.
    """

    kind = "nuscenes"
    vocabulary = NUSCENES_CLASSES

    def __init__(self, dataroot: str | Path, version: str | None = None, split: str | None = None,
                 sweeps: int = 1, nonfinite: str = "error"):
        from nuscenes.nuscenes import NuScenes

        dataroot = Path(dataroot)
        super().__init__(dataroot)
        versions = find_versions(dataroot)
        if version is None:
            if len(versions) != 1:
                raise DataError(f"pass a version: found {versions or 'no table folders'}", dataroot)
            version = versions[0]
        elif version not in versions:
            raise DataError(f"no tables for version {version!r} (found {versions})", dataroot)
        if sweeps < 1:
            raise ValueError(f"sweeps must be >= 1, got {sweeps}")
        self.version, self.sweeps, self.nonfinite = version, sweeps, nonfinite
        try:
            self.nusc = NuScenes(version=version, dataroot=str(dataroot), verbose=False)
        except (KeyError, ValueError, RecursionError, AssertionError, FileNotFoundError) as exc:  # ValueError: JSON
            raise _table_error(dataroot / version, exc) from exc
        self.split = split
        scenes = self._split_scenes(split)
        samples = [s for s in self.nusc.sample if scenes is None or
                   self.nusc.get("scene", s["scene_token"])["name"] in scenes]
        scene_order = {s["token"]: i for i, s in enumerate(self.nusc.scene)}
        samples.sort(key=lambda s: (scene_order[s["scene_token"]], s["timestamp"]))
        self._ids = [s["token"] for s in samples]
        self._id_set = set(self._ids)

    def _split_scenes(self, split: str | None) -> set[str] | None:
        if split is None:
            return None
        from nuscenes.utils.splits import create_splits_scenes

        predefined = create_splits_scenes()
        if split in predefined:
            return set(predefined[split])
        path = self.root / self.version / "splits.json"
        if path.is_file():
            custom = read_json(path, "splits file")
            if not isinstance(custom, dict):
                raise DataError("expected an object of split name -> scene names", path)
            if split in custom:
                return set(custom[split])
            raise DataError(f"split {split!r} is not in {sorted(custom)} nor a predefined split", path)
        raise DataError(f"unknown split {split!r} (no {path} with custom splits)", self.root)

    def frame_ids(self) -> list[str]:
        return list(self._ids)

    def camera_names(self) -> list[str]:
        if not self._ids:
            return []
        data = self.nusc.get("sample", self._ids[0])["data"]
        return [c for c in data if self.nusc.get("sample_data", data[c])["sensor_modality"] == "camera"]

    def _sample(self, frame_id: str) -> dict:
        if frame_id not in self._id_set:
            raise DataError(f"no sample {frame_id!r} in {self.version}"
                            + (f" split {self.split}" if self.split else ""), self.root)
        return self.nusc.get("sample", frame_id)

    def point_file(self, frame_id: str) -> Path:
        sd = self.nusc.get("sample_data", self._sample(frame_id)["data"][LIDAR_CHANNEL])
        return self.root / sd["filename"]

    def _sensor2global(self, sd: dict) -> np.ndarray:
        record = self._record(sd)
        return record.ego2global @ record.sensor2ego

    def _record(self, sd: dict) -> SensorRecord:
        cs = self.nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ep = self.nusc.get("ego_pose", sd["ego_pose_token"])
        return SensorRecord(sd["token"], self.root / sd["filename"], sd["timestamp"] / 1e6,
                            pose_matrix(cs["translation"], cs["rotation"]),
                            pose_matrix(ep["translation"], ep["rotation"]))

    def _previous_sweeps(self, sd: dict) -> Iterator[LidarSweep]:
        """The LiDAR sweeps before keyframe ``sd``, nearest first, with their transforms into its frame."""
        global2key = invert_rigid(self._sensor2global(sd))
        prev = sd["prev"]
        while prev:
            sweep = self.nusc.get("sample_data", prev)
            prev = sweep["prev"]
            record = self._record(sweep)
            yield LidarSweep(record, (sd["timestamp"] - sweep["timestamp"]) / 1e6,
                             global2key @ record.ego2global @ record.sensor2ego)

    def lidar2global(self, frame_id: str) -> np.ndarray:
        return self._sensor2global(self.nusc.get("sample_data", self._sample(frame_id)["data"][LIDAR_CHANNEL]))

    def _good_annotations(self, anns: list[dict], frame_id: str) -> list[dict]:
        """``anns`` without those with a non-finite value, a size that is not positive or a zero rotation
        quaternion, each dropped one logged with its token; the other annotations of the sample stay."""
        path = self.root / self.version / "sample_annotation.json"
        try:
            raw = np.array([[*a["translation"], *a["size"], *a["rotation"]] for a in anns],
                           dtype=np.float64).reshape(len(anns), 10)
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"malformed annotations: {type(exc).__name__}: {exc}", path, frame_id) from exc
        with np.errstate(invalid="ignore"):
            bad = bad_box_rows(raw) | ~(np.linalg.norm(raw[:, 6:], axis=1) > 1e-6)
        for i in np.flatnonzero(bad).tolist():
            log.warning("%s: frame %s: dropping annotation %s (%s): a non-finite value, a size that is not positive "
                        "or a zero rotation: translation, size (w, l, h), rotation = %s", path, frame_id,
                        anns[i]["token"], anns[i]["category_name"], raw[i].tolist())
        return [a for a, b in zip(anns, bad) if not b]

    def annotations(self, frame_id: str) -> Annotations:
        return self._annotations(frame_id)[0]

    def _annotations(self, frame_id: str) -> tuple[Annotations, list[dict]]:
        """The sample's boxes (LiDAR frame) and the annotation records they came from (bad ones dropped, logged)."""
        from nuscenes.eval.detection.utils import category_to_detection_name

        sample = self._sample(frame_id)
        sd = self.nusc.get("sample_data", sample["data"][LIDAR_CHANNEL])
        anns = self._good_annotations([self.nusc.get("sample_annotation", a) for a in sample["anns"]], frame_id)
        boxes = boxes_from_nuscenes([self.nusc.get_box(a["token"]) for a in anns],
                                    invert_rigid(self._sensor2global(sd)))
        names = tuple(category_to_detection_name(a["category_name"]) or a["category_name"] for a in anns)
        num = np.array([a["num_lidar_pts"] for a in anns], dtype=np.int64)
        return Annotations(boxes, names, num), anns

    def _points(self, sample: dict, frame_id: str) -> tuple[np.ndarray, tuple[str, ...]]:
        sd = self.nusc.get("sample_data", sample["data"][LIDAR_CHANNEL])
        points = read_point_file(self.root / sd["filename"], 5, frame_id, self.nonfinite, POINT_CHANNELS)
        if self.sweeps == 1:
            return points, POINT_CHANNELS
        stacked = [np.concatenate([points, np.zeros((len(points), 1), np.float32)], axis=1)]
        for sweep in self._previous_sweeps(sd):
            if len(stacked) >= self.sweeps:
                break
            try:
                pts = read_point_file(sweep.record.path, 5, frame_id, self.nonfinite, POINT_CHANNELS)
            except DataError as exc:
                log.warning("skipping sweep: %s", exc)
                continue
            to_key = sweep.sweep2lidar
            xyz = pts[:, :3].astype(np.float64) @ to_key[:3, :3].T + to_key[:3, 3]
            lag = np.full((len(pts), 1), sweep.time_lag, np.float32)
            stacked.append(np.concatenate([xyz.astype(np.float32), pts[:, 3:], lag], axis=1))
        return np.concatenate(stacked), POINT_CHANNELS + ("time_lag",)

    def _cameras(self, sample: dict, lidar2global: np.ndarray, frame_id: str) -> dict[str, Camera]:
        cams = {}
        for channel, token in sample["data"].items():
            sd = self.nusc.get("sample_data", token)
            if sd["sensor_modality"] != "camera":
                continue
            cs = self.nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            lidar2cam = invert_rigid(self._sensor2global(sd)) @ lidar2global
            try:
                cams[channel] = Camera(channel, np.asarray(cs["camera_intrinsic"]), lidar2cam,
                                       (sd["width"], sd["height"]), self.root / sd["filename"])
            except ValueError as exc:
                raise DataError(f"bad calibration: {exc}", self.root / self.version / "calibrated_sensor.json",
                                frame_id) from exc
        return cams

    def load_frame(self, frame_id: str) -> Frame:
        sample = self._sample(frame_id)
        sd = self.nusc.get("sample_data", sample["data"][LIDAR_CHANNEL])
        lidar2global = self._sensor2global(sd)
        points, channels = self._points(sample, frame_id)
        ann, records = self._annotations(frame_id)
        # the tokens of the boxes kept, in gt_boxes' order (oracle masks look a GT box's mask up by them)
        ann_tokens = [a["token"] for a in records]
        scene = self.nusc.get("scene", sample["scene_token"])
        attributes = [a["attribute_tokens"] for a in records]
        return Frame(
            frame_id=frame_id, points=points, point_channels=channels,
            cameras=self._cameras(sample, lidar2global, frame_id),
            gt_boxes=ann.boxes, gt_names=ann.names, gt_num_points=ann.num_points,
            lidar2global=lidar2global, timestamp=sample["timestamp"] / 1e6,
            source=str(self.root / sd["filename"]), dataset=self.kind,
            meta={"scene": scene["name"], "ann_tokens": ann_tokens, "lidar_token": sd["token"],
                  "camera_tokens": {c: t for c, t in sample["data"].items() if c != LIDAR_CHANNEL},
                  "sensors": {c: self._record(self.nusc.get("sample_data", t)) for c, t in sample["data"].items()},
                  "lidar_sweeps": list(islice(self._previous_sweeps(sd), LISTED_SWEEPS)),
                  "ann_attributes": [self.nusc.get("attribute", a[0])["name"] if a else "None" for a in attributes]},
        )

    def summary(self) -> DatasetSummary:
        out = super().summary()
        out.details = {"version": self.version, "scenes": len({self.nusc.get("sample", t)["scene_token"]
                                                               for t in self._ids}),
                       "split": self.split or "all scenes", "sweeps": self.sweeps}
        return out
