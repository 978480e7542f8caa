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
  boxes worse on 4 of the 7 sets of BENCHMARKS.md, real KITTI cars most (glass lets the LiDAR through a car).
* ``E``, edge fit: the bird's-eye-view distance from each return to the nearest face the sensor can see (the
  L-shape of a car's near corner, the flank of a bus), capped and scaled the same way. It aligns the yaw with the
  visible surfaces, which point coverage alone cannot do once every point is inside. Its weight shrinks with the
  prior's longest side below ``edge_length`` (3 m): a pedestrian's or cyclist's returns are limbs and a frame, not faces
  (measured: the full weight cost pedestrians 0.06-0.08 BEV IoU on the nuScenes keyframe and KITTI).

The box with the highest ``J`` among the starts and everything searched wins; a start is one of the candidates, so
the fit never returns a box the objective rates below the lattice's best.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.config import Settings, setting
from hqov3d.errors import ConfigError
from hqov3d.geometry.boxes import wrap_angle
from hqov3d.geometry.camera import Camera
from hqov3d.localizer.ground import GroundModel
from hqov3d.selector.fit_terms import fit_terms


@dataclass
class ContinuousFitConfig(Settings):
    """Settings of the continuous fit (see the module docstring)."""

    starts: int = setting(2, ge=1)
    population: int = setting(16, ge=2)
    iterations: int = setting(6, ge=0)
    elite: int = setting(4, ge=1)
    size_range: tuple[float, float] = (0.85, 1.15)
    max_shift: float = setting(1.5, ge=0.0)
    sigma_xy: float = setting(0.25, gt=0.0)
    sigma_yaw: float = setting(0.12, gt=0.0)
    sigma_size: float = setting(0.04, gt=0.0)
    w_free: float = setting(0.0, ge=0.0)
    w_edge: float = setting(0.1, ge=0.0)
    edge_length: float = setting(3.0, ge=0.0)  # w_edge x min(1, prior's longest side / this); 0: w_edge for all
    cap: float = setting(0.5, gt=0.0)
    max_points: int = setting(64, ge=1)

    def check(self) -> None:
        if self.elite > self.population:
            raise ConfigError(f"elite must be in [1, population = {self.population}], got {self.elite}")
        lo, hi = self.size_range
        if not 0 < lo <= 1 <= hi:
            raise ConfigError(f"size_range must satisfy 0 < lo <= 1 <= hi, got {self.size_range}")


def subsample(points: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` of (N, 3) points, evenly spread over their order (returns are ordered by scan line),
    with (M,) weights that sum to 1 (each kept point stands for the ones it replaces)."""
    n = len(points)
    if n <= max_points:
        return points, np.full(n, 1.0 / max(n, 1))
    edges = np.linspace(0, n, max_points + 1).astype(np.int64)
    keep = edges[:-1]
    return points[keep], np.diff(edges) / n


@dataclass
class FitResult:
    """``box`` (7,) with its ``s_pts``, ``s_iou`` and ``objective`` J; ``start_objective``: J of the first start (the
    lattice's best)."""

    box: np.ndarray
    s_pts: float
    s_iou: float
    objective: float
    start_objective: float


@dataclass
class FitProblem:
    """One object to fit: (N, 3) cluster ``points``, (S, 7) ``starts`` (the lattice's best first), its ``views``
    ((2D box (4,), camera) pairs), (3,) class ``prior`` (l, w, h), optional (C, 3) ``context`` (the other returns
    in its view, the free-space term's evidence) and ``size_range``, the (low, high) factors of the prior its sizes
    may take (None: the config's; a well-observed object gets a wider one, :mod:`hqov3d.selector.sizes`)."""

    points: np.ndarray
    starts: np.ndarray
    views: list[tuple[np.ndarray, Camera]]
    prior: np.ndarray
    context: np.ndarray | None = None
    size_range: tuple[float, float] | None = None


def fit_continuous(points: np.ndarray, starts: np.ndarray, views: list[tuple[np.ndarray, Camera]], prior: np.ndarray,
                   ground: GroundModel, alpha: float, margin: float, cfg: ContinuousFitConfig,
                   sensor: np.ndarray | None = None, context: np.ndarray | None = None) -> FitResult:
    """Search boxes continuously from (S, 7) start boxes (the lattice's best first); see :func:`fit_many`.

    Args:
        points: (N, 3) cluster points; views: (2D box (4,), camera) pairs; prior: (3,) class size (l, w, h).
        ground: the frame's ground model (the bottom stays on it); alpha, margin: the selector's ``alpha_pts`` and
        ``points_margin``; sensor: (3,) the LiDAR's position (default the origin); context: (C, 3) the other
        returns in the detection's view (the free-space term's evidence; none: no free-space term).

    Returns:
        the best box searched (a start included).
    """
    return fit_many([FitProblem(points, starts, views, prior, context)], ground, alpha, margin, cfg, sensor)[0]


def _padded(clouds: list[np.ndarray], size: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, size, 3) points and (B, size) weights: each cloud's even subsample, zero-weight padding after it."""
    pts, w = np.zeros((len(clouds), size, 3)), np.zeros((len(clouds), size))
    for i, cloud in enumerate(clouds):
        kept, weights = cloud
        pts[i, : len(kept)], w[i, : len(kept)] = kept, weights
    return pts, w


def padded_length(n: int) -> int:
    """Padded length for n points: the next power of two (at least 8). Problems padded alike share an array, and a
    long one does not pad all the others to its length."""
    return max(8, 1 << max(int(n) - 1, 0).bit_length())


def fit_many(problems: list[FitProblem], ground: GroundModel, alpha: float, margin: float, cfg: ContinuousFitConfig,
             sensor: np.ndarray | None = None) -> list[FitResult]:
    """:func:`fit_continuous` for several objects of one frame at once (one vectorised search, so a frame's
    detections share each numpy call). Problems are grouped by their padded point count (a power of two), so each
    one's arithmetic, and its box, is the same whichever problems it is fitted with."""
    sensor = np.zeros(3) if sensor is None else np.asarray(sensor, dtype=np.float64)
    clouds = [subsample(np.asarray(p.points, dtype=np.float64).reshape(-1, 3), cfg.max_points) for p in problems]
    use_context = cfg.w_free != 0
    contexts = [subsample(np.asarray(p.context, dtype=np.float64).reshape(-1, 3), cfg.max_points)
                if use_context and p.context is not None else (np.zeros((0, 3)), np.zeros(0)) for p in problems]
    groups: dict[tuple[int, int], list[int]] = {}
    for i, (cloud, ctx) in enumerate(zip(clouds, contexts)):
        if len(cloud[0]) == 0:
            raise ValueError("fit_continuous needs at least one point")
        if np.asarray(problems[i].starts).size == 0:
            raise ValueError("fit_continuous needs at least one start box")
        if not problems[i].views:
            raise ValueError("fit_continuous needs at least one view (2D box, camera)")
        key = (padded_length(len(cloud[0])), padded_length(len(ctx[0])) if len(ctx[0]) else 0)
        groups.setdefault(key, []).append(i)
    out: list[FitResult | None] = [None] * len(problems)
    for (n_pts, n_ctx), members in groups.items():
        pts, w = _padded([clouds[i] for i in members], n_pts)
        ctx = _padded([contexts[i] for i in members], n_ctx) if n_ctx else (None, None)
        for i, res in zip(members, _search([problems[i] for i in members], pts, w, *ctx, ground, alpha, margin, cfg,
                                           sensor)):
            out[i] = res
    return out  # type: ignore[return-value]


def _search(problems: list[FitProblem], pts: np.ndarray, w: np.ndarray, ctx: np.ndarray | None,
            ctx_w: np.ndarray | None, ground: GroundModel, alpha: float, margin: float, cfg: ContinuousFitConfig,
            sensor: np.ndarray) -> list[FitResult]:
    """The cross-entropy search for B problems with (B, N, 3) padded points and (B, N) weights."""
    n_starts = cfg.starts
    starts = np.stack([_starts(p.starts, n_starts) for p in problems])  # (B, S, 7)
    prior = np.stack([np.asarray(p.prior, dtype=np.float64) for p in problems])  # (B, 3)
    ranges = np.array([p.size_range or cfg.size_range for p in problems], dtype=np.float64)  # (B, 2)
    size_lo, size_hi = (prior * ranges[:, :1])[:, None, :], (prior * ranges[:, 1:])[:, None, :]
    length = prior[:, :2].max(axis=1)
    w_edge = cfg.w_edge * (np.minimum(1.0, length / cfg.edge_length) if cfg.edge_length > 0 else np.ones(len(prior)))
    start_params = starts[..., [0, 1, 3, 4, 5, 6]]  # (B, S, 6)
    # The ground under each start holds for the boxes searched around it (within max_shift of it).
    floor = ground.ground_z(start_params[..., :2].reshape(-1, 2)).reshape(len(problems), n_starts)
    # Each camera scores the boxes of every problem it sees in one call; (b, v) says which problem and which view.
    by_camera: dict[int, tuple[Camera, list[tuple[int, int, np.ndarray]]]] = {}
    for b, prob in enumerate(problems):
        for v, (box2d, camera) in enumerate(prob.views):
            by_camera.setdefault(id(camera), (camera, []))[1].append((b, v, np.asarray(box2d, dtype=np.float64)))
    # Per camera: the problems and views it sees and their 2D boxes (the same for every evaluation)
    seen_by = [(camera, np.array([b for b, _, _ in seen]), np.array([v for _, v, _ in seen]),
                np.stack([b2 for _, _, b2 in seen])) for camera, seen in by_camera.values()]
    n_views = np.array([len(p.views) for p in problems], dtype=np.float64)
    most_views = int(n_views.max())

    def evaluate(params: np.ndarray, start: np.ndarray):
        """(B, K, 6) parameters around starts (K,) -> boxes (B, K, 7), J, S_pts, S_IoU (B, K)."""
        size = np.clip(params[..., 2:5], size_lo, size_hi)
        z = floor[:, start] + size[..., 2] / 2
        boxes = np.concatenate([params[..., :2], z[..., None], size, wrap_angle(params[..., 5:6])], axis=-1)
        s_pts, free, edge = fit_terms(pts, w, boxes, sensor, margin, cfg.cap, ctx, ctx_w)
        per_view = np.zeros((most_views,) + s_pts.shape)
        for camera, rows, views, box2d in seen_by:
            per_view[views, rows] = camera.projected_iou(boxes[rows].reshape(-1, 7), np.repeat(
                box2d, boxes.shape[1], axis=0)).reshape(len(rows), -1)
        s_iou = per_view[0].copy()
        for v in range(1, most_views):  # each problem's views summed in its own order (missing views add 0)
            s_iou += per_view[v]
        s_iou /= n_views[:, None]
        total = alpha * s_pts + (1 - alpha) * s_iou - cfg.w_free * free - w_edge[:, None] * edge
        return boxes, total, s_pts, s_iou

    boxes, j, s_pts, s_iou = evaluate(start_params, np.arange(n_starts))
    rows = np.arange(len(problems))
    k = np.argmax(j, axis=1)
    best = [boxes[rows, k], s_pts[rows, k], s_iou[rows, k], j[rows, k]]
    start_j = j[:, 0].copy()
    sigma0 = np.concatenate([np.full((len(problems), 2), cfg.sigma_xy), cfg.sigma_size * prior,
                             np.full((len(problems), 1), cfg.sigma_yaw)], axis=1)[:, None, :]  # (B, 1, 6)
    mean = start_params.copy()  # (B, S, 6)
    sigma = np.broadcast_to(sigma0, mean.shape).copy()
    origin = start_params[..., :2]
    rng = np.random.default_rng(0)
    cand = np.repeat(np.arange(n_starts), cfg.population)
    for _ in range(cfg.iterations):
        noise = rng.standard_normal((n_starts, cfg.population, 6))  # the same draws for every problem
        pop = mean[:, :, None, :] + noise[None] * sigma[:, :, None, :]  # (B, S, P, 6)
        pop[:, :, 0, :] = mean  # the current mean is always scored
        shift = pop[..., :2] - origin[:, :, None, :]
        norm = np.linalg.norm(shift, axis=-1, keepdims=True)
        pop[..., :2] = origin[:, :, None, :] + shift * np.minimum(1.0, cfg.max_shift / np.maximum(norm, 1e-12))
        pop[..., 2:5] = np.clip(pop[..., 2:5], size_lo[:, :, None, :], size_hi[:, :, None, :])
        boxes, j, s_pts, s_iou = evaluate(pop.reshape(len(problems), -1, 6), cand)
        k = np.argmax(j, axis=1)
        better = j[rows, k] > best[3]
        for slot, value in enumerate((boxes[rows, k], s_pts[rows, k], s_iou[rows, k], j[rows, k])):
            best[slot] = np.where(better[(...,) + (None,) * (value.ndim - 1)], value, best[slot])
        j = j.reshape(len(problems), n_starts, cfg.population)
        top = np.argsort(-j, axis=2, kind="stable")[..., : cfg.elite]
        elite = np.take_along_axis(pop, top[..., None], axis=2)  # (B, S, E, 6)
        # Yaw is circular with period pi for the objective: average the elite around its best member.
        ref = elite[..., :1, 5]
        elite[..., 5] = ref + (elite[..., 5] - ref + np.pi / 2) % np.pi - np.pi / 2
        mean = elite.mean(axis=2)
        sigma = np.maximum(elite.std(axis=2), sigma0 * 0.1)
    return [FitResult(best[0][b], float(best[1][b]), float(best[2][b]), float(best[3][b]), float(start_j[b]))
            for b in range(len(problems))]


def _starts(starts: np.ndarray, n: int) -> np.ndarray:
    """(n, 7): the first ``n`` of (S, 7) starts, the last repeated where there are fewer."""
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 7)
    return starts[np.minimum(np.arange(n), len(starts) - 1)]
