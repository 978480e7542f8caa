"""Proposal confidence: how likely a proposal's box sits on its object, from the generator's own evidence.

With GT2D boxes every 2D score is 1, so a confidence made of the 2D score alone ties every box, and nuScenes AP
then depends on the order of the boxes in the file. ``calibrated`` (default) is a logistic estimate of
P(BEV IoU >= 0.5) from the selected box's evidence and the 2D score::

    p = sigmoid(w_iou * S_IoU + w_pts * S_pts + w_n * log(1 + points in the box) + b + w_2d * log(score_2d))

For GT2D (score 1) the last term is 0. ``w_2d`` (``two_d_weight``) says how much a real detector's score counts
against the LiDAR evidence (``python bench/real_detector.py`` measures AP at BEV IoU 0.5 across it on the shared KITTI
frames' FPN detections).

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

from hqov3d.config import Settings, setting
from hqov3d.data.evidence import Evidence
from hqov3d.errors import ConfigError

MODES = ("calibrated", "2d", "2d_x_total")


@dataclass
class ConfidenceConfig(Settings):
    """``mode``: ``calibrated``, ``2d`` or ``2d_x_total``; ``imcv`` / ``baseline`` / ``baseline_ray`` (for method
    ``baseline-ray``): (w_iou, w_pts, w_n, b) of each generator's logistic model; ``two_d_weight``: w_2d, the 2D
    score's (see the module docstring)."""

    mode: str = setting("calibrated", choices=MODES)
    two_d_weight: float = setting(1.0, ge=0.0)
    imcv: tuple[float, ...] = setting((2.51, 0.67, 1.03, -5.17), length=4)
    baseline: tuple[float, ...] = setting((4.04, 0.53, 0.34, -5.24), length=4)
    baseline_ray: tuple[float, ...] = setting((3.69, 2.16, 0.48, -6.06), length=4)

    def check(self) -> None:
        for name in ("imcv", "baseline", "baseline_ray"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ConfigError(f"{name} must be 4 finite numbers (w_iou, w_pts, w_n, b), got {getattr(self, name)}")

    def weights(self, method: str) -> tuple[float, ...]:
        """(w_iou, w_pts, w_n, b) of box generator ``method`` (``imcv``, ``baseline``, ``baseline-ray``)."""
        return {"imcv": self.imcv, "baseline": self.baseline, "baseline-ray": self.baseline_ray}[method]


def box_evidence_probability(s_iou: np.ndarray, s_pts: np.ndarray, points_in_box: np.ndarray,
                             weights: tuple[float, ...]) -> np.ndarray:
    """(N,) logistic P(BEV IoU >= 0.5) from (N,) projected IoUs, point coverages and LiDAR points in the boxes."""
    w_iou, w_pts, w_n, bias = weights
    z = w_iou * np.asarray(s_iou, float) + w_pts * np.asarray(s_pts, float) \
        + w_n * np.log1p(np.maximum(np.asarray(points_in_box, float), 0)) + bias
    return 1.0 / (1.0 + np.exp(-z))


def proposal_confidence(score_2d: float, evidence: Evidence, method: str, cfg: ConfidenceConfig) -> float:
    """The confidence of one proposal from its 2D score and its generator's evidence (``s_iou``, ``s_pts``,
    ``s_total``, ``points_in_box``).

    Raises:
        ValueError: evidence without the projected IoU or the points in the box, which every generator measures.
    """
    if cfg.mode == "2d":
        return float(score_2d)
    if evidence.s_iou is None or evidence.points_in_box is None:
        raise ValueError(f"a confidence needs the box's projected IoU and its points, got {evidence}")
    # the localizer's own box (the "without selector" ablation) has no coverage score: it counts as none
    s_pts = 0.0 if evidence.s_pts is None else evidence.s_pts
    if cfg.mode == "2d_x_total":
        return float(score_2d) * float(evidence.s_iou if evidence.s_total is None else evidence.s_total)
    w_iou, w_pts, w_n, bias = cfg.weights(method)
    bias += cfg.two_d_weight * float(np.log(max(float(score_2d), 1e-12)))
    return float(box_evidence_probability(evidence.s_iou, s_pts, evidence.points_in_box, (w_iou, w_pts, w_n, bias)))
