"""The merge from each of the best few seed clusters, and the placed box that wins (see
:mod:`hqov3d.localizer.localizer`'s docstring). :func:`localize` places each seed's merge as it goes (so ``stop_iou``
can stop early); :func:`seed_merge_steps` + :func:`best_placement` split the same work in two, so a caller can
merge (:func:`hqov3d.localizer.localizer.run_merges`) and place (:func:`hqov3d.selector.select_many`) every seed of
every detection of a frame in one batch and get the same box."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from hqov3d.data.evidence import Evidence
from hqov3d.geometry.camera import Camera
from hqov3d.localizer.localizer import (
    Localized,
    LocalizerConfig,
    MergeSteps,
    cluster_candidates,
    merge_clusters,
    merge_steps,
)

#: How a localized cluster becomes a box: (box (7,), rank, S_IoU, its evidence). The pipeline passes the Proposal
#: Selector; without one the fitted box stands (the "without selector" ablation).
Placement = Callable[[Localized], tuple[np.ndarray, float, float, Evidence]]


def fitted_placement(loc: Localized) -> tuple[np.ndarray, float, float, Evidence]:
    """The localizer's own fitted box, ranked by its projected IoU."""
    return loc.box, loc.s_iou, loc.s_iou, Evidence(s_iou=loc.s_iou)


@dataclass
class Localization:
    """The best merge of :func:`localize`: the merged cluster, the box ``place`` made of it (its rank, projected IoU
    and evidence) and from which seed."""

    localized: Localized
    box: np.ndarray
    rank: float
    s_iou: float
    evidence: Evidence
    seed: int


def localize(points: np.ndarray, uv: np.ndarray, box2d: np.ndarray, camera: Camera, prior: np.ndarray,
             cfg: LocalizerConfig, place: Placement = fitted_placement,
             indices: np.ndarray | None = None) -> Localization | None:
    """Localize one detection (steps 2-4 of :mod:`hqov3d.localizer.localizer`): the merge from each of the
    ``cfg.seed_attempts`` best clusters (or until one projects with IoU >= ``cfg.stop_iou``); the best-ranked attempt
    wins, ties to the earlier seed.

    Args:
        points: (N, 3) non-ground LiDAR points projecting into the detection's mask.
        uv: (N, 2) their pixels.
        box2d: (4,) the 2D box.
        camera: the detection's camera.
        prior: (3,) class size prior (l, w, h).
        cfg: settings.
        place: turns a merged cluster into a box (see :data:`Placement`).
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
        box, rank, s_iou, evidence = place(loc)
        if best is None or rank > best.rank:
            best = Localization(loc, box, rank, s_iou, evidence, seed)
        if s_iou >= cfg.stop_iou:
            break
    return best


def seed_merge_steps(points: np.ndarray, uv: np.ndarray, box2d: np.ndarray, prior: np.ndarray, cfg: LocalizerConfig,
                     indices: np.ndarray | None = None) -> list[MergeSteps]:
    """The merge from each of the ``cfg.seed_attempts`` best clusters, seed order (arguments as :func:`localize`),
    not yet run: one :func:`hqov3d.localizer.localizer.merge_steps` per seed, for
    :func:`hqov3d.localizer.localizer.run_merges` to run with other detections' (one IoU call per camera a round);
    empty when there are no points. Only for ``stop_iou = inf``: a finite one stops on a placement, so
    :func:`localize` must place as it goes."""
    if np.isfinite(cfg.stop_iou):
        raise ValueError(f"seed_merge_steps places no seed, so it cannot stop at stop_iou = {cfg.stop_iou}: "
                         "use localize")
    clusters = cluster_candidates(points, uv, box2d, cfg, indices=indices)
    if clusters is None:
        return []
    return [merge_steps(clusters, seed, prior, cfg) for seed in range(min(cfg.seed_attempts, len(clusters.order)))]


def best_placement(merges: list[Localized], placements: list[tuple[np.ndarray, float, float, Evidence]]
                   ) -> Localization | None:
    """:func:`localize`'s choice among the merges of :func:`seed_merge_steps` with their placements (same order): the
    best-ranked, ties to the earlier seed; None without merges."""
    best = None
    for seed, (loc, (box, rank, s_iou, evidence)) in enumerate(zip(merges, placements)):
        if best is None or rank > best.rank:
            best = Localization(loc, box, rank, s_iou, evidence, seed)
    return best
