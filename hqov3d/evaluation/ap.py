"""Average precision at a bird's-eye-view IoU (KITTI's criterion, where nuScenes' AP matches centre distances): per
class, predictions in descending score are matched greedily to the unmatched ground truth they overlap most, a match
counting when its BEV IoU reaches the threshold; AP is the area under the precision-recall curve, precision made
monotone (all-point interpolation). Equal scores are ordered by class and box, never by file order."""
from __future__ import annotations

import numpy as np

from hqov3d.geometry.iou import bev_iou


def _of_class(truth_frame, cls: str) -> np.ndarray:
    gt, names, _ = truth_frame
    return np.asarray(gt).reshape(-1, 7)[np.asarray(names, dtype=object) == cls] if len(names) else np.zeros((0, 7))


def _ap(tp: np.ndarray, n_gt: int) -> float:
    if n_gt == 0:
        return float("nan")
    if len(tp) == 0:
        return 0.0
    hits = np.cumsum(tp)
    recall = hits / n_gt
    precision = hits / np.arange(1, len(tp) + 1)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float((steps * precision).sum())


def bev_average_precision(records: dict, truth: dict, classes: list[str], iou: float = 0.5) -> dict[str, float]:
    """AP per class at BEV IoU ``iou``, and their mean (``mean``, over classes with ground truth).

    Args:
        records: frame id -> :class:`~hqov3d.data.records.FrameRecord` (its proposals' boxes, names and scores).
        truth: frame id -> ((G, 7) boxes, G names, (G,) point counts), as
            :func:`hqov3d.evaluation.groundtruth.frame_ground_truth` gives them.
    """
    out: dict[str, float] = {}
    for cls in classes:
        rows, n_gt = [], 0
        for fid in sorted(records):
            n_gt += len(_of_class(truth[fid], cls))
            for p in records[fid].proposals:
                if p.name == cls:
                    rows.append((-float(p.score), tuple(np.round(p.box, 6)), fid, p.box))
        rows.sort(key=lambda r: r[:2])
        used: dict[str, np.ndarray] = {}
        tp = np.zeros(len(rows))
        for k, (_, _, fid, box) in enumerate(rows):
            g = _of_class(truth[fid], cls)
            if not len(g):
                continue
            free = used.setdefault(fid, np.ones(len(g), bool))
            overlap = bev_iou(box[None], g)[0] * free
            j = int(np.argmax(overlap))
            if overlap[j] >= iou:
                tp[k], free[j] = 1.0, False
        out[cls] = _ap(tp, n_gt)
    scored = [v for v in out.values() if not np.isnan(v)]
    out["mean"] = float(np.mean(scored)) if scored else float("nan")
    return out
