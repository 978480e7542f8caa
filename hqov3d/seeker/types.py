"""The seeker's types: 2D detections, its config and the seeker / mask-source interfaces (factories: ``factory.py``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from hqov3d.config import Settings, setting
from hqov3d.data.frame import Frame
from hqov3d.errors import ConfigError

SEEKERS = ("gt2d", "file", "grounding-dino", "owlv2")
MASKS = ("box", "sam", "oracle")


@dataclass
class Detection2D:
    """One 2D detection in one camera.

    Attributes:
        camera: camera name.
        box: (4,) ``[x1, y1, x2, y2]`` pixels, clipped to the image.
        score: detector confidence in [0, 1] (1.0 for ground truth).
        label: the detector's label text.
        class_name: the class the label maps to (the key of its size prior).
        mask: optional (h, w) bool foreground mask of the box's pixel crop ``[floor(y1):, floor(x1):]``.
        gt_index: index of the ground-truth box it came from (GT2D only, for diagnostics), else -1.
    """

    camera: str
    box: np.ndarray
    score: float
    label: str
    class_name: str
    mask: np.ndarray | None = None
    gt_index: int = -1

    @property
    def origin(self) -> tuple[int, int]:
        """(x, y) pixel of the mask crop's top-left corner."""
        return int(np.floor(self.box[0])), int(np.floor(self.box[1]))

    def in_box(self, uv: np.ndarray) -> np.ndarray:
        """(N,) which (N, 2) pixels fall in the box (half-open: ``x1 <= u < x2``, ``y1 <= v < y2``)."""
        x1, y1, x2, y2 = self.box
        return (uv[:, 0] >= x1) & (uv[:, 0] < x2) & (uv[:, 1] >= y1) & (uv[:, 1] < y2)

    def contains(self, uv: np.ndarray) -> np.ndarray:
        """(N,) which (N, 2) pixels fall in the box and, where there is one, the mask."""
        inside = self.in_box(uv)
        if self.mask is None or not inside.any():
            return inside
        ox, oy = self.origin
        idx = np.flatnonzero(inside)
        col = np.clip(uv[idx, 0].astype(int) - ox, 0, self.mask.shape[1] - 1)
        row = np.clip(uv[idx, 1].astype(int) - oy, 0, self.mask.shape[0] - 1)
        inside[idx] = self.mask[row, col]
        return inside


@dataclass
class SeekerConfig(Settings):
    """Where 2D boxes and masks come from.

    Attributes:
        seeker: ``gt2d``, ``file``, ``grounding-dino`` or ``owlv2``.
        masks: ``box`` (the whole box), ``sam`` or ``oracle`` (synthetic instance masks).
        detections: the detections file (``file`` seeker).
        model_dir: local weights of the open-vocabulary detector.
        sam_dir: local SAM weights.
        score_threshold: detections below are dropped.
        text_threshold: GroundingDINO's phrase threshold.
        min_box_pixels: boxes narrower or lower than this are dropped.
        gt2d_min_points: GT2D only boxes of objects with at least this many LiDAR points (the devkit's
            evaluation ignores the others too).
        skip_invalid: ``file`` seeker: log and drop invalid records instead of stopping with the list of them.
        device: torch device for the models (``cpu`` or ``cuda``).
        prompts: class -> prompt text for the open-vocabulary detectors (default: the class name with spaces).
    """

    seeker: str = setting("gt2d", choices=SEEKERS)
    masks: str = setting("box", choices=MASKS)
    detections: str | None = None
    model_dir: str | None = None
    sam_dir: str | None = None
    score_threshold: float = setting(0.3, ge=0.0, le=1.0)
    text_threshold: float = setting(0.25, ge=0.0, le=1.0)
    min_box_pixels: float = setting(4.0, ge=0.0)
    gt2d_min_points: int = setting(1, ge=0)
    skip_invalid: bool = False
    device: str = "cpu"
    prompts: dict[str, str] = field(default_factory=dict)

    def check(self) -> None:
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError(f"device must be cpu or cuda[:N], got {self.device!r}")


class Seeker(Protocol):
    def detect(self, frame: Frame, classes: dict[str, str]) -> list[Detection2D]:
        """2D detections of the requested classes (label -> class name) in every camera of ``frame``."""


class MaskSource(Protocol):
    def attach(self, frame: Frame, detections: list[Detection2D]) -> None:
        """Fill ``Detection2D.mask`` for each detection (in place)."""
