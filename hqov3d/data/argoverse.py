"""Argoverse 1 (tracking) logs: ``lidar/PC_<ns>.ply`` sweeps, amodal boxes, camera images and ego poses.

* A frame is one LiDAR sweep; its id is the sweep's nanosecond timestamp. The sweeps are already in the
  egovehicle frame, so the "LiDAR" frame of hqov3d is the egovehicle frame and ``lidar2global`` is the pose
  ``city_SE3_egovehicle`` at the sweep time.
* Each camera with an image folder contributes the image nearest the sweep in time (within ``max_image_gap_s``).
  Its ``lidar2cam`` compensates the ego motion between the two times, as argoverse-api's
  ``project_lidar_to_img_motion_compensated`` does: ``cam <- ego(t_img) <- city <- ego(t_sweep)``.
* Intrinsics are the pinhole ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``; the radial distortion coefficients are
  ignored, as argoverse-api's own projection ignores them.
"""
from __future__ import annotations

import logging
from functools import lru_cache
from pathlib import Path

import numpy as np

from hqov3d.classes import ARGOVERSE_CLASSES
from hqov3d.data.argoverse_labels import read_argoverse_labels
from hqov3d.data.dataset import Annotations, Dataset, DatasetSummary
from hqov3d.data.frame import Frame
from hqov3d.data.io import drop_bad_points, image_size_of, is_ascii_number, read_json
from hqov3d.data.ply import read_ply_vertices
from hqov3d.errors import DataError
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.transforms import invert_rigid, quaternion_matrix

log = logging.getLogger(__name__)

POINT_CHANNELS = ("x", "y", "z", "intensity", "ring")
CALIB_FILE = "vehicle_calibration_info.json"
LABEL_DIR = "per_sweep_annotations_amodal"


def se3(rotation_wxyz, translation) -> np.ndarray:
    """(4, 4) transform from a (w, x, y, z) quaternion and a (3,) translation."""
    out, t = np.eye(4), np.asarray(translation, dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"translation must be 3 finite numbers, got {np.ravel(t)[:4].tolist()}")
    out[:3, :3], out[:3, 3] = quaternion_matrix(rotation_wxyz), t
    return out


def _stamps(folder: Path, prefix: str, suffix: str) -> dict[int, Path]:
    """``<prefix><ns><suffix>`` files of a folder by ns (other names ignored)."""
    out = {}
    for p in folder.glob(f"{prefix}*{suffix}") if folder.is_dir() else ():
        stem = p.name[len(prefix):len(p.name) - len(suffix)]
        if is_ascii_number(stem):
            out[int(stem)] = p
    return out


def _nearest(stamps: np.ndarray, ns: int) -> tuple[int, float]:
    """Index in sorted (K,) ``stamps`` nearest to ``ns`` and the gap in seconds (inf where K = 0)."""
    if len(stamps) == 0:
        return -1, np.inf
    right = int(np.searchsorted(stamps, ns))
    i = min((j for j in (right - 1, right) if 0 <= j < len(stamps)), key=lambda j: abs(int(stamps[j]) - ns))
    return i, abs(int(stamps[i]) - ns) * 1e-9


class _Log:
    """File index of one log folder: sweeps, labels, poses and camera images by timestamp (no file is read)."""

    def __init__(self, root: Path):
        self.root, self.name = root, root.name
        self.sweeps = _stamps(root / "lidar", "PC_", ".ply")
        self.labels = _stamps(root / LABEL_DIR, "tracked_object_labels_", ".json")
        self.poses = _stamps(root / "poses", "city_SE3_egovehicle_", ".json")
        self.pose_ns = np.array(sorted(self.poses), dtype=np.int64)
        self.images: dict[str, tuple[np.ndarray, list[Path]]] = {}
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            if folder.name.startswith(("stereo_front_", "ring_")):
                found = _stamps(folder, f"{folder.name}_", ".jpg")
                ns = sorted(found)
                self.images[folder.name] = (np.array(ns, dtype=np.int64), [found[t] for t in ns])

    def image_at(self, camera: str, ns: int) -> tuple[int, Path | None, float]:
        """(image ns, path, gap in s) of the camera's image nearest ``ns`` (path None if the camera has none)."""
        stamps, paths = self.images[camera]
        i, gap = _nearest(stamps, ns)
        return (int(stamps[i]), paths[i], gap) if i >= 0 else (0, None, gap)


def calibration_entries(data: object, path: Path) -> dict[str, dict]:
    """``key`` -> ``value`` of a calibration file's ``camera_data_`` list.

    Raises:
        DataError: no such list, an entry without ``key`` / ``value``, or a camera listed twice (which one is
            right is not for the reader to guess), naming the file and the camera.
    """
    try:
        items = [(c["key"], c["value"]) for c in data["camera_data_"]]
    except (KeyError, TypeError) as exc:
        raise DataError(f"bad calibration file: {type(exc).__name__}: {exc}", path) from None
    entries: dict[str, dict] = {}
    for key, value in items:
        if not isinstance(key, str):
            raise DataError(f"bad calibration file: camera key {key!r} is not a string", path)
        if key in entries:
            raise DataError(f"camera {key!r} is listed twice in camera_data_ (which entry is right?)", path)
        entries[key] = value
    return entries


class ArgoverseDataset(Dataset):
    """Sweeps of one Argoverse 1 log folder or of a folder of logs.

    Args:
        root: a log folder (``lidar/`` + ``vehicle_calibration_info.json``) or a folder of them.
        split: comma-separated log folder names to keep (None: all).
        nonfinite: ``"error"`` or ``"drop"`` for NaN/inf points.
        max_image_gap_s: a camera whose nearest image is further from the sweep than this is left out of the frame.
    """

    kind = "argoverse"
    vocabulary = ARGOVERSE_CLASSES

    def __init__(self, root: str | Path, split: str | None = None, nonfinite: str = "error",
                 max_image_gap_s: float = 0.05):
        super().__init__(root)
        if nonfinite not in ("error", "drop"):
            raise ValueError(f"nonfinite must be 'error' or 'drop', got {nonfinite!r}")
        self.nonfinite, self.max_image_gap_s, self.split = nonfinite, max_image_gap_s, split
        if not self.root.is_dir():
            raise DataError("does not exist or is not a folder", self.root)

        def is_log(p: Path) -> bool:
            return (p / "lidar").is_dir() and (p / CALIB_FILE).is_file()

        dirs = [self.root] if is_log(self.root) else sorted(p for p in self.root.iterdir() if p.is_dir() and is_log(p))
        if not dirs:
            raise DataError(f"no Argoverse 1 log here (a folder with lidar/ and {CALIB_FILE}, or a folder of them)",
                            self.root)
        if split is not None:
            wanted = [s.strip() for s in split.split(",") if s.strip()]
            unknown = [s for s in wanted if s not in {d.name for d in dirs}]
            if unknown or not wanted:
                raise DataError(f"unknown log(s) {unknown or split!r} in split; logs found: "
                                f"{[d.name for d in dirs]}", self.root)
            dirs = [d for d in dirs if d.name in wanted]
        self.logs = {d.name: _Log(d) for d in dirs}
        self._index: dict[str, tuple[_Log, int]] = {}
        for lg in self.logs.values():
            for ns in sorted(lg.sweeps):
                if str(ns) in self._index:
                    raise DataError(f"sweep {ns} is in logs {self._index[str(ns)][0].name} and {lg.name}; "
                                    "frame ids (sweep timestamps) must be unique", lg.root / "lidar")
                self._index[str(ns)] = (lg, ns)
        #: log name -> camera -> ((3, 3) K, (4, 4) cam_from_ego), read once per log
        self.calibration = lru_cache(maxsize=None)(self._read_calib)
        self._sizes: dict[Path, tuple[int, int]] = {}  # image size per camera folder: one header read per camera

    def frame_ids(self) -> list[str]:
        return list(self._index)

    def _get(self, frame_id: str) -> tuple[_Log, int]:
        if frame_id not in self._index:
            raise DataError(f"no sweep {frame_id!r} (it has {len(self._index)} sweeps, e.g. "
                            f"{list(self._index)[:3]})", self.root)
        return self._index[frame_id]

    def log_of(self, frame_id: str) -> str:
        """Name of the log folder a frame comes from."""
        return self._get(frame_id)[0].name

    def camera_names(self) -> list[str]:
        return list(dict.fromkeys(c for lg in self.logs.values() for c in lg.images))

    def point_file(self, frame_id: str) -> Path:
        lg, ns = self._get(frame_id)
        return lg.sweeps[ns]

    def missing_frames(self) -> dict[str, str]:
        return {str(ns): f"no lidar/PC_{ns}.ply" for lg in self.logs.values()
                for ns in sorted(set(lg.labels) - set(lg.sweeps))}

    def _pose(self, lg: _Log, ns: int, frame_id: str, what: str = "the sweep") -> np.ndarray:
        """(4, 4) city_SE3_egovehicle at ``ns`` (the time of ``what``), from its own pose file: Argoverse writes one
        at every sensor time, so a missing one is a missing file, not a gap to bridge with another time's pose (the
        ego moves ~0.4 m in the 40 ms to the next one)."""
        path = lg.poses.get(ns)
        if path is None:
            i, gap = _nearest(lg.pose_ns, ns)
            nearest = "the log has no pose file" if i < 0 else f"the nearest pose is {gap * 1e3:.1f} ms away"
            raise DataError(f"missing ego pose file of {what} (time {ns}); {nearest}, and another time's pose "
                            "would misplace the frame", lg.root / "poses" / f"city_SE3_egovehicle_{ns}.json",
                            frame_id)
        data = read_json(path, "pose file", frame_id)
        try:
            return se3(data["rotation"], data["translation"])
        except (ValueError, KeyError, TypeError, IndexError) as exc:
            raise DataError(f"bad pose: {type(exc).__name__}: {exc}", path, frame_id) from exc

    def lidar2global(self, frame_id: str) -> np.ndarray:
        return self._pose(*self._get(frame_id), frame_id)

    def _read_calib(self, log_name: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Camera name -> ((3, 3) K, (4, 4) cam_from_ego) for every camera with an image folder in the log."""
        lg = self.logs[log_name]
        path = lg.root / CALIB_FILE
        entries = calibration_entries(read_json(path, "calibration file"), path)
        out = {}
        for cam in lg.images:
            value = entries.get(f"image_raw_{cam}")
            if value is None:
                raise DataError(f"no calibration entry 'image_raw_{cam}' for camera folder {cam}/ "
                                f"(it has {sorted(entries)})", path)
            try:
                k = np.array([[value["focal_length_x_px_"], value["skew_"], value["focal_center_x_px_"]],
                              [0.0, value["focal_length_y_px_"], value["focal_center_y_px_"]],
                              [0.0, 0.0, 1.0]], dtype=np.float64)
                pose = value["vehicle_SE3_camera_"]
                ego_from_cam = se3(pose["rotation"]["coefficients"], pose["translation"])
            except (KeyError, TypeError, ValueError) as exc:
                raise DataError(f"camera {cam}: bad calibration: {type(exc).__name__}: {exc}", path) from exc
            out[cam] = (k, invert_rigid(ego_from_cam))
        return out

    def annotations(self, frame_id: str) -> Annotations:
        lg, ns = self._get(frame_id)
        path = lg.labels.get(ns)
        return read_argoverse_labels(path, frame_id) if path else Annotations(np.zeros((0, 7)), (), None, ())

    def _points(self, path: Path, frame_id: str) -> np.ndarray:
        """(N, 5) float32 ``x, y, z, intensity, ring`` of a sweep."""
        data = read_ply_vertices(path, frame_id)
        missing = [n for n in ("x", "y", "z", "intensity", "laser_number") if n not in data.dtype.names]
        if missing:
            raise DataError(f"PLY lacks vertex properties {missing} (it has {list(data.dtype.names)})", path, frame_id)
        points = np.stack([data[n].astype(np.float32) for n in ("x", "y", "z", "intensity", "laser_number")], 1)
        if len(points) == 0:
            raise DataError("empty point cloud", path, frame_id)
        # NaN/inf coordinates or beyond any sensor's range (the integer channels are always finite)
        return drop_bad_points(points, path, frame_id, self.nonfinite, checked=3)

    def _cameras(self, lg: _Log, ns: int, ego2city: np.ndarray, frame_id: str
                 ) -> tuple[dict[str, Camera], list[str], dict[str, float]]:
        """Cameras with an image near the sweep, the names of those without one, and each image's gap (s)."""
        try:
            calib = self.calibration(lg.name)
        except DataError as exc:  # the cached reader has no frame: add it
            raise DataError(exc.reason, exc.path, frame_id) from exc
        cams, skipped, gaps = {}, [], {}
        for name, (k, cam_from_ego) in calib.items():
            img_ns, path, gap = lg.image_at(name, ns)
            if path is None or gap > self.max_image_gap_s:
                skipped.append(name)
                continue
            # The ego moves between the sweep and the exposure: go through the city frame.
            lidar2cam = cam_from_ego @ invert_rigid(self._pose(lg, img_ns, frame_id, f"the {name} image")) @ ego2city
            if path.parent not in self._sizes:
                size = image_size_of(path, frame_id)
                if size is None:
                    raise DataError(f"image of camera {name} is unreadable (its size is needed)", path, frame_id)
                self._sizes[path.parent] = size
            try:
                cams[name] = Camera(name, k, lidar2cam, self._sizes[path.parent], path)
            except ValueError as exc:
                raise DataError(f"camera {name}: bad calibration: {exc}", lg.root / CALIB_FILE, frame_id) from exc
            gaps[name] = gap
        return cams, skipped, gaps

    def load_frame(self, frame_id: str) -> Frame:
        lg, ns = self._get(frame_id)
        path = lg.sweeps[ns]
        points = self._points(path, frame_id)
        ego2city = self._pose(lg, ns, frame_id)
        cams, skipped, gaps = self._cameras(lg, ns, ego2city, frame_id)
        ann = self.annotations(frame_id)
        return Frame(frame_id=frame_id, points=points, point_channels=POINT_CHANNELS, cameras=cams,
                     gt_boxes=ann.boxes, gt_names=ann.names, gt_track_ids=ann.track_ids, lidar2global=ego2city,
                     timestamp=ns * 1e-9, source=str(path), dataset=self.kind,
                     meta={"log_id": lg.name, "lidar_path": str(path), "cameras_without_image": skipped,
                           "image_gap_s": gaps, "label_path": str(lg.labels[ns]) if ns in lg.labels else None})

    def summary(self) -> DatasetSummary:
        out = super().summary()
        near = {c: 0 for c in self.camera_names()}
        for lg, ns in self._index.values():
            for cam in lg.images:
                near[cam] += lg.image_at(cam, ns)[2] <= self.max_image_gap_s
        unlabelled = sum(ns not in lg.labels for lg, ns in self._index.values())
        out.details.update({
            "logs": f"{len(self.logs)} ({', '.join(list(self.logs)[:3])}{', ...' if len(self.logs) > 3 else ''})",
            "images": "; ".join(f"{c} {n}/{len(self._index)} frames within {self.max_image_gap_s:g} s "
                                f"({len(self._index) - n} without)" for c, n in near.items()) or "-",
            "unlabelled": f"{unlabelled} sweeps without {LABEL_DIR}/ file"})
        return out
