"""Class sizes from the run's own data: a class without a prior gets its size from the instances the run observes
well; a class with one (the paper's table, a dataset's measured native prior, or ``--set priors.X``) takes it as a
start, not a cage.

An instance is well observed when its evidence pins its extent: enough LiDAR returns (``min_points``), a 2D box that
is large enough (``min_box_px``) and not cut by the image border (``border_px``), within ``max_range``, and a fitted
box whose projection overlaps the 2D box well (``min_iou``). Its height is then observed (the returns above the
ground and the 2D box's height at its depth pin it); its length where the returns inside the box span at least
``min_span`` of it along its long axis (the LiDAR sees its side), its width where they span that much of its short
axis (its front or back): a car seen end-on shows its width only, one seen broadside its length only. Its size is the
box the selector fits with a wide size search around the start (the measurement pass of
:mod:`hqov3d.pipeline.size_measurement`). A class's size is, per dimension, the median of its instances that
observe it in log size, each weighted by its returns, shrunk towards the start by ``strength`` instances' worth::

    log s = (n * log median + strength * log start) / (n + strength)

and bounded by physical sense (:data:`SIZE_BOUNDS`). ``mode = "fixed"`` keeps the prior as given (the paper's
protocol: no measurement, every class needs a prior).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.config import Settings, setting
from hqov3d.data.class_size import ClassSize
from hqov3d.geometry.boxes import box_frame_xy

#: (low, high) metres a length, width and height of anything a driving dataset labels can have.
SIZE_BOUNDS = ((0.1, 25.0), (0.1, 5.0), (0.1, 5.0))


@dataclass
class SizeConfig(Settings):
    """How each class's size is found (see the module docstring); ``table``: the built-in priors are starts (False:
    only ``priors`` given by the user are, as for a class nobody measured)."""

    mode: str = setting("data", choices=("data", "fixed"))
    table: bool = True
    sample_frames: int = setting(60, ge=1)
    max_instances: int = setting(24, ge=1)
    min_points: int = setting(10, ge=1)
    min_box_px: float = setting(16.0, ge=0.0)
    border_px: float = setting(2.0, ge=0.0)
    min_iou: float = setting(0.5, ge=0.0, le=1.0)
    max_range: float = setting(80.0, gt=0.0)
    min_span: float = setting(0.6, ge=0.0, le=1.0)
    strength: float = setting(2.0, ge=0.0)
    search: tuple[float, float] = (0.5, 2.0)
    rounds: int = setting(2, ge=1)
    settle: float = setting(0.05, ge=0.0)
    free_fit: bool = True


@dataclass
class SizeObservation:
    """One instance's fitted size as (long side, short side, height), how much it counts (its returns), which of
    the three it observes (see the module docstring) and ``extent``, the (3,) metres its returns span along them (a
    lower bound on each, observed or not)."""

    size: np.ndarray
    weight: float
    observed: np.ndarray
    extent: np.ndarray | None = None

    @property
    def footprint(self) -> bool:
        """Both sides of its footprint observed."""
        return bool(self.observed[0] and self.observed[1])


def clamp(size: np.ndarray) -> np.ndarray:
    """(3,) a size within :data:`SIZE_BOUNDS`."""
    return np.array([np.clip(v, lo, hi) for v, (lo, hi) in zip(np.asarray(size, dtype=np.float64), SIZE_BOUNDS)])


def spans(box: np.ndarray, points: np.ndarray) -> tuple[float, float]:
    """How much of (7,) ``box``'s long side and of its short side the (K, >=2) ``points`` span (0 to 1; the box's
    own frame)."""
    extent = _extent(box, points)
    long_side, short_side = max(box[3], box[4]), min(box[3], box[4])
    return float(extent[0] / max(long_side, 1e-6)), float(extent[1] / max(short_side, 1e-6))


def _extent(box: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(3,) metres the (K, >=3) ``points`` span along (7,) ``box``'s long side, its short side and up."""
    if len(points) < 2:
        return np.zeros(3)
    pts = np.asarray(points, dtype=np.float64)
    along, across = box_frame_xy(pts[:, :2] - box[:2], box[6])
    flat = (np.ptp(along), np.ptp(across)) if box[3] >= box[4] else (np.ptp(across), np.ptp(along))
    return np.array([flat[0], flat[1], np.ptp(pts[:, 2]) if pts.shape[1] > 2 else 0.0])


def truncated(box2d: np.ndarray, image_size: tuple[int, int], border_px: float) -> bool:
    """Whether a (4,) 2D box touches the image border (within ``border_px``): the object goes on beyond it."""
    x1, y1, x2, y2 = (float(v) for v in box2d)
    w, h = image_size
    return x1 <= border_px or y1 <= border_px or x2 >= w - border_px or y2 >= h - border_px


def observation(box: np.ndarray, s_iou: float, points: np.ndarray, box2d: np.ndarray, image_size: tuple[int, int],
                cfg: SizeConfig) -> SizeObservation | None:
    """The size observation of a fitted (7,) box and the (K, 3) returns inside it, or None when the instance is not
    well observed (see the module docstring)."""
    if len(points) < cfg.min_points or s_iou < cfg.min_iou or np.hypot(box[0], box[1]) > cfg.max_range:
        return None
    if box2d[3] - box2d[1] < cfg.min_box_px or truncated(box2d, image_size, cfg.border_px):
        return None
    size = np.array([max(box[3], box[4]), min(box[3], box[4]), box[5]], dtype=np.float64)
    extent = _extent(box, points)
    covered = extent[:2] / np.maximum(size[:2], 1e-6)
    return SizeObservation(size, float(min(len(points), 500)),
                           np.array([covered[0] >= cfg.min_span, covered[1] >= cfg.min_span, True]), extent)


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, cum[-1] / 2)])


def estimate(observations: list[SizeObservation], start: np.ndarray | None, cfg: SizeConfig,
             start_source: str = "table", fallback: np.ndarray | None = None) -> ClassSize:
    """A class's size from its instances' observations and its start (the prior, or None), in the start's
    orientation (a barrier's prior is wider than long: so is its estimate); ``fallback`` (long, short, height)
    stands in for a dimension no instance observed, where there is no start."""
    start = None if start is None else np.asarray(start, dtype=np.float64)
    flipped = start is not None and start[0] < start[1]
    size = None if start is None else np.array([max(start[:2]), min(start[:2]), start[2]])
    est, spread, used = [], [], 0
    for dim in range(3):
        obs = [o for o in observations if o.observed[dim]]
        if not obs:
            est.append(np.nan)
            spread.append(np.nan)
            continue
        logs = np.log([o.size[dim] for o in obs])
        weights = np.array([o.weight for o in obs])
        med = _weighted_median(logs, weights)
        n = len(obs)
        used = max(used, n)
        spread.append(float(np.median(np.abs(logs - med))))
        est.append(med if size is None else (n * med + cfg.strength * np.log(size[dim])) / (n + cfg.strength))
    if not used:
        if start is None:
            return ClassSize((1.0, 1.0, 1.0), "none")
        return ClassSize(tuple(float(v) for v in start), start_source, 0, tuple(float(v) for v in start))
    out = np.exp(np.array(est))
    if start is not None:
        out = np.where(np.isnan(out), size, out)
    elif np.isnan(out).any():  # a side no instance showed: what the returns span of it, else the first guess
        spanned = [o.extent for o in observations if o.extent is not None]
        lower = np.quantile(np.stack(spanned), 0.75, axis=0) if spanned else np.full(3, np.nan)
        guess = np.asarray(fallback, dtype=np.float64) if fallback is not None else np.full(3, np.nanmax(out))
        out = np.where(np.isnan(out), np.where(np.isnan(lower) | (lower <= 0), guess, lower), out)
    out = clamp(out)
    if out[1] > out[0]:
        out[[0, 1]] = out[[1, 0]]
    if flipped:
        out[[0, 1]] = out[[1, 0]]
    return ClassSize(tuple(float(v) for v in out), "data", used,
                     None if start is None else tuple(float(v) for v in start),
                     tuple(float(0.0 if np.isnan(v) else v) for v in spread))
