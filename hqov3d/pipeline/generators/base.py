"""What every box generator of ``hqov3d propose`` shares: one frame's input (its detections, non-ground points,
ground model, size priors and a per-camera projection cache) and the interface a generator implements."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, ClassVar, Protocol

import numpy as np

from hqov3d.data.evidence import View
from hqov3d.data.frame import Frame
from hqov3d.data.records import Proposal, SkippedDetection
from hqov3d.geometry.projection import ProjectedPoints
from hqov3d.localizer import GroundModel
from hqov3d.seeker import Detection2D

#: Stage timings every propose record carries (ms), whichever generator ran.
STAGES = ("ground", "localizer", "selector", "baseline", "nms")


def timer() -> Callable[[], float]:
    """A stopwatch: call the result for the milliseconds since."""
    start = time.perf_counter()
    return lambda: (time.perf_counter() - start) * 1e3


@dataclass
class FrameInput:
    """One frame as a box generator sees it.

    Attributes:
        frame: the loaded frame; detections: its 2D detections (every camera).
        points: (N, 3) float64 non-ground LiDAR points (the frame's ``xyz`` without :attr:`ground`'s returns).
        ground: the frame's ground model.
        priors: class -> (3,) size prior (l, w, h) of every detection's class.
        timings: ms per stage (:data:`STAGES`), which the generator adds to.
    """

    frame: Frame
    detections: list[Detection2D]
    points: np.ndarray
    ground: GroundModel
    priors: dict[str, np.ndarray]
    timings: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    _projected: dict[str, ProjectedPoints] = field(default_factory=dict, repr=False)

    def projection(self, camera: str) -> ProjectedPoints:
        """The non-ground points projected into ``camera`` (computed once per frame and camera)."""
        if camera not in self._projected:
            self._projected[camera] = self.frame.cameras[camera].project_points(self.points)
        return self._projected[camera]


def detection_view(det: Detection2D) -> View:
    """The provenance of a detection: its camera, 2D box (pixels, 2 decimals), score and label."""
    return View(det.camera, [round(float(v), 2) for v in det.box], det.score, det.label,
                det.gt_index if det.gt_index >= 0 else None)


class BoxGenerator(Protocol):
    """Turns one frame's 2D detections into 3D proposals (one per object, or per 2D box where the method keeps
    those), each with its :class:`~hqov3d.data.evidence.Evidence`; the caller adds the points in each box and the
    confidence (:func:`hqov3d.pipeline.propose.propose_frame`)."""

    method: ClassVar[str]

    def generate(self, inp: FrameInput) -> tuple[list[Proposal], list[SkippedDetection]]:
        """(proposals with ``score`` = their 2D score, detections that gave no box with the reason)."""
