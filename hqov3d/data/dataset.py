"""The interface every loader implements, and the dataset summary ``hqov3d info`` prints."""
from __future__ import annotations

import abc
import logging
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.errors import DataError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Annotations:
    """Ground truth of one frame, read without touching sensor files.

    Attributes:
        boxes: (M, 7) boxes in the LiDAR frame.
        names: M class names.
        num_points: (M,) LiDAR points per box as the dataset states it, or None.
        track_ids: M object ids that stay the same across a sequence's frames (KITTI tracking, Argoverse), or None.
    """

    boxes: np.ndarray
    names: tuple[str, ...]
    num_points: np.ndarray | None = None
    track_ids: tuple[str, ...] | None = None


def bad_box_rows(boxes: np.ndarray) -> np.ndarray:
    """(M,) bool: rows of (M, >=7) box numbers with a non-finite value or a size (l, w, h) that is not positive."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(len(boxes), -1)
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(boxes).all(axis=1) | ~(boxes[:, 3:6] > 0).all(axis=1)


def warn_dropped_boxes(bad: np.ndarray, boxes, names, path: str | Path, frame: str | None, what: str = "box") -> None:
    """Log one warning per dropped annotation: file, frame, its index (``what`` and number), class and values."""
    for i in np.flatnonzero(bad).tolist():
        log.warning("%s: frame %s: dropping annotation %s %d (%s): a non-finite value or a size that is not "
                    "positive: %s", path, frame, what, i, names[i] if i < len(names) else "?",
                    np.round(np.asarray(boxes[i], dtype=np.float64), 3).tolist())


def drop_bad_boxes(ann: Annotations, path: str | Path, frame: str | None) -> Annotations:
    """``ann`` without its boxes with a non-finite value or a size that is not positive, each one logged (file,
    frame, box index, class and values); the other boxes of the frame stay."""
    bad = bad_box_rows(ann.boxes)
    if not bad.any():
        return ann
    warn_dropped_boxes(bad, ann.boxes, ann.names, path, frame)
    keep = ~bad

    def kept(values):  # a column of another length is left as it is: the Frame then reports the mismatch
        if values is None or len(values) != len(keep):
            return values
        return np.asarray(values)[keep] if isinstance(values, np.ndarray) else tuple(v for v, k in zip(values, keep)
                                                                                      if k)

    return Annotations(np.asarray(ann.boxes, dtype=np.float64)[keep], kept(ann.names), kept(ann.num_points),
                       kept(ann.track_ids))


@dataclass
class DatasetSummary:
    """What loads from a dataset: sizes, cameras, classes and whether the sensor files are there."""

    kind: str
    root: str
    frames: int
    cameras: list[str]
    boxes: int
    class_counts: dict[str, int]
    frames_with_points: int
    details: dict = field(default_factory=dict)

    def lines(self) -> list[str]:
        out = [f"dataset      {self.kind}  ({self.root})",
               f"frames       {self.frames}  (point files present for {self.frames_with_points})",
               f"cameras      {', '.join(self.cameras) if self.cameras else '-'}",
               f"boxes        {self.boxes}"]
        for key, value in self.details.items():
            out.append(f"{key:<12} {value}")
        out.append("classes")
        for name, count in sorted(self.class_counts.items(), key=lambda kv: (-kv[1], kv[0])):
            out.append(f"  {name:<34} {count}")
        return out


class Dataset(abc.ABC):
    """A driving dataset: frame ids, frames and their annotations.

    Attributes:
        kind: the loader's name (``Frame.dataset`` of its frames).
        vocabulary: the native class names its annotations use (see :mod:`hqov3d.classes`).
    """

    kind: str = ""
    vocabulary: tuple[str, ...] = ()

    def __init__(self, root: str | Path):
        self.root = Path(root)

    @abc.abstractmethod
    def frame_ids(self) -> list[str]:
        """All frame ids in a stable order."""

    @abc.abstractmethod
    def load_frame(self, frame_id: str) -> Frame:
        """The full frame (points, cameras, annotations).

        Raises:
            DataError: the frame's files are missing or bad; the message names file and frame.
        """

    @abc.abstractmethod
    def annotations(self, frame_id: str) -> Annotations:
        """The frame's ground truth, without reading point clouds or images."""

    @abc.abstractmethod
    def camera_names(self) -> list[str]:
        """Camera channels the dataset's frames carry."""

    @abc.abstractmethod
    def point_file(self, frame_id: str) -> Path:
        """The keyframe point file of a frame (it may not exist)."""

    def missing_frames(self) -> dict[str, str]:
        """Frames the annotations name but that cannot be loaded (no point file, ...): label -> reason.
        They are not in ``frame_ids()``; ``info`` and ``propose``'s summary report them."""
        return {}

    def lidar2global(self, frame_id: str) -> np.ndarray | None:
        """(4, 4) LiDAR -> global pose of a frame without reading its sensor files, where the data has one."""
        return None

    def __len__(self) -> int:
        return len(self.frame_ids())

    def resolve_frame_id(self, key: str | int) -> str:
        """A frame id from an id or a 0-based index into ``frame_ids()``."""
        ids = self.frame_ids()
        if isinstance(key, str) and key in ids:
            return key
        try:
            index = int(key)
        except (TypeError, ValueError):
            raise DataError(f"no frame {key!r} (it has {len(ids)} frames, e.g. {ids[:3]})", self.root) from None
        if not 0 <= index < len(ids):
            raise DataError(f"frame index {index} out of range (it has {len(ids)} frames)", self.root)
        return ids[index]

    def iter_frames(self, skip_bad: bool = False) -> Iterator[Frame]:
        """Yield frames in order; with ``skip_bad`` a frame that fails to load is logged and skipped."""
        for frame_id in self.frame_ids():
            try:
                yield self.load_frame(frame_id)
            except DataError as exc:
                if not skip_bad:
                    raise
                log.warning("skipping frame: %s", exc)

    def summary(self) -> DatasetSummary:
        counts: Counter[str] = Counter()
        ids = self.frame_ids()
        for frame_id in ids:
            counts.update(self.annotations(frame_id).names)
        present = sum(self.point_file(f).is_file() for f in ids)
        out = DatasetSummary(self.kind, str(self.root), len(ids), self.camera_names(), sum(counts.values()),
                             dict(counts), present)
        missing = self.missing_frames()
        if missing:
            shown = "; ".join(f"{k}: {v}" for k, v in list(missing.items())[:3])
            more = "; ..." if len(missing) > 3 else ""
            out.details["not loadable"] = f"{len(missing)} labelled frames ({shown}{more})"
        return out
