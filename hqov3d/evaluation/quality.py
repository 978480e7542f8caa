"""Pseudo-label quality, which a detector's mAP hides: how well each box sits on its object.

Per class, predictions and ground truth are matched one-to-one by maximum total BEV IoU (Hungarian); a pair counts
when its BEV IoU is above zero. Reported per class and over all classes: ground truth and prediction counts, mean
BEV and 3D IoU of matched pairs, recall and precision at BEV IoU 0.25 / 0.5 and 3D IoU 0.25 / 0.5, centre error
(m, BEV), size error (mean |1 - predicted / true| of l, w, h) and orientation error (radians, modulo pi: a box
and its half-turn are the same solid, and no LiDAR box fitter can tell front from back).
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from hqov3d.geometry.iou import bev_iou, iou_3d_paired

THRESHOLDS = (0.25, 0.5)


def match_boxes(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-to-one matching of (P, 7) predictions to (G, 7) ground truth by maximum total BEV IoU.

    Returns:
        pred indices (M,), gt indices (M,) and their BEV IoUs (M,) for pairs with IoU > 0.
    """
    from scipy.optimize import linear_sum_assignment

    if len(pred) == 0 or len(gt) == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    iou = bev_iou(pred, gt)
    rows, cols = linear_sum_assignment(-iou)
    ok = iou[rows, cols] > 0
    return rows[ok], cols[ok], iou[rows, cols][ok]


class QualityAccumulator:
    """Collects matches frame by frame; ``summary()`` gives the metrics above."""

    def __init__(self) -> None:
        self.n_gt: dict[str, int] = defaultdict(int)
        self.n_pred: dict[str, int] = defaultdict(int)
        self.pairs: dict[str, list[np.ndarray]] = defaultdict(list)  # rows: bev, 3d, centre, size, yaw, range

    def add(self, pred: np.ndarray, pred_names: list[str], gt: np.ndarray, gt_names: list[str]) -> None:
        """Add one frame: (P, 7) predictions and (G, 7) ground truth with class names (same vocabulary)."""
        pred, gt = np.asarray(pred).reshape(-1, 7), np.asarray(gt).reshape(-1, 7)
        pred_names, gt_names = np.asarray(pred_names, dtype=object), np.asarray(gt_names, dtype=object)
        for cls in set(pred_names.tolist()) | set(gt_names.tolist()):
            p, g = pred[pred_names == cls], gt[gt_names == cls]
            self.n_pred[cls] += len(p)
            self.n_gt[cls] += len(g)
            pi, gi, bev = match_boxes(p, g)
            if len(pi) == 0:
                continue
            a, b = p[pi], g[gi]
            iou3 = iou_3d_paired(a, b)
            centre = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
            size = np.abs(1 - a[:, 3:6] / b[:, 3:6]).mean(axis=1)
            dyaw = np.abs((a[:, 6] - b[:, 6] + np.pi / 2) % np.pi - np.pi / 2)
            rng = np.hypot(b[:, 0], b[:, 1])
            self.pairs[cls].append(np.stack([bev, iou3, centre, size, dyaw, rng], axis=1))

    def _metrics(self, classes: list[str]) -> dict:
        n_gt = sum(self.n_gt[c] for c in classes)
        n_pred = sum(self.n_pred[c] for c in classes)
        rows = [r for c in classes for r in self.pairs.get(c, [])]
        m = np.concatenate(rows) if rows else np.zeros((0, 6))
        out = {"gt": n_gt, "pred": n_pred, "matched": int(len(m)),
               "mean_bev_iou": float(m[:, 0].mean()) if len(m) else 0.0,
               "mean_3d_iou": float(m[:, 1].mean()) if len(m) else 0.0,
               "centre_error_m": float(m[:, 2].mean()) if len(m) else None,
               "size_error": float(m[:, 3].mean()) if len(m) else None,
               "orientation_error_rad": float(m[:, 4].mean()) if len(m) else None}
        for t in THRESHOLDS:
            for col, tag in ((0, "bev"), (1, "3d")):
                hits = int((m[:, col] >= t).sum()) if len(m) else 0
                out[f"recall_{tag}@{t}"] = hits / n_gt if n_gt else 0.0
                out[f"precision_{tag}@{t}"] = hits / n_pred if n_pred else 0.0
        return out

    def summary(self) -> dict:
        classes = sorted(set(self.n_gt) | set(self.n_pred))
        return {"classes": {c: self._metrics([c]) for c in classes}, "all": self._metrics(classes)}
