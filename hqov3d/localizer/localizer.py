"""Object Localizer: from the LiDAR points inside one 2D mask to a merged cluster and its box (paper, Algorithm 1).

1. Candidate points: non-ground points projecting into the mask (the caller removes ground, see ``ground.py``).
2. Geometry score per point (paper eq. 2): ``Normalized(1 - sqrt((x'^2 + y'^2 + r'^2) / 3))`` with ``x', y'`` the
   offsets from the 2D box centre divided by its half width / height and ``r'`` the LiDAR range min-max normalised
   over the candidates; ``Normalized`` rescales to [0, 1].
3. DBSCAN (eps 0.5 m, min_samples 1) on the candidates' xyz; cluster score ``S_geo`` = share of the total geometry
   score (eq. 3).
4. Greedy merge in descending ``S_geo`` (Algorithm 1): a cluster joins when the refitted box's projection overlaps
   the 2D box better (``S_IoU`` rises) and the box stays within ``size_tolerance`` x the class prior
   (``thresh_dim = 1.2 x dim_prior``; the two horizontal sizes are compared longest-to-longest), and (our addition)
   when it comes within ``merge_gap`` metres of the merged points. Without that test almost any cluster in the
   frustum raises the IoU of a partial cluster's too-small box, so walls and neighbours behind the object get
   merged: on every dataset we measured (BENCHMARKS.md) the paper's unconstrained merge gave worse boxes than no
   merge at all. ``merge_gap = inf`` is the paper's rule; ``merge = False`` turns merging off.
Only the ``max_clusters`` best clusters are tried: the tail is single background points with no weight.
The best-scored cluster is sometimes an occluder in front of the object; when the selected box then projects
badly onto the 2D box (below the selector's ``min_iou``), the merge restarts from the next cluster, up to
``seed_attempts`` seeds (an extension of Algorithm 1; ``seed_attempts = 1`` is the paper's).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import sklearn
from sklearn.cluster import DBSCAN

from hqov3d.geometry.camera import Camera
from hqov3d.localizer.fit import fit_box


@dataclass
class LocalizerConfig:
    """Paper Appendix defaults: DBSCAN eps 0.50, min_samples 1; thresh_dim = 1.2 x the size prior."""

    dbscan_eps: float = 0.5
    dbscan_min_samples: int = 1
    size_tolerance: float = 1.2
    max_clusters: int = 50
    seed_attempts: int = 3
    merge: bool = True
    merge_gap: float = 1.0  # False: keep the best cluster alone (the "without cluster merging" ablation)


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
        """Indices (into ``points``) of cluster ``k``."""
        return np.flatnonzero(self.labels == k)


def cluster_candidates(points: np.ndarray, uv: np.ndarray, box2d: np.ndarray, cfg: LocalizerConfig,
                       indices: np.ndarray | None = None) -> Clusters | None:
    """Steps 2-3: geometry scores, DBSCAN and ``S_geo`` for (N, 3) points with pixels (N, 2) in one 2D box;
    ``indices`` (N,) says where the points sit in the caller's array (default 0..N-1)."""
    indices = np.arange(len(points)) if indices is None else np.asarray(indices)
    if len(points) == 0:
        return None
    s = geometry_scores(uv, np.linalg.norm(points, axis=1), box2d)
    # Inputs are finite and parameters fixed: skip sklearn's per-call validation (most of its cost on the small
    # point sets of one mask), and use brute-force neighbours where that is cheaper than building a tree.
    with sklearn.config_context(skip_parameter_validation=True, assume_finite=True):
        labels = DBSCAN(eps=cfg.dbscan_eps, min_samples=cfg.dbscan_min_samples,
                        algorithm="brute" if len(points) <= 400 else "kd_tree").fit_predict(points)
    keep = labels >= 0  # min_samples > 1 marks noise as -1
    if not keep.any():
        return None
    points, s, labels, indices = points[keep], s[keep], labels[keep], indices[keep]
    s_geo = np.bincount(labels, weights=s, minlength=int(labels.max()) + 1) / max(float(s.sum()), 1e-12)
    return Clusters(points, indices, labels, s_geo, np.argsort(-s_geo, kind="stable")[: cfg.max_clusters])


def merge_clusters(clusters: Clusters, seed: int, box2d: np.ndarray, camera: Camera, prior: np.ndarray,
                   cfg: LocalizerConfig) -> Localized:
    """Algorithm 1 from the ``seed``-th best cluster: greedy merge in descending ``S_geo``."""
    order = clusters.order
    first = order[seed]
    rows = clusters.members(first)
    merged = clusters.points[rows]
    box = fit_box(merged)
    s_iou = projected_iou(box, camera, box2d)
    geo, count = float(clusters.s_geo[first]), 1
    limit = size_limit(prior, cfg.size_tolerance)
    if cfg.merge:
        diagonal = float(np.hypot(limit[0], limit[1])) * 1.0001
        lo, hi = merged.min(0), merged.max(0)
        for k in order:
            if k == first:
                continue
            new_rows = clusters.members(k)
            pts = clusters.points[new_rows]
            new_lo, new_hi = np.minimum(lo, pts.min(0)), np.maximum(hi, pts.max(0))
            ext = new_hi - new_lo
            # A rectangle's diagonal bounds its extent along any axis: a cheap early no before refitting.
            if max(ext[0], ext[1]) > diagonal or ext[2] > limit[2] * 1.0001:
                continue
            if np.isfinite(cfg.merge_gap):
                # Fragments of one object lie close together (the rings of a distant car, split by the beam
                # spacing); a wall or a car behind it does not, even when its points fall inside the same 2D box.
                gap = np.sqrt(((pts[:, None, :] - merged[None, :, :]) ** 2).sum(-1).min())
                if gap > cfg.merge_gap:
                    continue
            trial = np.concatenate([merged, pts])
            trial_box = fit_box(trial)
            if not fits_prior(trial_box, limit):
                continue
            trial_iou = projected_iou(trial_box, camera, box2d)
            if trial_iou > s_iou:
                merged, box, s_iou, lo, hi = trial, trial_box, trial_iou, new_lo, new_hi
                rows = np.concatenate([rows, new_rows])
                geo += float(clusters.s_geo[k])
                count += 1
    return Localized(merged, clusters.indices[rows], box, geo, s_iou, int(len(clusters.points)),
                     int(len(clusters.s_geo)), count)


#: How a localized cluster becomes a box: (box (7,), rank, S_IoU, details for the provenance). The pipeline passes
#: the Proposal Selector; without one the fitted box stands (the "without selector" ablation).
Placement = Callable[[Localized], tuple[np.ndarray, float, float, dict]]


def fitted_placement(loc: Localized) -> tuple[np.ndarray, float, float, dict]:
    """The localizer's own fitted box, ranked by its projected IoU."""
    return loc.box, loc.s_iou, loc.s_iou, {"s_iou": loc.s_iou}


@dataclass
class Localization:
    """The best merge of :func:`localize`: the merged cluster, the box ``place`` made of it and from which seed."""

    localized: Localized
    box: np.ndarray
    rank: float
    s_iou: float
    details: dict
    seed: int


def localize(points: np.ndarray, uv: np.ndarray, box2d: np.ndarray, camera: Camera, prior: np.ndarray,
             cfg: LocalizerConfig, place: Placement = fitted_placement, min_iou: float = 0.0,
             indices: np.ndarray | None = None) -> Localization | None:
    """Localize one detection (steps 2-4 of the module docstring), restarting the merge from the next-best cluster
    while the placed box projects onto the 2D box with IoU below ``min_iou`` (up to ``cfg.seed_attempts`` seeds);
    the best-ranked attempt wins.

    Args:
        points: (N, 3) non-ground LiDAR points projecting into the detection's mask.
        uv: (N, 2) their pixels.
        box2d: (4,) the 2D box.
        camera: the detection's camera.
        prior: (3,) class size prior (l, w, h).
        cfg: settings.
        place: turns a merged cluster into a box (see :data:`Placement`).
        min_iou: an attempt placing its box at least this well ends the restarts.
        indices: (N,) the points' indices in the caller's array (default ``arange(N)``).

    Returns:
        the best attempt, or None when there are no points.
    """
    clusters = cluster_candidates(points, uv, box2d, cfg, indices=indices)
    if clusters is None:
        return None
    best = None
    for seed in range(min(cfg.seed_attempts, len(clusters.order))):
        loc = merge_clusters(clusters, seed, box2d, camera, prior, cfg)
        box, rank, s_iou, details = place(loc)
        if best is None or rank > best.rank:
            best = Localization(loc, box, rank, s_iou, details, seed)
        if s_iou >= min_iou:
            break
    return best
