"""Pseudo-label quality, which a detector's mAP hides: how well each box sits on its object.

Per class, predictions and ground truth are matched one-to-one by maximum total BEV IoU (Hungarian); a pair counts
when its BEV IoU is above zero. Reported per class and over all classes: ground truth and prediction counts, mean
BEV and 3D IoU of matched pairs, the mean over ground truth of its matched BEV IoU (misses count 0), recall and
precision at BEV IoU 0.25 / 0.5 and 3D IoU 0.25 / 0.5, centre error (m, BEV), size error (mean |1 - predicted / true| of
l, w, h) and orientation error (radians, modulo pi: a box and its half-turn are the same solid, and no LiDAR box fitter
can tell front from back).
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from hqov3d.classes import resolve_classes
from hqov3d.data.dataset import Dataset
from hqov3d.data.records import read_record
from hqov3d.geometry.boxes import half_turn
from hqov3d.geometry.iou import bev_iou, iou_3d_paired

THRESHOLDS = (0.25, 0.5)
RANGE_BINS = (0, 10, 20, 30, 40, 50, np.inf)
POINT_BINS = (0, 1, 5, 20, 100, np.inf)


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
        self.per_gt: dict[str, list[np.ndarray]] = defaultdict(list)  # rows: range, points, matched BEV IoU
        self.frames: list[dict] = []

    def add(self, pred: np.ndarray, pred_names: list[str], gt: np.ndarray, gt_names: list[str],
            gt_points: np.ndarray | None = None, frame_id: str = "") -> None:
        """Add one frame: (P, 7) predictions and (G, 7) ground truth with class names (same vocabulary), and the
        ground truth's (G,) LiDAR point counts where known."""
        pred, gt = np.asarray(pred).reshape(-1, 7), np.asarray(gt).reshape(-1, 7)
        pred_names, gt_names = np.asarray(pred_names, dtype=object), np.asarray(gt_names, dtype=object)
        # a canonical order of the predictions, so no sum depends on how a file listed them
        order = sorted(range(len(pred)), key=lambda i: (str(pred_names[i]), *pred[i].round(6).tolist()))
        pred, pred_names = pred[order], pred_names[order]
        points = np.full(len(gt), -1.0) if gt_points is None else np.asarray(gt_points, dtype=np.float64)
        frame_ious, frame_missed = [], 0
        for cls in sorted(set(pred_names.tolist()) | set(gt_names.tolist())):  # not hash order: same sums every run
            p, g = pred[pred_names == cls], gt[gt_names == cls]
            self.n_pred[cls] += len(p)
            self.n_gt[cls] += len(g)
            pi, gi, bev = match_boxes(p, g)
            best = np.zeros(len(g))
            best[gi] = bev
            self.per_gt[cls].append(np.stack([np.hypot(g[:, 0], g[:, 1]), points[gt_names == cls], best], 1))
            frame_ious += bev.tolist()
            frame_missed += int(len(g) - len(pi))
            if len(pi) == 0:
                continue
            a, b = p[pi], g[gi]
            iou3 = iou_3d_paired(a, b)
            centre = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
            size = np.abs(1 - a[:, 3:6] / b[:, 3:6]).mean(axis=1)
            dyaw = np.abs(half_turn(a[:, 6] - b[:, 6]))
            rng = np.hypot(b[:, 0], b[:, 1])
            self.pairs[cls].append(np.stack([bev, iou3, centre, size, dyaw, rng], axis=1))
        self.frames.append({"frame_id": frame_id, "gt": int(len(gt)), "pred": int(len(pred)), "missed": frame_missed,
                            "mean_bev_iou": float(np.mean(frame_ious)) if frame_ious else 0.0})

    def _metrics(self, classes: list[str]) -> dict:
        n_gt = sum(self.n_gt[c] for c in classes)
        n_pred = sum(self.n_pred[c] for c in classes)
        rows = [r for c in classes for r in self.pairs.get(c, [])]
        m = np.concatenate(rows) if rows else np.zeros((0, 6))
        per_gt = [r for c in classes for r in self.per_gt.get(c, [])]
        best = np.concatenate(per_gt)[:, 2] if per_gt else np.zeros(0)
        out = {"gt": n_gt, "pred": n_pred, "matched": int(len(m)),
               "mean_gt_bev_iou": float(best.mean()) if len(best) else 0.0,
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

    def breakdown(self, classes: list[str]) -> dict:
        """Recall at BEV IoU 0.5, the mean over ground truth of its matched BEV IoU (misses 0) and the mean matched
        BEV IoU, by ground-truth range and by LiDAR point count."""
        rows = [r for c in classes for r in self.per_gt.get(c, [])]
        m = np.concatenate(rows) if rows else np.zeros((0, 3))
        out = {}
        for key, col, bins in (("by_range_m", 0, RANGE_BINS), ("by_points", 1, POINT_BINS)):
            out[key] = []
            for lo, hi in zip(bins[:-1], bins[1:]):
                sel = (m[:, col] >= lo) & (m[:, col] < hi)
                hit = m[sel, 2]
                out[key].append({"bin": f"{lo:g}-{hi:g}", "gt": int(sel.sum()),
                                 "recall_bev@0.5": float((hit >= 0.5).mean()) if len(hit) else None,
                                 "mean_gt_bev_iou": float(hit.mean()) if len(hit) else None,
                                 "mean_matched_bev_iou": float(hit[hit > 0].mean()) if (hit > 0).any() else None})
        return out

    def summary(self) -> dict:
        classes = sorted(set(self.n_gt) | set(self.n_pred))
        return {"classes": {c: self._metrics([c]) for c in classes}, "all": self._metrics(classes),
                "breakdown": self.breakdown(classes)}

    def summary_of(self, classes: list[str]) -> dict:
        """Metrics over a subset of classes (e.g. the novel ones)."""
        return {**self._metrics(list(classes)), "breakdown": self.breakdown(list(classes))}

    def matched_bev_ious(self, classes: list[str]) -> np.ndarray:
        rows = [r for c in classes for r in self.pairs.get(c, [])]
        return np.concatenate(rows)[:, 0] if rows else np.zeros(0)


def accumulate(records: dict, truth: dict) -> QualityAccumulator:
    """A :class:`QualityAccumulator` of frame records (frame id -> record) against ``truth`` (frame id -> (gt (G, 7),
    names, point counts)), frames in sorted order."""
    acc = QualityAccumulator()
    for fid in sorted(records):
        gt, names, num = truth[fid]
        acc.add(records[fid].boxes, list(records[fid].names), gt, names, num, fid)
    return acc


def evaluate_output(dataset: Dataset, out: str | Path, classes: tuple[str, ...], min_points: int = 1,
                    frame_ids: list[str] | None = None, camera_view: bool = True,
                    subsets: dict[str, tuple[str, ...]] | None = None) -> dict:
    """Match an output folder's proposals to the ground truth of ``classes`` (user names, resolved against the
    dataset's own as :func:`hqov3d.classes.resolve_classes` does).

    Ground truth with fewer than ``min_points`` LiDAR points is left out (no LiDAR method can place it and the
    nuScenes evaluation ignores it). Frames without a record count as frames without proposals.

    Returns:
        :meth:`QualityAccumulator.summary` plus ``frames`` and, for each of ``subsets`` (name -> some of
        ``classes``), ``subsets[name]``: :meth:`QualityAccumulator.summary_of` those classes.
    """
    from hqov3d.evaluation.groundtruth import frame_ground_truth

    cmap = resolve_classes(classes, dataset.vocabulary, f"{dataset.kind} data")
    acc = QualityAccumulator()
    ids = frame_ids if frame_ids is not None else dataset.frame_ids()
    for fid in ids:
        gt, names, num = frame_ground_truth(dataset, fid, cmap, min_points, camera_view)
        rec = read_record(out, fid)
        if rec is None:
            acc.add(np.zeros((0, 7)), [], gt, names, num, fid)
        else:
            acc.add(rec.boxes, list(rec.names), gt, names, num, fid)
    return {**acc.summary(), "frames": len(ids),
            "subsets": {name: acc.summary_of(list(c)) for name, c in (subsets or {}).items() if c}}
