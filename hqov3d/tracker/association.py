"""Tracking by detection: per class, proposals of consecutive frames in the global frame are joined into tracks by a
constant-velocity Kalman filter and one-to-one assignment (scipy's ``linear_sum_assignment``) on the BEV distance
between each track's predicted centre and the detections. A track is confirmed after ``min_hits`` detections and
ends after ``max_misses`` frames unseen (hysteresis both ways)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from hqov3d.tracker.config import TrackConfig

ACCEL_STD = 2.0  # m/s^2: how far a car, a cyclist or a walker strays from constant velocity between frames
MEASURE_STD = 0.5  # m: a sparse proposal's centre error


@dataclass
class Observation:
    """One proposal of one frame of a sequence.

    Attributes:
        frame: position of the frame in the sequence; index: the proposal's position in the frame's record.
        time: seconds; box: (7,) box in the global frame; score: its confidence; weight: evidence (points x score).
    """

    frame: int
    index: int
    time: float
    box: np.ndarray
    score: float
    weight: float


@dataclass
class Track:
    """A sequence of observations of one object (in time order) and its filter state."""

    track_id: int
    name: str
    observations: list[Observation] = field(default_factory=list)
    state: np.ndarray = field(default_factory=lambda: np.zeros(4))  # x, y, vx, vy (global)
    covariance: np.ndarray = field(default_factory=lambda: np.eye(4))
    misses: int = 0

    @property
    def hits(self) -> int:
        return len(self.observations)

    def predict(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(2,) predicted centre, (4, 4) predicted covariance and (4, 4) transition ``dt`` seconds after the last
        update."""
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        g = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [dt, 0], [0, dt]])
        cov = f @ self.covariance @ f.T + ACCEL_STD ** 2 * g @ g.T
        return (f @ self.state)[:2], cov, f

    def update(self, obs: Observation) -> None:
        if self.observations:
            _, cov, f = self.predict(obs.time - self.observations[-1].time)
            state = f @ self.state
            h = np.eye(2, 4)
            gain = cov @ h.T @ np.linalg.inv(h @ cov @ h.T + MEASURE_STD ** 2 * np.eye(2))
            self.state = state + gain @ (obs.box[:2] - state[:2])
            self.covariance = (np.eye(4) - gain @ h) @ cov
        else:
            self.state = np.array([obs.box[0], obs.box[1], 0.0, 0.0])
            self.covariance = np.diag([MEASURE_STD ** 2] * 2 + [25.0, 25.0])
        self.observations.append(obs)
        self.misses = 0


def associate(frames: list[list[Observation]], name: str, prior_length: float, cfg: TrackConfig,
              first_id: int = 0) -> list[Track]:
    """Tracks of one class over a sequence.

    Args:
        frames: per frame (time order), that frame's observations of the class.
        prior_length: the class prior's length (m), widening the gate for long objects.
        first_id: the first track id to give.

    Returns:
        every track, confirmed (``hits >= cfg.min_hits``) or not, in the order they were born.
    """
    tracks: list[Track] = []
    active: list[Track] = []
    gate = cfg.gate_m + cfg.gate_per_m * prior_length
    max_speed = min(cfg.max_speed, cfg.max_speeds.get(name, cfg.max_speed))
    for k, dets in enumerate(frames):
        if not dets:
            active = _survivors(active, set(), cfg)
            continue
        time = dets[0].time
        cost = np.full((len(active), len(dets)), np.inf)
        centres = np.array([d.box[:2] for d in dets])
        for i, trk in enumerate(active):
            dt = time - trk.observations[-1].time
            pred, _, _ = trk.predict(dt)
            # one detection so far: the velocity is unknown, so any speed up to max_speed is allowed
            reach = gate + (max_speed * dt if trk.hits == 1 else ACCEL_STD * dt * dt / 2 + 0.5 * dt)
            dist = np.hypot(*(centres - pred).T)
            cost[i] = np.where(dist <= reach, dist, np.inf)
        matched_tracks, matched_dets = set(), set()
        if active:
            finite = np.where(np.isfinite(cost), cost, 1e6)
            rows, cols = linear_sum_assignment(finite)
            for r, c in zip(rows, cols):
                if np.isfinite(cost[r, c]):
                    active[r].update(dets[c])
                    matched_tracks.add(r)
                    matched_dets.add(c)
        active = _survivors(active, matched_tracks, cfg)
        for j, det in enumerate(dets):
            if j not in matched_dets:
                trk = Track(first_id + len(tracks), name)
                trk.update(det)
                tracks.append(trk)
                active.append(trk)
    return tracks


def _survivors(active: list[Track], matched: set[int], cfg: TrackConfig) -> list[Track]:
    """The tracks that go on: an unconfirmed track ends at its first miss, a confirmed one after max_misses."""
    out = []
    for i, trk in enumerate(active):
        if i not in matched:
            trk.misses += 1
        if trk.misses == 0 or (trk.hits >= cfg.min_hits and trk.misses <= cfg.max_misses):
            out.append(trk)
    return out
