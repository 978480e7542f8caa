"""Proposal confidence: how likely a proposal's box sits on its object, from the generator's own evidence.

With GT2D boxes every 2D score is 1, so a confidence made of the 2D score alone ties every box, and nuScenes AP
then depends on the order of the boxes in the file. ``calibrated`` (default) multiplies the 2D score by a logistic
estimate of P(BEV IoU >= 0.5) from the selected box's evidence::

    p = sigmoid(w_iou * S_IoU + w_pts * S_pts + w_n * log(1 + points in the box) + b)

The weights were fitted per method by ``python bench/confidence.py`` (scikit-learn's LogisticRegression) on the
base-class proposals of the real sets in ../shared only (KITTI Car / Pedestrian / Cyclist, Argoverse VEHICLE /
PEDESTRIAN / BICYCLIST, nuScenes base classes); BENCHMARKS.md has the Spearman correlation with the true BEV IoU on
the novel classes and per data set held out. ``2d`` keeps the 2D score alone; ``2d_x_total`` multiplies it by
S_total. Ties left after rounding are broken by the evaluation's stable key, never by file order.

``imcv`` and ``baseline`` (the official Find n') were refitted on 2026-12-15 for this version's generators (every
seed, the continuous fit; the official Find n', whose S_pts is the box's points over the best candidate's count);
``baseline_ray`` keeps the weights fitted on that variant before.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MODES = ("calibrated", "2d", "2d_x_total")


@dataclass
class ConfidenceConfig:
    """``mode``: ``calibrated``, ``2d`` or ``2d_x_total``; ``imcv`` / ``baseline`` / ``baseline_ray`` (for method
    ``baseline-ray``): (w_iou, w_pts, w_n, b) of each generator's logistic model (see the module docstring)."""

    mode: str = "calibrated"
    imcv: tuple[float, ...] = (2.51, 0.67, 1.03, -5.17)
    baseline: tuple[float, ...] = (4.04, 0.53, 0.34, -5.24)
    baseline_ray: tuple[float, ...] = (3.69, 2.16, 0.48, -6.06)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"confidence.mode must be one of {MODES}, got {self.mode!r}")
        for name in ("imcv", "baseline", "baseline_ray"):
            weights = tuple(float(v) for v in getattr(self, name))
            if len(weights) != 4 or not np.all(np.isfinite(weights)):
                raise ValueError(f"confidence.{name} must be 4 finite numbers (w_iou, w_pts, w_n, b), got {weights}")
            setattr(self, name, weights)


def box_evidence_probability(s_iou: np.ndarray, s_pts: np.ndarray, points_in_box: np.ndarray,
                             weights: tuple[float, ...]) -> np.ndarray:
    """(N,) logistic P(BEV IoU >= 0.5) from (N,) projected IoUs, point coverages and LiDAR points in the boxes."""
    w_iou, w_pts, w_n, bias = weights
    z = w_iou * np.asarray(s_iou, float) + w_pts * np.asarray(s_pts, float) \
        + w_n * np.log1p(np.maximum(np.asarray(points_in_box, float), 0)) + bias
    return 1.0 / (1.0 + np.exp(-z))


def proposal_confidence(score_2d: float, provenance: dict, method: str, cfg: ConfidenceConfig) -> float:
    """The confidence of one proposal from its 2D score and provenance (``s_iou``, ``s_pts``, ``s_total``,
    ``points_in_box``)."""
    if cfg.mode == "2d":
        return float(score_2d)
    if cfg.mode == "2d_x_total":
        return float(score_2d) * float(provenance.get("s_total", provenance.get("s_iou", 0.0)))
    p = box_evidence_probability(provenance.get("s_iou", 0.0), provenance.get("s_pts", 0.0),
                                 provenance.get("points_in_box", 0), getattr(cfg, method.replace("-", "_")))
    return float(score_2d) * float(p)
