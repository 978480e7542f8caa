"""One model per track: a size, and a pose (centre + heading) at any time of the track.

Size: the weighted median of the frames' (l, w, h), each frame's length and width swapped where its heading is
closer to a right angle from the track's. Moving tracks (fitted speed and distance above the config's) take their
position from a weighted local constant-velocity fit around each time and their heading from its velocity, which
also settles the 180-degree ambiguity a LiDAR box fit has (the frames' own axis where they agree); tracks too slow
for that but covering ``drift_distance`` take their positions from the fit too. Static tracks take one
weighted-median position and the weighted axial mean of the best-observed half of their frames' headings.
Weights: each frame's evidence (points in its box x its score); a frame far off the track's robust line counts
(almost) nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.geometry.boxes import half_turn, wrap_angle
from hqov3d.tracker.association import Track
from hqov3d.tracker.config import TrackConfig

OUTLIER_M = 1.5  # a frame's centre this far from the track's line is not evidence for it
AXIS_AGREEMENT = 0.9  # mean resultant length of the frames' doubled headings: about 13 degrees of spread
MOTION_AXIS_TOLERANCE = np.radians(30.0)


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The weighted median of (N,) values with (N,) non-negative weights (the lower one at an exact half)."""
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, cum[-1] / 2)])


def axial_mean(angles: np.ndarray, weights: np.ndarray) -> float:
    """Weighted mean of (N,) headings modulo pi (a box and its half-turn are one solid), in [-pi/2, pi/2)."""
    return float(half_turn(np.arctan2((weights * np.sin(2 * angles)).sum(),
                                      (weights * np.cos(2 * angles)).sum()) / 2))


def _linear_fit(t: np.ndarray, xyz: np.ndarray, w: np.ndarray, at: float) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares ``xyz(t) = a + b (t - at)`` over (N,) times, (N, 3) positions: (a (3,), b (3,))."""
    dt = t - at
    if np.ptp(t) <= 1e-6 or (w > 0).sum() < 2:
        return (w[:, None] * xyz).sum(0) / max(w.sum(), 1e-12), np.zeros(3)
    design = np.stack([np.ones_like(dt), dt], 1) * np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(design, xyz * np.sqrt(w)[:, None], rcond=None)
    return coef[0], coef[1]


def robust_fit(t: np.ndarray, xyz: np.ndarray, w: np.ndarray, at: float, scale: float = OUTLIER_M,
               iterations: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_linear_fit` with Tukey-biweight reweighting of the BEV residuals, so one misplaced proposal does not
    bend the line: (a (3,), b (3,), (N,) the weights it ended with, zero for outliers beyond ``scale`` m)."""
    weights = w.copy()
    a, b = _linear_fit(t, xyz, weights, at)
    for _ in range(iterations):
        resid = np.hypot(*(xyz[:, :2] - (a[:2] + np.outer(t - at, b[:2]))).T)
        tukey = np.clip(1 - (resid / scale) ** 2, 0, None) ** 2
        if (tukey > 0).sum() < 2:
            break
        weights = w * tukey
        a, b = _linear_fit(t, xyz, weights, at)
    return a, b, weights


@dataclass
class TrackModel:
    """A track's consensus: ``size`` (3,) l, w, h; ``moving``; ``speed`` m/s of the whole-track fit."""

    times: np.ndarray
    centres: np.ndarray
    weights: np.ndarray
    size: np.ndarray
    moving: bool
    speed: float
    heading: float  # static: the one heading; moving: the whole-track velocity's direction
    window: int
    yaw_offset: float = 0.0  # moving: the boxes' axis minus the motion's direction (the object is not a point)
    drifting: bool = False  # covers drift_distance: positions from the line even when too slow for a heading

    def velocity(self, time: float) -> np.ndarray:
        """(2,) global vx, vy (m/s) at ``time``: the local fit's for a moving track, zero for a static one."""
        if not self.moving:
            return np.zeros(2)
        lo, hi = self._window(time)
        return robust_fit(self.times[lo:hi], self.centres[lo:hi], self.weights[lo:hi], time)[1][:2]

    def _window(self, time: float) -> tuple[int, int]:
        near = int(np.argmin(np.abs(self.times - time)))
        lo, hi = max(0, near - self.window), min(len(self.times), near + self.window + 1)
        return (lo, hi) if hi - lo >= 3 else (0, len(self.times))  # too few for a local velocity: the whole line

    def pose(self, time: float) -> np.ndarray:
        """(4,) global x, y, z, yaw of the object at ``time`` (seconds; between or near the track's frames)."""
        if not (self.moving or self.drifting):
            return np.array([weighted_median(self.centres[:, k], self.weights) for k in range(3)] + [self.heading])
        lo, hi = self._window(time)
        a, b, _ = robust_fit(self.times[lo:hi], self.centres[lo:hi], self.weights[lo:hi], time)
        if not self.moving:  # a slow walker or a creeping car: its place from the line, its heading from its boxes
            return np.array([a[0], a[1], a[2], self.heading])
        yaw = np.arctan2(b[1], b[0]) if np.hypot(b[0], b[1]) > 0.3 else self.heading
        return np.array([a[0], a[1], a[2], yaw + self.yaw_offset])


def track_model(track: Track, cfg: TrackConfig) -> TrackModel:
    """The consensus of a track's observations (see the module docstring)."""
    obs = track.observations
    times = np.array([o.time for o in obs])
    boxes = np.array([o.box for o in obs])
    weights = np.array([max(o.weight, 1e-3) for o in obs])
    _, b, inlier = robust_fit(times, boxes[:, :3], weights, float(times.mean()))
    weights = np.where(inlier > 0, weights, 1e-3)  # an outlier's size and heading count (almost) nothing either
    speed = float(np.hypot(b[0], b[1]))
    moving = len(obs) >= 2 and speed >= cfg.moving_speed and speed * np.ptp(times) >= cfg.moving_distance
    best = np.argsort(-weights, kind="stable")[: max(1, (len(obs) + 1) // 2)]
    axis = axial_mean(boxes[best, 6], weights[best])
    offset = 0.0
    if moving:
        heading = float(np.arctan2(b[1], b[0]))
        # The boxes' own axis where they agree with each other or with the motion (a short or slow track's line
        # is a poor compass); the motion says which way the object faces. (Limiting the axis to 45 degrees from
        # the motion measured worse on Argoverse: yaw error 0.317 vs 0.298.)
        spread = np.abs((weights[best] * np.exp(2j * boxes[best, 6])).sum()) / weights[best].sum()
        delta = float(half_turn(axis - heading))
        if spread >= AXIS_AGREEMENT or abs(delta) <= MOTION_AXIS_TOLERANCE:
            offset = delta
    else:
        heading = axis
        # of the two half-turns, the one the best-observed half of the frames votes for (by weight)
        ahead = np.abs(wrap_angle(boxes[best, 6] - heading)) <= np.pi / 2
        if weights[best][~ahead].sum() > weights[best][ahead].sum():
            heading = float(wrap_angle(heading + np.pi))
    # each frame's length along the box's axis: swap l and w where its box is turned by about a right angle
    turned = np.abs(half_turn(boxes[:, 6] - heading - offset)) > np.pi / 4
    lw = np.where(turned[:, None], boxes[:, [4, 3]], boxes[:, [3, 4]])
    dims = np.column_stack([lw, boxes[:, 5]])
    size = np.array([weighted_median(dims[:, k], weights) for k in range(3)])
    drifting = len(obs) >= 2 and speed * np.ptp(times) >= cfg.drift_distance
    return TrackModel(times, boxes[:, :3], weights, size, bool(moving), speed, heading, cfg.window, offset,
                      bool(drifting))
