"""Object Localizer: from the LiDAR points inside one 2D mask to a merged cluster and its box (paper, Algorithm 1).

1. Candidate points: non-ground points projecting into the mask (the caller removes ground, see ``ground.py``).
2. Geometry score per point (paper eq. 2): ``Normalized(1 - sqrt((x'^2 + y'^2 + r'^2) / 3))`` with ``x', y'`` the
   offsets from the 2D box centre divided by its half width / height and ``r'`` the LiDAR range min-max normalised
   over the candidates; ``Normalized`` rescales to [0, 1].
3. DBSCAN (eps 0.5 m, min_samples 1) on the candidates' xyz; cluster score ``S_geo`` = share of the total geometry
   score (eq. 3). With min_samples 1 every point is a core point, so DBSCAN's clusters are the connected components
   of the graph joining points within eps: :func:`hqov3d.localizer.dbscan.eps_components` finds them on a voxel grid,
   numbered as sklearn numbers them (by first point), about 9x faster than sklearn on dense KITTI masks;
   min_samples > 1 runs sklearn's DBSCAN.
4. Greedy merge in descending ``S_geo`` (Algorithm 1): a cluster joins when the refitted box's projection overlaps
   the 2D box better (``S_IoU`` rises) and the box stays within ``size_tolerance`` x the class prior
   (``thresh_dim = 1.2 x dim_prior``; the two horizontal sizes are compared longest-to-longest), and (our addition)
   when it comes within ``merge_gap`` metres of the merged points. Without that test almost any cluster in the
   frustum raises the IoU of a partial cluster's too-small box, so walls and neighbours behind the object get
   merged: on every dataset we measured (BENCHMARKS.md) the paper's unconstrained merge gave worse boxes than no
   merge at all. ``merge_gap = inf`` is the paper's rule; ``merge = False`` turns merging off.
Only the ``max_clusters`` best clusters are tried: the tail is single background points with no weight.
The best-scored cluster is not always the object: an occluder in front of it, the background behind a thin or
truncated object (a motorcycle at the image edge, whose box mask holds more wall than motorcycle), a parked car
behind a pedestrian. So the merge runs from each of the ``seed_attempts`` best clusters and the box the placement
(the selector) rates best wins (an extension of Algorithm 1; ``seed_attempts = 1`` is the paper's). ``stop_iou``
stops at the first seed whose box projects onto the 2D box at least that well instead (0.3 was this project's
earlier rule: on the synthetic novel classes it kept a background box for 15 of 19 motorcycles; BENCHMARKS.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Generator

import numpy as np

from hqov3d.config import Settings, setting
from hqov3d.geometry.camera import Camera
from hqov3d.localizer.dbscan import cluster_labels
from hqov3d.localizer.fit import fit_box


@dataclass
class LocalizerConfig(Settings):
    """Paper Appendix defaults: DBSCAN eps 0.50, min_samples 1; thresh_dim = 1.2 x the size prior."""

    dbscan_eps: float = setting(0.5, gt=0.0)
    dbscan_min_samples: int = setting(1, ge=1)
    size_tolerance: float = setting(1.2, gt=0.0)
    max_clusters: int = setting(50, ge=1)
    seed_attempts: int = setting(3, ge=1)
    stop_iou: float = setting(float("inf"), ge=0.0)  # stop at the first seed projecting this well (inf: try all)
    merge: bool = True  # False: keep the best cluster alone (the "without cluster merging" ablation)
    merge_gap: float = setting(1.0, ge=0.0)  # inf: the paper's unconstrained merge


@dataclass
class Localized:
    """The localizer's result for one detection.

    Attributes:
        points: (K, 3) points of the merged cluster.
        indices: (K,) their indices in the caller's point array (see ``cluster_candidates``).
        box: (7,) box fitted to them.
        s_geo: summed geometry confidence of the merged clusters.
        s_iou: IoU of the box's projection with the 2D box.
        candidates: points in the mask.
        clusters: DBSCAN clusters found; merged: clusters in the result.
    """

    points: np.ndarray
    indices: np.ndarray
    box: np.ndarray
    s_geo: float
    s_iou: float
    candidates: int
    clusters: int
    merged: int


def geometry_scores(uv: np.ndarray, ranges: np.ndarray, box2d: np.ndarray) -> np.ndarray:
    """Paper eq. 2 for (N, 2) pixels and (N,) ranges of the points in one 2D box; returns (N,) in [0, 1]."""
    cx, cy = (box2d[0] + box2d[2]) / 2, (box2d[1] + box2d[3]) / 2
    hw, hh = max((box2d[2] - box2d[0]) / 2, 1e-6), max((box2d[3] - box2d[1]) / 2, 1e-6)
    x = np.clip((uv[:, 0] - cx) / hw, -1, 1)
    y = np.clip((uv[:, 1] - cy) / hh, -1, 1)
    span = ranges.max() - ranges.min() if len(ranges) else 0.0
    r = (ranges - ranges.min()) / span if span > 1e-9 else np.zeros_like(ranges)
    raw = 1 - np.sqrt((x * x + y * y + r * r) / 3)
    lo, hi = raw.min(), raw.max()
    return (raw - lo) / (hi - lo) if hi - lo > 1e-9 else np.ones_like(raw)


def projected_iou(box: np.ndarray, camera: Camera, box2d: np.ndarray) -> float:
    """S_IoU: IoU of a 3D box's projection (visible part) with a 2D box."""
    return float(camera.projected_iou(box[None], box2d)[0])


def size_limit(prior: np.ndarray, tolerance: float) -> np.ndarray:
    """(3,) thresh_dim of Algorithm 1: ``tolerance`` x the (3,) prior, horizontal sizes longest first (a barrier's
    prior is wider than long), as :func:`fits_prior` compares them."""
    prior = np.asarray(prior, dtype=np.float64)
    return np.array([max(prior[0], prior[1]), min(prior[0], prior[1]), prior[2]]) * tolerance


def fits_prior(box: np.ndarray, limit: np.ndarray) -> bool:
    """Whether a (7,) box stays within ``limit`` (3,) = thresh_dim (horizontal sizes compared longest first)."""
    horiz = sorted(box[3:5], reverse=True)
    return horiz[0] <= limit[0] and horiz[1] <= limit[1] and box[5] <= limit[2]


@dataclass
class Clusters:
    """DBSCAN clusters of one detection's candidate points, best ``S_geo`` first.

    Attributes:
        points: (N, 3) candidate points; indices: (N,) their indices in the caller's array; labels: (N,) cluster
        of each; s_geo: (K,) cluster scores; order: cluster indices by descending ``S_geo`` (at most
        ``max_clusters``).
    """

    points: np.ndarray
    indices: np.ndarray
    labels: np.ndarray
    s_geo: np.ndarray
    order: np.ndarray

    def members(self, k: int) -> np.ndarray:
        """Indices (into ``points``) of cluster ``k``, ascending."""
        rows, start = self._grouped
        return rows[start[k]:start[k + 1]]

    def bounds(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(3,) lowest and highest coordinates of cluster ``k``'s points."""
        cache = self.__dict__.setdefault("_bounds", {})
        if k not in cache:
            pts = self.points[self.members(k)]
            cache[k] = pts.min(0), pts.max(0)
        return cache[k]

    @cached_property
    def _grouped(self) -> tuple[np.ndarray, np.ndarray]:
        """Point indices grouped by cluster (ascending within each, as ``flatnonzero(labels == k)``) and where each
        cluster's group starts."""
        rows = np.argsort(self.labels, kind="stable")
        start = np.zeros(len(self.s_geo) + 1, dtype=np.int64)
        np.cumsum(np.bincount(self.labels, minlength=len(self.s_geo)), out=start[1:])
        return rows, start


def cluster_candidates(points: np.ndarray, uv: np.ndarray, box2d: np.ndarray, cfg: LocalizerConfig,
                       indices: np.ndarray | None = None) -> Clusters | None:
    """Steps 2-3: geometry scores, DBSCAN and ``S_geo`` for (N, 3) points with pixels (N, 2) in one 2D box;
    ``indices`` (N,) says where the points sit in the caller's array (default 0..N-1)."""
    indices = np.arange(len(points)) if indices is None else np.asarray(indices)
    if len(points) == 0:
        return None
    s = geometry_scores(uv, np.linalg.norm(points, axis=1), box2d)
    labels = cluster_labels(points, cfg.dbscan_eps, cfg.dbscan_min_samples)
    keep = labels >= 0  # min_samples > 1 marks noise as -1
    if not keep.any():
        return None
    if not keep.all():
        points, s, labels, indices = points[keep], s[keep], labels[keep], indices[keep]
    s_geo = np.bincount(labels, weights=s, minlength=int(labels.max()) + 1) / max(float(s.sum()), 1e-12)
    return Clusters(points, indices, labels, s_geo, np.argsort(-s_geo, kind="stable")[: cfg.max_clusters])


#: Up to this many point pairs the merge-gap test takes every pair (exact by definition) instead of a k-d tree.
_ALL_PAIRS = 1 << 14


def _within_gap(pts: np.ndarray, merged: np.ndarray, lo: np.ndarray, hi: np.ndarray, pts_lo: np.ndarray,
                pts_hi: np.ndarray, gap: float) -> bool:
    """Whether the closest pair of ``pts`` (P, 3) and ``merged`` (M, 3) is at most ``gap`` apart, exactly as
    ``sqrt(min |p - m|^2) <= gap``. Bounding boxes farther apart than the gap (by a margin far above rounding) answer
    at once; a few pairs are all measured; otherwise a k-d tree of the larger set finds each point's nearest
    neighbour (dense merged sweeps hold
    thousands of points a cluster: all pairs cost P x M). Where the nearest distance lies within rounding of the gap,
    the squared distances are taken exactly, in row blocks, so the answer never depends on the tree's arithmetic."""
    box_gap = np.maximum(np.maximum(pts_lo - hi, lo - pts_hi), 0.0)
    slack = gap * 1e-9 + 1e-12
    if float(np.sqrt((box_gap * box_gap).sum())) > gap + slack:
        return False
    if len(pts) * len(merged) <= _ALL_PAIRS:  # few pairs: all of them cost less than building a tree
        return not np.sqrt(((pts[:, None, :] - merged[None, :, :]) ** 2).sum(-1).min()) > gap
    from scipy.spatial import cKDTree  # imported here: most frames never need it (its import is ~150 ms)

    small, large = (pts, merged) if len(pts) <= len(merged) else (merged, pts)
    nearest = float(cKDTree(large).query(small, k=1, distance_upper_bound=gap + 2 * slack)[0].min())
    if nearest < gap - slack:
        return True
    if not nearest <= gap + slack:  # inf: no neighbour within the gap and its rounding
        return False
    block = max(1, (1 << 18) // max(len(merged), 1))
    best = np.inf
    for i in range(0, len(pts), block):
        best = min(best, ((pts[i:i + block, None, :] - merged[None, :, :]) ** 2).sum(-1).min())
    return not np.sqrt(best) > gap


#: A merge in progress (:func:`merge_steps`): it yields each box whose projected IoU it needs, is sent that IoU, and
#: returns the merged cluster.
MergeSteps = Generator[np.ndarray, float, Localized]


def merge_clusters(clusters: Clusters, seed: int, box2d: np.ndarray, camera: Camera, prior: np.ndarray,
                   cfg: LocalizerConfig) -> Localized:
    """Algorithm 1 from the ``seed``-th best cluster: greedy merge in descending ``S_geo``."""
    return run_merges([merge_steps(clusters, seed, prior, cfg)], [(box2d, camera)])[0]


def run_merges(merges: list[MergeSteps], views: list[tuple[np.ndarray, Camera]]) -> list[Localized]:
    """Run merges side by side, ``views[i]`` the (2D box (4,), camera) of ``merges[i]``: each round, every camera
    projects the boxes its merges wait on in one call (each IoU is the same as its box's alone)."""
    done: list[Localized | None] = [None] * len(merges)
    waiting = {i: next(m) for i, m in enumerate(merges)}
    while waiting:
        by_camera: dict[int, list[int]] = {}
        for i in waiting:
            by_camera.setdefault(id(views[i][1]), []).append(i)
        answers: dict[int, float] = {}
        for members in by_camera.values():
            box2d = np.stack([np.asarray(views[i][0], dtype=np.float64).reshape(4) for i in members])
            iou = views[members[0]][1].projected_iou(np.stack([waiting[i] for i in members]), box2d)
            answers.update(zip(members, iou.tolist()))
        still = {}
        for i in waiting:
            try:
                still[i] = merges[i].send(answers[i])
            except StopIteration as stop:
                done[i] = stop.value
        waiting = still
    return done  # type: ignore[return-value]


def merge_steps(clusters: Clusters, seed: int, prior: np.ndarray, cfg: LocalizerConfig) -> MergeSteps:
    """:func:`merge_clusters` as a coroutine that asks for each projected IoU (see :data:`MergeSteps`)."""
    order = clusters.order
    first = order[seed]
    rows = clusters.members(first)
    merged = clusters.points[rows]
    box = fit_box(merged)
    s_iou = yield box
    geo, count = float(clusters.s_geo[first]), 1
    limit = size_limit(prior, cfg.size_tolerance)
    if cfg.merge:
        diagonal = float(np.hypot(limit[0], limit[1])) * 1.0001
        height = limit[2] * 1.0001
        lo, hi = clusters.bounds(first)
        gap_test = bool(np.isfinite(cfg.merge_gap))
        for k in order:
            if k == first:
                continue
            pts_lo, pts_hi = clusters.bounds(k)
            new_lo, new_hi = np.minimum(lo, pts_lo), np.maximum(hi, pts_hi)
            ext = new_hi - new_lo
            # A rectangle's diagonal bounds its extent along any axis: a cheap early no before refitting.
            if max(ext[0], ext[1]) > diagonal or ext[2] > height:
                continue
            new_rows = clusters.members(k)
            pts = clusters.points[new_rows]
            # Fragments of one object lie close together (the rings of a distant car, split by the beam spacing); a
            # wall or a car behind it does not, even when its points fall inside the same 2D box.
            if gap_test and not _within_gap(pts, merged, lo, hi, pts_lo, pts_hi, cfg.merge_gap):
                continue
            trial = np.concatenate([merged, pts])
            trial_box = fit_box(trial)
            if not fits_prior(trial_box, limit):
                continue
            trial_iou = yield trial_box
            if trial_iou > s_iou:
                merged, box, s_iou, lo, hi = trial, trial_box, trial_iou, new_lo, new_hi
                rows = np.concatenate([rows, new_rows])
                geo += float(clusters.s_geo[k])
                count += 1
    return Localized(merged, clusters.indices[rows], box, geo, s_iou, int(len(clusters.points)),
                     int(len(clusters.s_geo)), count)
