"""Continuous fit after the discrete selector (our addition to IMCV, ``selector.refine``).

The lattice of :func:`hqov3d.selector.selector.candidate_boxes` scores a fixed set of sizes, yaws and near-face
offsets. This step searches ``x, y, l, w, h, yaw`` continuously around the lattice's best few candidates with a
small vectorised cross-entropy search (a population per start, the elite's mean and spread move each iteration;
the random draws are seeded, so a frame always gives the same box). Sizes stay within ``size_range`` x the class
prior, the centre within ``max_shift`` metres of its start, and the bottom at the ground model's height under the
start. The objective keeps the selector's two terms and adds what the lattice cannot see::

    J = alpha * S_pts + (1 - alpha) * S_IoU - w_free * F - w_edge * E

* ``F``, free space: the LiDAR saw through every ray up to its return, so a box that the ray of another return in
  the view (``context``) passes through claims space the sensor found empty. Mean over those returns of the length
  of their rays inside the box, capped at ``cap`` metres and divided by it. Off by default (``w_free = 0``): it made
  boxes worse on every set we measured, real cars most (glass lets the LiDAR through a car).
* ``E``, edge fit: the bird's-eye-view distance from each return to the nearest face the sensor can see (the
  L-shape of a car's near corner, the flank of a bus), capped and scaled the same way. It aligns the yaw with the
  visible surfaces, which point coverage alone cannot do once every point is inside. Its weight shrinks with the
  prior's length below ``edge_length`` (3 m): a pedestrian's or cyclist's returns are limbs and a frame, not faces
  (measured: the full weight cost pedestrians 0.06-0.08 BEV IoU on the nuScenes keyframe and KITTI).

The box with the highest ``J`` among the starts and everything searched wins; a start is one of the candidates, so
the fit never returns a box the objective rates below the lattice's best.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.geometry.boxes import box_frame_xy, wrap_angle
from hqov3d.geometry.camera import Camera
from hqov3d.localizer.ground import GroundModel


@dataclass
class ContinuousFitConfig:
    """Settings of the continuous fit (see the module docstring)."""

    starts: int = 2
    population: int = 16
    iterations: int = 6
    elite: int = 4
    size_range: tuple[float, float] = (0.85, 1.15)
    max_shift: float = 1.5
    sigma_xy: float = 0.25
    sigma_yaw: float = 0.12
    sigma_size: float = 0.04
    w_free: float = 0.0
    w_edge: float = 0.1
    edge_length: float = 3.0  # w_edge x min(1, prior length / this); 0: w_edge for every class
    cap: float = 0.5
    max_points: int = 128

    def __post_init__(self) -> None:
        for name in ("starts", "population", "elite", "max_points"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"selector fit {name} must be >= 1, got {getattr(self, name)}")
        if self.iterations < 0:
            raise ValueError(f"selector fit iterations must be >= 0, got {self.iterations}")
        lo, hi = (float(v) for v in self.size_range)
        if not 0 < lo <= 1 <= hi:
            raise ValueError(f"selector fit size_range must satisfy 0 < lo <= 1 <= hi, got {self.size_range}")
        self.size_range = (lo, hi)


def subsample(points: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` of (N, 3) points, evenly spread over their order (returns are ordered by scan line),
    with (M,) weights that sum to 1 (each kept point stands for the ones it replaces)."""
    n = len(points)
    if n <= max_points:
        return points, np.full(n, 1.0 / max(n, 1))
    edges = np.linspace(0, n, max_points + 1).astype(np.int64)
    keep = edges[:-1]
    return points[keep], np.diff(edges) / n


def ray_lengths_inside(points: np.ndarray, boxes: np.ndarray, sensor: np.ndarray) -> np.ndarray:
    """(K, N) length of each (N, 3) point's ray from the (3,) sensor that runs inside each of (K, 7) boxes (slab
    method in the box's frame; the segment ends at the point)."""
    u, v = box_frame_xy(points[None, :, :2] - boxes[:, None, :2], boxes[:, 6][:, None])  # (K, N)
    su, sv = box_frame_xy(np.asarray(sensor, dtype=np.float64)[None, :2] - boxes[:, :2], boxes[:, 6])  # (K,)
    s = np.stack([su, sv, sensor[2] - boxes[:, 2]], axis=1)[:, None, :]  # (K, 1, 3)
    p = np.stack([u, v, points[None, :, 2] - boxes[:, None, 2]], axis=2)  # (K, N, 3)
    half = boxes[:, None, 3:6] / 2
    d = p - s
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - s) / d, (half - s) / d
    parallel = d == 0
    inside_slab = np.abs(s) <= half  # a ray parallel to a slab is inside it for every t or none
    lo = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=2)
    hi = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=2)
    t_in, t_out = np.maximum(lo, 0.0), np.minimum(hi, 1.0)
    through = hi < 1.0  # the ray left the box before its return: the sensor saw through it
    return np.where(through, np.maximum(t_out - t_in, 0.0), 0.0) * np.linalg.norm(d, axis=2)


def fit_terms(points: np.ndarray, weights: np.ndarray, boxes: np.ndarray, sensor: np.ndarray, margin: float,
              cap: float, context: np.ndarray | None = None, context_weights: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point coverage, free-space and edge terms of (K, 7) boxes for (N, 3) cluster points with (N,) weights.

    Returns:
        s_pts: (K,) weighted share of the points inside (within ``margin``);
        free: (K,) weighted mean over the (C, 3) ``context`` points (the other returns in the detection's view) of
            the capped length of their sensor rays inside the box, over ``cap`` (zeros without context);
        edge: (K,) weighted mean of the capped BEV distance to the nearest face the sensor sees, over ``cap``.
    """
    u, v = box_frame_xy(points[None, :, :2] - boxes[:, None, :2], boxes[:, 6][:, None])  # (K, N)
    su, sv = box_frame_xy(np.asarray(sensor, dtype=np.float64)[None, :2] - boxes[:, :2], boxes[:, 6])  # (K,)
    a, b, hz = boxes[:, 3:4] / 2, boxes[:, 4:5] / 2, boxes[:, 5:6] / 2
    dz = np.abs(points[None, :, 2] - boxes[:, None, 2])
    inside = (np.abs(u) <= a + margin) & (np.abs(v) <= b + margin) & (dz <= hz + margin)
    s_pts = inside.astype(np.float64) @ weights
    if context is None or len(context) == 0:
        free = np.zeros(len(boxes))
    else:
        free = np.minimum(ray_lengths_inside(context, boxes, sensor), cap) @ context_weights / cap
    # Faces the sensor sees: at most one per axis, the one on the sensor's side when the sensor is beyond it.
    # Distance from each point to the nearest seen face (segment), capped; no face seen (sensor inside): the cap.
    dist = np.full_like(u, cap)
    for coord, across, half, half_across, s_coord in ((u, v, a, b, su), (v, u, b, a, sv)):
        sign = np.where(s_coord >= 0, 1.0, -1.0)[:, None]
        seen = (np.abs(s_coord)[:, None] > half)
        d = np.hypot(coord - sign * half, np.maximum(np.abs(across) - half_across, 0.0))
        dist = np.where(seen, np.minimum(dist, d), dist)
    edge = dist @ weights / cap
    return s_pts, free, edge


def objective(points: np.ndarray, weights: np.ndarray, boxes: np.ndarray, views: list[tuple[np.ndarray, Camera]],
              sensor: np.ndarray, alpha: float, margin: float, cfg: ContinuousFitConfig,
              context: np.ndarray | None = None, context_weights: np.ndarray | None = None, w_edge: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``J`` of (K, 7) boxes (module docstring) with its (K,) ``S_pts`` and ``S_IoU`` (the IoU averaged over the
    views, each against its own 2D box)."""
    s_pts, free, edge = fit_terms(points, weights, boxes, sensor, margin, cfg.cap, context, context_weights)
    s_iou = np.zeros(len(boxes))
    for box2d, camera in views:
        s_iou += camera.projected_iou(boxes, box2d)
    s_iou /= len(views)
    total = alpha * s_pts + (1 - alpha) * s_iou - cfg.w_free * free - w_edge * edge
    return total, s_pts, s_iou


@dataclass
class FitResult:
    """``box`` (7,) with its ``s_pts``, ``s_iou`` and ``objective`` J; ``start_objective``: J of the first start (the
    lattice's best)."""

    box: np.ndarray
    s_pts: float
    s_iou: float
    objective: float
    start_objective: float


def fit_continuous(points: np.ndarray, starts: np.ndarray, views: list[tuple[np.ndarray, Camera]], prior: np.ndarray,
                   ground: GroundModel, alpha: float, margin: float, cfg: ContinuousFitConfig,
                   sensor: np.ndarray | None = None, context: np.ndarray | None = None) -> FitResult:
    """Search boxes continuously from (S, 7) start boxes (the lattice's best first).

    Args:
        points: (N, 3) cluster points; views: (2D box (4,), camera) pairs; prior: (3,) class size (l, w, h).
        ground: the frame's ground model (the bottom stays on it); alpha, margin: the selector's ``alpha_pts`` and
        ``points_margin``; sensor: (3,) the LiDAR's position (default the origin); context: (C, 3) the other
        returns in the detection's view (the free-space term's evidence; none: no free-space term).

    Returns:
        the best box searched (a start included).
    """
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 7)
    if len(starts) == 0:
        raise ValueError("fit_continuous needs at least one start box")
    sensor = np.zeros(3) if sensor is None else np.asarray(sensor, dtype=np.float64)
    pts, w = subsample(np.asarray(points, dtype=np.float64), cfg.max_points)
    prior = np.asarray(prior, dtype=np.float64)
    size_lo, size_hi = prior * cfg.size_range[0], prior * cfg.size_range[1]
    w_edge = cfg.w_edge * (min(1.0, float(max(prior[:2])) / cfg.edge_length) if cfg.edge_length > 0 else 1.0)
    ctx, ctx_w = (None, None) if context is None or cfg.w_free == 0 else subsample(
        np.asarray(context, dtype=np.float64), cfg.max_points)
    rng = np.random.default_rng(0)

    def evaluate(params: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        boxes = params_to_boxes(params, start)
        return (boxes, *objective(pts, w, boxes, views, sensor, alpha, margin, cfg, ctx, ctx_w, w_edge))

    start_params = starts[: cfg.starts][:, [0, 1, 3, 4, 5, 6]]
    # The ground under each start holds for the boxes searched around it (within max_shift of it).
    floor = ground.ground_z(start_params[:, :2])

    def params_to_boxes(params: np.ndarray, start: np.ndarray) -> np.ndarray:
        size = np.clip(params[:, 2:5], size_lo, size_hi)
        return np.column_stack([params[:, :2], floor[start] + size[:, 2] / 2, size, wrap_angle(params[:, 5])])

    best_boxes, best_j, best_pts, best_iou = evaluate(start_params, np.arange(len(start_params)))
    k = int(np.argmax(best_j))
    best = (best_boxes[k], float(best_pts[k]), float(best_iou[k]), float(best_j[k]))
    start_j = float(best_j[0])
    sigma0 = np.array([cfg.sigma_xy, cfg.sigma_xy, *(cfg.sigma_size * prior), cfg.sigma_yaw])
    mean = start_params.copy()  # (S, 6)
    sigma = np.tile(sigma0, (len(mean), 1))
    origin = start_params[:, :2]
    for _ in range(cfg.iterations):
        noise = rng.standard_normal((len(mean), cfg.population, 6))
        pop = mean[:, None, :] + noise * sigma[:, None, :]
        pop[:, 0, :] = mean  # the current mean is always scored
        shift = pop[..., :2] - origin[:, None, :]
        norm = np.linalg.norm(shift, axis=-1, keepdims=True)
        pop[..., :2] = origin[:, None, :] + shift * np.minimum(1.0, cfg.max_shift / np.maximum(norm, 1e-12))
        pop[..., 2:5] = np.clip(pop[..., 2:5], size_lo, size_hi)
        flat = pop.reshape(-1, 6)
        boxes, j, s_pts, s_iou = evaluate(flat, np.repeat(np.arange(len(mean)), cfg.population))
        k = int(np.argmax(j))
        if j[k] > best[3]:
            best = (boxes[k], float(s_pts[k]), float(s_iou[k]), float(j[k]))
        j = j.reshape(len(mean), cfg.population)
        top = np.argsort(-j, axis=1, kind="stable")[:, : cfg.elite]
        elite = np.take_along_axis(pop, top[..., None], axis=1)  # (S, E, 6)
        # Yaw is circular with period pi for the objective: average the elite around its best member.
        ref = elite[:, :1, 5]
        elite[..., 5] = ref + (elite[..., 5] - ref + np.pi / 2) % np.pi - np.pi / 2
        mean = elite.mean(axis=1)
        sigma = np.maximum(elite.std(axis=1), sigma0 * 0.1)
    return FitResult(*best, start_objective=start_j)
