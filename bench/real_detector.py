"""A real 2D detector's boxes instead of GT2D: the shared KITTI frames with the FPN detections Frustum PointNets
published for them (loose boxes, misses, false positives, scores 0.01-1), IMCV and the official Find n' side by side.

    .venv/bin/python bench/real_detector.py [--shared ../shared] [--json bench/results/real_detector.json]

Rows: each method with its calibrated confidence (``confidence.mode = calibrated``: the generator's evidence and the
2D score, :mod:`hqov3d.selector.confidence`) and with the 2D score alone (``2d``), at the seeker's score thresholds
0 / 0.1 / 0.3 / 0.5, and with the 2D score's weight in the calibrated confidence (``confidence.two_d_weight``, 1 by
default) from 0 to 8. Columns: AP at BEV IoU 0.5 per class and their mean (``hqov3d.evaluation.ap``; KITTI's
criterion), mean BEV IoU per ground-truth box (misses 0), proposals. Ground truth: KITTI's labels with >= 1 LiDAR
point (Car, Pedestrian, Cyclist). Also the weight of the 2D score in the confidence refitted on these proposals
(logistic regression of BEV IoU >= 0.5 on the log 2D score, the GT2D-fitted evidence terms as they are).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from hqov3d.classes import resolve_classes
from hqov3d.config import build, parse_overrides
from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.evaluation.ap import bev_average_precision
from hqov3d.evaluation.groundtruth import frame_ground_truth
from hqov3d.evaluation.quality import accumulate
from hqov3d.evaluation.tables import fmt
from hqov3d.geometry.iou import bev_iou
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.selector.confidence import box_evidence_probability

CLASSES = ("Car", "Pedestrian", "Cyclist")
THRESHOLDS = (0.0, 0.1, 0.3, 0.5)


def _score(folder: Path, dataset, truth) -> dict:
    records = read_records(folder)
    ap = bev_average_precision(records, truth, list(CLASSES))
    q = accumulate(records, truth).summary_of(list(CLASSES))
    return {"ap_bev@0.5": ap, "mean_gt_bev_iou": q["mean_gt_bev_iou"], "proposals": q["pred"], "gt": q["gt"]}


def refit_2d_weight(records: dict, truth: dict, weights: tuple[float, ...]) -> dict:
    """The 2D score's weight w_2d in ``sigmoid(z + w_2d * log s_2d)`` fitted by maximum likelihood on these
    proposals (z: the evidence terms with the shipped weights), with the label BEV IoU >= 0.5."""
    from scipy.optimize import minimize_scalar

    z, log_s, y = [], [], []
    for fid, rec in records.items():
        gt, names, _ = truth[fid]
        for p in rec.proposals:
            g = np.asarray(gt).reshape(-1, 7)[np.asarray(names, dtype=object) == p.name] if len(names) else []
            iou = float(bev_iou(p.box[None], g).max()) if len(g) else 0.0
            ev = p.evidence
            pr = box_evidence_probability(ev.s_iou, ev.s_pts or 0.0, ev.points_in_box, weights)
            z.append(float(np.log(pr / (1 - pr))))
            log_s.append(float(np.log(max(p.view.score_2d, 1e-6))))
            y.append(iou >= 0.5)
    z, log_s, y = np.array(z), np.array(log_s), np.array(y, dtype=float)

    def loss(w: float) -> float:
        t = z + w * log_s
        return float(np.sum(np.logaddexp(0, t) - y * t))

    res = minimize_scalar(loss, bounds=(0.0, 10.0), method="bounded")
    return {"w_2d": float(res.x), "proposals": int(len(y)), "positives": int(y.sum())}


def run_real_detector(shared: Path, work: Path) -> dict:
    root = shared / "data" / "kitti" / "training"
    detections = shared / "data" / "detections" / "kitti_object_fpn2d.jsonl"
    spec = DatasetSpec(str(root))
    dataset = spec.open()
    cmap = resolve_classes(CLASSES, dataset.vocabulary)
    truth = {f: frame_ground_truth(dataset, f, cmap, 1) for f in dataset.frame_ids()}
    out: dict = {"frames": len(dataset.frame_ids()), "rows": {}}
    for method in ("imcv", "baseline"):
        for mode in ("calibrated", "2d"):
            for thr in THRESHOLDS:
                folder = work / f"{method}-{mode}-{thr}"
                cfg = build(ProposeConfig, {"classes": list(CLASSES), **parse_overrides([
                    f"method={method}", "seeker.seeker=file", f"seeker.detections={json.dumps(str(detections))}",
                    f"seeker.score_threshold={thr}", f"confidence.mode={mode}"])})
                run_propose(spec, cfg, folder, progress=False)
                out["rows"][f"{method}, {mode}, threshold {thr}"] = _score(folder, dataset, truth)
        for w_2d in (0.0, 0.5, 2.0, 4.0, 8.0):  # the 2D score's weight in the calibrated confidence (default 1)
            folder = work / f"{method}-w{w_2d}"
            cfg = build(ProposeConfig, {"classes": list(CLASSES), **parse_overrides([
                f"method={method}", "seeker.seeker=file", f"seeker.detections={json.dumps(str(detections))}",
                "seeker.score_threshold=0.0", f"confidence.two_d_weight={w_2d}"])})
            run_propose(spec, cfg, folder, progress=False)
            out["rows"][f"{method}, calibrated with w_2d {w_2d}, threshold 0.0"] = _score(folder, dataset, truth)
        calibrated = read_records(work / f"{method}-calibrated-0.0")
        out[f"refit_{method}"] = refit_2d_weight(calibrated, truth, ProposeConfig().confidence.weights(method))
    return out


def render_real_detector(res: dict) -> list[str]:
    lines = ["## A real 2D detector's boxes (KITTI, FPN detections)", "",
             f"The {res['frames']} shared KITTI frames with the detections Frustum PointNets' 2D detector made for "
             "them (`--seeker file`); AP at BEV IoU 0.5 (KITTI's criterion) per class and mean, mean BEV IoU per "
             "ground-truth box (misses 0). `calibrated`: the default confidence; `2d`: the 2D score alone. "
             "`python bench/real_detector.py`.", "",
             "| method, confidence, score threshold | " + " | ".join(CLASSES) + " | mean AP | BEV IoU/GT | proposals |",
             "| --- " * (len(CLASSES) + 4) + "|"]
    for row, r in res["rows"].items():
        ap = r["ap_bev@0.5"]
        lines.append(f"| {row} | " + " | ".join(fmt(ap.get(c)) for c in CLASSES)
                     + f" | {fmt(ap['mean'])} | {fmt(r['mean_gt_bev_iou'])} | {r['proposals']} |")
    for method in ("imcv", "baseline"):
        fit = res.get(f"refit_{method}")
        if fit:
            lines.append(f"\nRefitted 2D-score weight ({method}): w_2d = {fit['w_2d']:.2f} on {fit['proposals']} "
                         f"proposals ({fit['positives']} with BEV IoU >= 0.5).")
    return lines + [""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--json", type=Path, default=Path("bench/results/real_detector.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        res = run_real_detector(args.shared, Path(tmp))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    print("\n".join(render_real_detector(res)))


if __name__ == "__main__":
    main()
