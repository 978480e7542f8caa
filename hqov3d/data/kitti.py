"""KITTI 3D object detection: ``velodyne``/``velodyne_reduced``, ``image_2``, ``calib``, ``label_2``.

Projection follows the KITTI devkit: ``image = P2 @ R0_rect @ Tr_velo_to_cam @ velo``. ``P2 = K [I | t]``
is split into the camera matrix ``K`` and a translation ``t`` (the stereo baseline), so the camera's
``lidar2cam`` is ``[I | t] @ R0_rect @ Tr_velo_to_cam``. Labels live in rectified camera 0
(``R0_rect @ Tr_velo_to_cam`` from the velodyne frame) and are converted to hqov3d boxes on load.
A full 360-degree scan is cropped to the camera's field of view by default: KITTI labels only cover it.
A split without an ``image_2/`` folder (LiDAR only) loads with no cameras; the crop then uses the calibration at
KITTI's nominal image size. The label-line parser here is shared with :mod:`hqov3d.data.kitti_tracking`.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from hqov3d.classes import KITTI_CLASSES
from hqov3d.data.dataset import Annotations, Dataset, DatasetSummary
from hqov3d.data.frame import Frame
from hqov3d.data.io import image_size_of, read_point_file, read_text
from hqov3d.data.kitti_calib import KittiCalib
from hqov3d.errors import DataError
from hqov3d.geometry.box_conversions import boxes_from_kitti
from hqov3d.geometry.camera import Camera

log = logging.getLogger(__name__)

KITTI_CHANNELS = ("x", "y", "z", "intensity")
#: (width, height) of KITTI's colour images (a few raw drives differ by a few pixels): the field of view
#: a frame without its image is cropped to.
KITTI_IMAGE_SIZE = (1242, 375)
def parse_label_fields(fields: list[str], lead: int, line_no: int, path: Path,
                       frame: str | None) -> np.ndarray | None:
    """Check and convert one KITTI label line, already split into fields.

    A line is ``lead`` leading fields (0 for ``label_2``; 2 for tracking: frame, track id, which the caller
    reads), the type, 14 numbers (truncated, occluded, alpha, bbox x1 y1 x2 y2, h w l, x y z, rotation_y) and
    an optional score. DontCare regions (-1 sizes, -1000 positions) only need to be numbers.

    Returns:
        (15,) float64 numbers after the type, the score NaN where absent; None for an object whose numbers
        are non-finite or whose size is not positive (one bad annotation): logged and dropped, the file's other
        lines stay.

    Raises:
        DataError: a wrong field count or a non-number (a malformed file, not one bad box).
    """
    if len(fields) not in (lead + 15, lead + 16):
        raise DataError(f"line {line_no}: {len(fields)} fields, expected {lead + 15} or {lead + 16}", path, frame)
    try:
        vals = np.array([float(x) for x in fields[lead + 1:]] + [np.nan] * (lead + 16 - len(fields)))
    except ValueError as exc:
        raise DataError(f"line {line_no}: {exc}", path, frame) from exc
    if fields[lead] != "DontCare":
        why = "non-finite values" if not np.all(np.isfinite(vals[:14])) else \
            f"non-positive size h w l = {vals[7:10].tolist()}" if not np.all(vals[7:10] > 0) else None
        if why:
            log.warning("%s: frame %s: line %d: dropping annotation %s: %s", path, frame, line_no, fields[lead], why)
            return None
    return vals


def label_columns(rows: list[np.ndarray], names: list[str]) -> dict[str, np.ndarray | list]:
    """(M, 15) label numbers as the named columns ``parse_kitti_labels`` returns."""
    arr = np.array(rows, dtype=np.float64).reshape(-1, 15)
    return {"names": names, "truncated": arr[:, 0], "occluded": arr[:, 1].astype(int), "alpha": arr[:, 2],
            "bbox": arr[:, 3:7], "hwl_xyz_ry": arr[:, 7:14], "score": arr[:, 14]}


def parse_kitti_labels(path: Path, frame: str) -> dict[str, np.ndarray | list]:
    """Parse a ``label_2`` file (15 fields, a 16th score column optional); DontCare lines are dropped.

    Returns:
        dict with ``names`` (list), ``truncated``, ``occluded``, ``alpha`` (M,), ``bbox`` (M, 4),
        ``hwl_xyz_ry`` (M, 7) and ``score`` (M,) (NaN where absent).
    """
    rows, names = [], []
    for line_no, line in enumerate(read_text(path, "label file", frame).splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        vals = parse_label_fields(fields, 0, line_no, path, frame)
        if vals is not None and fields[0] != "DontCare":
            names.append(fields[0])
            rows.append(vals)
    return label_columns(rows, names)


def crop_to_view(points: np.ndarray, camera: Camera, path: Path, frame: str) -> np.ndarray:
    """(N, C) points -> the (K, C) ones that project into ``camera``'s image; none is a DataError."""
    points = points[camera.project_points(points).in_image]
    if len(points) == 0:
        raise DataError(f"no points in the field of view of camera {camera.name}", path, frame)
    return points


def kitti_boxes(lab: dict, calib: KittiCalib, path: Path, frame: str) -> np.ndarray:
    """(M, 7) LiDAR-frame boxes of parsed labels."""
    try:
        return boxes_from_kitti(lab["hwl_xyz_ry"], calib.rect_from_lidar)
    except ValueError as exc:
        raise DataError(str(exc), path, frame) from exc


def label_vocabulary(types) -> tuple[str, ...]:
    """The class names a KITTI-format dataset's labels use (KITTI's eight, in KITTI's order, then any others in
    sorted order: a converted dataset carries its own); KITTI's eight where there are no labels."""
    found = set(types) - {"DontCare"}
    if not found:
        return KITTI_CLASSES
    return tuple(c for c in KITTI_CLASSES if c in found) + tuple(sorted(found - set(KITTI_CLASSES)))


class KittiDataset(Dataset):
    """Frames of a KITTI object split (``training`` by default). Its vocabulary is the type names its label files
    hold (:func:`label_vocabulary`)."""

    kind = "kitti"

    def __init__(
        self,
        root: str | Path,
        split: str = "training",
        camera: str = "image_2",
        fov_only: bool = True,
        nonfinite: str = "error",
    ):
        root = Path(root)
        scans = ("velodyne", "velodyne_reduced")
        split_dir = root / split if (root / split).is_dir() else root
        if split_dir == root and not any((root / s).is_dir() for s in scans) and root.is_dir():
            splits = sorted(p.name for p in root.iterdir() if any((p / s).is_dir() for s in scans))
            raise DataError(f"no KITTI split {split!r} here (splits: {', '.join(splits) or 'none'})", root)
        super().__init__(split_dir)
        self.camera = camera
        self.fov_only = fov_only
        self.nonfinite = nonfinite
        velo = split_dir / "velodyne"
        if not velo.is_dir() and (split_dir / "velodyne_reduced").is_dir():
            velo = split_dir / "velodyne_reduced"
        if not velo.is_dir():
            raise DataError("no velodyne/ or velodyne_reduced/ folder: not a KITTI object split", split_dir)
        self.velodyne_dir = velo
        # No image folder at all = a LiDAR-only split (frames load without cameras); an image folder that lacks
        # some frame's image is an incomplete copy, and that frame fails to load.
        self.has_images = (split_dir / camera).is_dir()
        self._ids = sorted(p.stem for p in velo.glob("*.bin"))

    def frame_ids(self) -> list[str]:
        return list(self._ids)

    @property
    def vocabulary(self) -> tuple[str, ...]:
        """The type names of the split's label files (read once: the first word of every line)."""
        if getattr(self, "_vocabulary", None) is None:
            types = set()
            for fid in self._ids:
                path = self._label_path(fid)
                if path.is_file():
                    try:
                        types.update(line.split(None, 1)[0] for line in read_text(path, "label file").splitlines()
                                     if line.strip())
                    except DataError:
                        continue  # the frame's own load says what is wrong with its file
            self._vocabulary = label_vocabulary(types)
        return self._vocabulary

    def camera_names(self) -> list[str]:
        return [self.camera] if self.has_images else []

    def point_file(self, frame_id: str) -> Path:
        return self.velodyne_dir / f"{frame_id}.bin"

    def _label_path(self, frame_id: str) -> Path:
        return self.root / "label_2" / f"{frame_id}.txt"

    def _image_path(self, frame_id: str) -> Path:
        """KITTI's ``.png``; a ``.jpg`` where only that exists (converted data sets, ``hqov3d export --to kitti``)."""
        png = self.root / self.camera / f"{frame_id}.png"
        jpg = png.with_suffix(".jpg")
        return jpg if not png.exists() and jpg.exists() else png

    def calib(self, frame_id: str) -> KittiCalib:
        return KittiCalib(self.root / "calib" / f"{frame_id}.txt", frame_id, self.camera)

    def missing_frames(self) -> dict[str, str]:
        known = set(self._ids)
        return {p.stem: f"no {self.velodyne_dir.name}/{p.stem}.bin"
                for p in sorted((self.root / "label_2").glob("*.txt")) if p.stem not in known}

    def _labels(self, frame_id: str, calib: KittiCalib) -> tuple[Annotations, dict]:
        path = self._label_path(frame_id)
        if not path.is_file():
            return Annotations(np.zeros((0, 7)), ()), {"bbox": np.zeros((0, 4))}
        lab = parse_kitti_labels(path, frame_id)
        return Annotations(kitti_boxes(lab, calib, path, frame_id), tuple(lab["names"])), lab

    def annotations(self, frame_id: str) -> Annotations:
        return self._labels(frame_id, self.calib(frame_id))[0]

    def load_frame(self, frame_id: str) -> Frame:
        if frame_id not in self._ids:
            raise DataError(f"no frame {frame_id!r}", self.root)
        calib = self.calib(frame_id)
        points = read_point_file(self.point_file(frame_id), 4, frame_id, self.nonfinite, KITTI_CHANNELS)
        image_path = self._image_path(frame_id)
        cameras: dict[str, Camera] = {}
        meta: dict = {}
        if self.has_images:
            size = image_size_of(image_path, frame_id)
            if size is None:
                raise DataError(f"image of camera {self.camera} is missing or unreadable (its size is needed; a "
                                f"split without a {self.camera}/ folder loads LiDAR-only)", image_path, frame_id)
            view = cameras[self.camera] = calib.camera(self.camera, size, image_path, frame_id)
        else:
            view = calib.camera(self.camera, KITTI_IMAGE_SIZE, None, frame_id)
            meta["missing_images"] = [str(image_path)]
        if self.fov_only:
            points = crop_to_view(points, view, self.point_file(frame_id), frame_id)
        ann, lab = self._labels(frame_id, calib)
        meta.update({"rect_from_lidar": calib.rect_from_lidar, "label_bbox2d": lab["bbox"],
                     "label_bbox2d_camera": self.camera})
        for key in ("truncated", "occluded", "alpha", "score"):
            if key in lab:
                meta[f"label_{key}"] = lab[key]
        return Frame(frame_id=frame_id, points=points, point_channels=KITTI_CHANNELS, cameras=cameras,
                     gt_boxes=ann.boxes, gt_names=ann.names, source=str(self.root), dataset=self.kind, meta=meta)

    def summary(self) -> DatasetSummary:
        out = super().summary()
        no_image = sum(not self._image_path(f).is_file() for f in self._ids)
        no_label = sum(not self._label_path(f).is_file() for f in self._ids)
        if not self.has_images:
            images = f"none: no {self.camera}/ folder, {no_image} frames load LiDAR-only (no cameras)"
        elif no_image:
            images = f"{no_image} frames lack {self.camera}/<id>.png (they fail to load)"
        else:
            images = f"{self.camera} for every frame"
        out.details.update({"velodyne": self.velodyne_dir.name, "fov_only": self.fov_only, "images": images,
                            "labels": f"{no_label} frames have no label_2/<id>.txt (no boxes)" if no_label
                            else "label_2 for every frame"})
        return out
