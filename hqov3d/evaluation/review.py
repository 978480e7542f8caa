"""``hqov3d evaluate --decisions FILE``: pseudo-label quality before and after a reviewer's decisions
(:mod:`hqov3d.review.decisions`: rejected boxes and tracks dropped, class, yaw, box and size edits applied).

Both sides are scored the same way, on the same ground truth: the quality metrics of
:mod:`hqov3d.evaluation.quality` and the devkit's AP on the loader's ground truth (``accumulate`` / ``calc_ap``; the
run's results JSON does not hold the edits, so DetectionEval cannot score the reviewed side, and the unreviewed side
is scored by the same path for a fair comparison: its mAP can differ slightly from the report's DetectionEval one).
"""
from __future__ import annotations

from hqov3d.data.records import FrameRecord
from hqov3d.evaluation.nuscenes_metrics import detection_metrics, summarise
from hqov3d.evaluation.quality import accumulate
from hqov3d.evaluation.tables import fmt
from hqov3d.review.decisions import Decisions, apply_decisions

COLUMNS = (("mAP", "mAP"), ("NDS", "NDS"), ("mean_bev_iou", "mean BEV IoU"), ("recall_bev@0.5", "R BEV@0.5"),
           ("recall_3d@0.5", "R 3D@0.5"), ("precision_bev@0.5", "P BEV@0.5"), ("pred", "pred"), ("gt", "GT"))


def _side(dataset, records: dict[str, FrameRecord], cmap, subsets: dict[str, list[str]], truth: dict, split,
          min_points: int) -> dict:
    acc = accumulate(records, truth)
    det, _, _ = detection_metrics(dataset, records, cmap, None, split, min_points, truth, use_devkit=False)
    out = {}
    for name, classes in subsets.items():
        if not classes:
            continue
        s = summarise(det["classes"], classes, det["mean_ap_weight"], det["geometric_only"])
        q = acc.summary_of(classes)
        out[name] = {"mAP": s["mAP"], "NDS": s["NDS"], **{k: q.get(k) for k, _ in COLUMNS[2:]}}
    return {"subsets": out, "evaluator": det["evaluator"]}


def review_comparison(dataset, records: dict[str, FrameRecord], decisions: Decisions, cmap,
                      subsets: dict[str, list[str]], truth: dict, split: str | None, min_points: int) -> dict:
    """``{"decisions", "counts", "evaluator", "before": {subset: metrics}, "after": {...}}`` for ``records`` (frame
    id -> record, the run's ok frames) before and after ``decisions``; ``truth``: frame id -> its ground truth."""
    after = {fid: apply_decisions(rec, decisions)[0] for fid, rec in records.items()}
    before_side = _side(dataset, records, cmap, subsets, truth, split, min_points)
    after_side = _side(dataset, after, cmap, subsets, truth, split, min_points)
    return {"decisions": decisions.source, "counts": decisions.counts(), "evaluator": before_side["evaluator"],
            "before": before_side["subsets"], "after": after_side["subsets"]}


def review_table(review: dict) -> list[str]:
    """Markdown lines: one row per subset and side."""
    lines = ["| subset | " + " | ".join(title for _, title in COLUMNS) + " |", "| --- " * (len(COLUMNS) + 1) + "|"]
    for name in review["before"]:
        for side in ("before", "after"):
            m = review[side][name]
            lines.append(f"| {name} ({side} review) | " + " | ".join(fmt(m.get(k)) for k, _ in COLUMNS) + " |")
    return lines


def review_markdown(review: dict) -> list[str]:
    """The report's "Before and after review" section."""
    c = review["counts"]
    return ["", "## Before and after review", "",
            f"Decisions `{review['decisions']}`: {c['reviewed']} proposals reviewed, {c['rejected']} rejected, "
            f"{c['accepted']} accepted ({c['class_changed']} with another class, {c['yaw_changed']} turned, "
            f"{c['box_edited']} boxes edited by hand); {c['tracks']} tracks decided as a whole ({c['tracks_rejected']} "
            f"rejected, {c['tracks_resized']} given one size). Both sides scored by {review['evaluator']} on the same "
            "ground truth.", "", *review_table(review)]
