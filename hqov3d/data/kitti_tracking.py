"""KITTI tracking: ``velodyne/<seq>/``, ``image_02/<seq>/``, ``image_03/<seq>/``, ``calib/``, ``label_02/``.

Frame ids are ``"<seq>_<frame:06d>"`` for the scans present. Geometry is the object benchmark's (see
:mod:`hqov3d.data.kitti`; the calibration may use either key set). The label file holds one line per object per
frame (frame, track id, then an object label line); its 2D boxes are in image_02 pixels. A frame uses image_02 where
that image exists, else image_03 (the right camera, P3), else it has no camera: its points are then cropped to
image_02's view at KITTI's nominal image size, because the labels only cover that view.
"""
from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hqov3d.data.dataset import Annotations, Dataset, DatasetSummary
from hqov3d.data.frame import Frame
from hqov3d.data.io import image_size_of, is_ascii_number, read_point_file, read_text
from hqov3d.data.kitti import (
    KITTI_CHANNELS,
    KITTI_IMAGE_SIZE,
    crop_to_view,
    kitti_boxes,
    label_columns,
    label_vocabulary,
    parse_label_fields,
)
from hqov3d.data.kitti_calib import KittiCalib
from hqov3d.errors import DataError
from hqov3d.geometry.camera import Camera

log = logging.getLogger(__name__)

CAMERAS = ("image_02", "image_03")
LABEL_CAMERA = "image_02"  # the camera the label files' 2D boxes are drawn in


@dataclass
class SequenceLabels:
    """A parsed ``label_02/<seq>.txt``.

    Attributes:
        frames: label columns per frame index (as :func:`~hqov3d.data.kitti.parse_kitti_labels`, plus
            ``track_ids``), objects only.
        labelled: every frame index with a line, DontCare regions included.
        dontcare: number of DontCare lines.
    """

    frames: dict[int, dict] = field(default_factory=dict)
    labelled: set[int] = field(default_factory=set)
    dontcare: int = 0


def frame_id_of(seq: str, index: int) -> str:
    return f"{seq}_{index:06d}"


def parse_tracking_labels(path: Path, seq: str) -> SequenceLabels:
    """Parse a tracking label file (17 fields, an 18th score column optional).

    Raises:
        DataError: naming the file, the line and (where its first field is a frame number) the frame.
    """
    out = SequenceLabels()
    index, tracks, names, rows = [], [], [], []
    seen: dict[tuple[int, str], int] = {}
    for line_no, line in enumerate(read_text(path, "label file").splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        frame_no = int(fields[0]) if is_ascii_number(fields[0]) else None
        frame = None if frame_no is None else frame_id_of(seq, frame_no)
        vals = parse_label_fields(fields, 2, line_no, path, frame)
        if frame_no is None:
            raise DataError(f"line {line_no}: frame {fields[0]!r} is not a non-negative integer", path)
        out.labelled.add(frame_no)
        if fields[2] == "DontCare":  # an image region to ignore, not an object
            out.dontcare += 1
            continue
        if vals is None:  # one bad annotation (non-finite, a size that is not positive): logged, dropped alone
            continue
        try:
            if not re.fullmatch(r"-?[0-9]+", fields[1]):  # int() would take '٣' too
                raise ValueError(fields[1])
            track = str(int(fields[1]))
        except ValueError:
            raise DataError(f"line {line_no}: track id {fields[1]!r} is not an integer", path, frame) from None
        if (frame_no, track) in seen:
            raise DataError(f"line {line_no}: track id {track} already used on line {seen[frame_no, track]}",
                            path, frame)
        seen[frame_no, track] = line_no
        index.append(frame_no)
        tracks.append(track)
        names.append(fields[2])
        rows.append(vals)
    index_arr = np.array(index, dtype=np.int64)
    for frame_no in np.unique(index_arr).tolist():
        sel = np.flatnonzero(index_arr == frame_no)
        lab = label_columns([rows[i] for i in sel], [names[i] for i in sel])
        lab["track_ids"] = tuple(tracks[i] for i in sel)
        out.frames[frame_no] = lab
    return out


class KittiTrackingDataset(Dataset):
    """Frames of KITTI tracking sequences (all of a split folder's, or those ``split`` names)."""

    kind = "kitti-tracking"

    def __init__(self, root: str | Path, split: str | None = None, fov_only: bool = True,
                 nonfinite: str = "error"):
        root = Path(root)
        base = root / "training" if (root / "training").is_dir() else root
        wanted = None
        if split and (root / split).is_dir():  # a split folder: training / testing
            base = root / split
        elif split and split == root.name and split in ("training", "testing"):  # root is that folder already
            base = root
        elif split:
            wanted = [s.strip() for s in split.split(",") if s.strip()]
        super().__init__(base)
        self.fov_only = fov_only
        self.nonfinite = nonfinite
        velo, labels = base / "velodyne", base / "label_02"
        if not velo.is_dir() and not labels.is_dir():
            raise DataError("no velodyne/<seq>/ or label_02/ folder: not a KITTI tracking split", base)
        scanned = {p.name for p in velo.iterdir() if p.is_dir()} if velo.is_dir() else set()
        found = sorted(scanned | {p.stem for p in labels.glob("*.txt")})
        if wanted is not None:
            # "3" means sequence 0003: ids are zero-padded to four digits
            wanted = [s if s in found or not is_ascii_number(s) else s.zfill(4) for s in wanted]
            unknown = [s for s in wanted if s not in found]
            if unknown:
                raise DataError(f"unknown sequence(s) {', '.join(unknown)}; this split has "
                                f"{', '.join(found) or 'none'}", base)
        self.sequences = list(dict.fromkeys(wanted)) if wanted is not None else found
        self._scans: dict[str, tuple[str, int, Path]] = {}  # frame id -> sequence, frame index, point file
        for seq in self.sequences:
            for path in sorted((velo / seq).glob("*.bin")):
                if not is_ascii_number(path.stem):
                    log.warning("%s: not a KITTI scan name (expected <frame>.bin), ignored", path)
                    continue
                self._scans[frame_id_of(seq, int(path.stem))] = (seq, int(path.stem), path)
        self._ids = sorted(self._scans)
        self._labels: dict[str, SequenceLabels] = {}
        self._calibs: dict[tuple[str, str], KittiCalib] = {}

    # -- files -----------------------------------------------------------------------------------------------
    def frame_ids(self) -> list[str]:
        return list(self._ids)

    def _scan(self, frame_id: str) -> tuple[str, int, Path]:
        if frame_id not in self._scans:
            raise DataError(f"no frame {frame_id!r} (frame ids are <seq>_<frame:06d>, e.g. "
                            f"{self._ids[:2]})", self.root)
        return self._scans[frame_id]

    def point_file(self, frame_id: str) -> Path:
        if frame_id in self._scans:
            return self._scans[frame_id][2]
        seq, _, index = frame_id.partition("_")
        return self.root / "velodyne" / seq / f"{index}.bin"

    def image_path(self, camera: str, seq: str, index: int) -> Path:
        return self.root / camera / seq / f"{index:06d}.png"

    def frame_camera(self, frame_id: str) -> str | None:
        """The camera a frame uses: image_02 where its image exists, else image_03, else None."""
        seq, index, _ = self._scan(frame_id)
        return next((c for c in CAMERAS if self.image_path(c, seq, index).is_file()), None)

    def camera_names(self) -> list[str]:
        used = {self.frame_camera(f) for f in self._ids}
        return [c for c in CAMERAS if c in used]

    def calib(self, seq: str, camera: str, frame: str) -> KittiCalib:
        key = (seq, camera)
        if key not in self._calibs:  # one file per sequence: parse it once per camera
            self._calibs[key] = KittiCalib(self.root / "calib" / f"{seq}.txt", frame, camera)
        return self._calibs[key]

    @property
    def vocabulary(self) -> tuple[str, ...]:
        """The type names of the sequences' labels (:func:`hqov3d.data.kitti.label_vocabulary`)."""
        return label_vocabulary({n for seq in self.sequences for lab in self.sequence_labels(seq).frames.values()
                                 for n in lab["names"]})

    def sequence_labels(self, seq: str) -> SequenceLabels:
        """The parsed ``label_02/<seq>.txt`` (empty where there is none, e.g. the testing split); cached."""
        if seq not in self._labels:
            path = self.root / "label_02" / f"{seq}.txt"
            self._labels[seq] = parse_tracking_labels(path, seq) if path.is_file() else SequenceLabels()
        return self._labels[seq]

    def missing_frames(self) -> dict[str, str]:
        out = {}
        for seq in self.sequences:
            for index in sorted(self.sequence_labels(seq).labelled):
                if frame_id_of(seq, index) not in self._scans:
                    out[frame_id_of(seq, index)] = f"no velodyne/{seq}/{index:06d}.bin"
        return out

    # -- frames ----------------------------------------------------------------------------------------------
    def _frame_labels(self, frame_id: str, calib: KittiCalib) -> tuple[Annotations, dict]:
        seq, index, _ = self._scan(frame_id)
        lab = self.sequence_labels(seq).frames.get(index)
        if lab is None:
            return Annotations(np.zeros((0, 7)), (), track_ids=()), {"bbox": np.zeros((0, 4))}
        boxes = kitti_boxes(lab, calib, self.root / "label_02" / f"{seq}.txt", frame_id)
        return Annotations(boxes, tuple(lab["names"]), track_ids=lab["track_ids"]), lab

    def annotations(self, frame_id: str) -> Annotations:
        seq = self._scan(frame_id)[0]
        return self._frame_labels(frame_id, self.calib(seq, LABEL_CAMERA, frame_id))[0]

    def load_frame(self, frame_id: str) -> Frame:
        seq, index, point_path = self._scan(frame_id)
        cam_name = self.frame_camera(frame_id)
        calib = self.calib(seq, cam_name or LABEL_CAMERA, frame_id)
        points = read_point_file(point_path, 4, frame_id, self.nonfinite)
        cameras: dict[str, Camera] = {}
        if cam_name is not None:
            path = self.image_path(cam_name, seq, index)
            size = image_size_of(path, frame_id)
            if size is None:
                raise DataError(f"image of camera {cam_name} is unreadable (its size is needed)", path, frame_id)
            view = cameras[cam_name] = calib.camera(cam_name, size, path, frame_id)
        else:
            view = calib.camera(LABEL_CAMERA, KITTI_IMAGE_SIZE, None, frame_id)
        if self.fov_only:
            points = crop_to_view(points, view, point_path, frame_id)
        ann, lab = self._frame_labels(frame_id, calib)
        meta: dict = {"sequence": seq, "frame_index": index, "rect_from_lidar": calib.rect_from_lidar,
                      "label_bbox2d": lab["bbox"], "label_bbox2d_camera": LABEL_CAMERA}
        for key in ("truncated", "occluded", "alpha", "score"):
            if key in lab:
                meta[f"label_{key}"] = lab[key]
        # the images this frame lacks: image_02 where it only has image_03, both where it has no camera
        expected = CAMERAS if cam_name is None else (LABEL_CAMERA,)
        missing = [str(self.image_path(c, seq, index)) for c in expected if c != cam_name]
        if missing:
            meta["missing_images"] = missing
        return Frame(frame_id=frame_id, points=points, point_channels=KITTI_CHANNELS, cameras=cameras,
                     gt_boxes=ann.boxes, gt_names=ann.names, gt_track_ids=ann.track_ids, source=str(self.root),
                     dataset=self.kind, meta=meta)

    def summary(self) -> DatasetSummary:
        out = super().summary()
        per_seq = {seq: sum(s == seq for s, _, _ in self._scans.values()) for seq in self.sequences}
        used = [self.frame_camera(f) for f in self._ids]
        tracks = {(seq, t) for seq in self.sequences for lab in self.sequence_labels(seq).frames.values()
                  for t in lab["track_ids"]}
        out.details.update({
            "sequences": ", ".join(f"{seq} ({n} scans)" for seq, n in per_seq.items()),
            "images": f"image_02 {used.count('image_02')} frames, image_03 only {used.count('image_03')}, "
                      f"none {used.count(None)} (LiDAR only, no cameras)",
            "tracks": f"{len(tracks)} track ids; "
                      f"{sum(self.sequence_labels(s).dontcare for s in self.sequences)} DontCare regions (not boxes)",
            "fov_only": self.fov_only,
        })
        return out
