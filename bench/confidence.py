"""Fit and check the proposal confidence (``hqov3d.selector.confidence``) on the real sets, GT2D boxes.

    .venv/bin/python bench/confidence.py [--shared ../shared] [--out bench/results/confidence.json]

For every proposal of both generators on every real set (``bench/real_data.py``'s runs) the evidence (S_IoU, S_pts,
LiDAR points in the box) and the true BEV IoU with its class's best ground-truth box. The logistic weights are
fitted on the base-class proposals only (target: BEV IoU >= 0.5); the table gives Spearman's rho between the
confidence and the true IoU per novel class, and per data set with the weights fitted on the other sets' base
classes (leave one set out). The fitted weights are what ``ConfidenceConfig`` ships.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np
from real_data import METHODS, REAL_SETS, run_real  # bench/ is on the path when this file runs as a script

from hqov3d.classes import resolve_classes
from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_record
from hqov3d.evaluation.groundtruth import frame_ground_truth
from hqov3d.evaluation.tables import fmt
from hqov3d.geometry.iou import bev_iou
from hqov3d.selector.confidence import ConfidenceConfig, box_evidence_probability


def proposal_rows(shared: Path, work: Path) -> list[dict]:
    """Evidence and true BEV IoU of every proposal in ``run_real``'s folders under ``work``."""
    rows = []
    for name, rel, classes, novel in REAL_SETS:
        if not (shared / "data" / rel).exists():
            continue
        ds = DatasetSpec(str(shared / "data" / rel)).open()
        cmap = resolve_classes(classes, ds.vocabulary)
        for method in METHODS:
            folder = work / f"{rel.replace('/', '_')}-{method}"
            for fid in ds.frame_ids():
                gt, names, _ = frame_ground_truth(ds, fid, cmap, 0, camera_view=False)
                names = np.array(names, dtype=object)
                rec = read_record(folder, fid)
                for p in rec.proposals if rec is not None else []:
                    g = gt[names == p.name]
                    ev = p.evidence
                    rows.append({"set": name, "method": method, "cls": p.name, "novel": p.name in novel,
                                 "iou": float(bev_iou(p.box[None], g).max()) if len(g) else 0.0,
                                 "s_iou": ev.s_iou, "s_pts": ev.s_pts or 0.0,
                                 "points_in_box": ev.points_in_box, "score": p.score})
    return rows


def _features(rows: list[dict]) -> np.ndarray:
    return np.array([[r["s_iou"], r["s_pts"], np.log1p(r["points_in_box"])] for r in rows]).reshape(-1, 3)


def fit(rows: list[dict]) -> tuple[float, ...]:
    """(w_iou, w_pts, w_n, b) of a logistic model of BEV IoU >= 0.5 on these proposals."""
    from sklearn.linear_model import LogisticRegression

    model = LogisticRegression().fit(_features(rows), [r["iou"] >= 0.5 for r in rows])
    return tuple(round(float(v), 2) for v in model.coef_[0]) + (round(float(model.intercept_[0]), 2),)


def _rho(x, y) -> float | None:
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 4 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(spearmanr(x, y).correlation)


def analyse(rows: list[dict]) -> dict:
    out: dict = {"shipped": {m: list(getattr(ConfidenceConfig(), m)) for m in METHODS}}
    sets = sorted({r["set"] for r in rows})
    for method in METHODS:
        mine = [r for r in rows if r["method"] == method]
        base = [r for r in mine if not r["novel"]]
        weights = fit(base)
        shipped = getattr(ConfidenceConfig(), method)

        def conf(rs, w=shipped):
            return box_evidence_probability(*_features(rs).T[:2], np.expm1(_features(rs)[:, 2]), w)

        novel = [r for r in mine if r["novel"]]
        res = {"fitted": list(weights), "proposals": len(mine), "base_proposals": len(base),
               "novel_rho": _rho(conf(novel), [r["iou"] for r in novel]), "per_class": {}, "held_out_set": {}}
        for cls in sorted({r["cls"] for r in mine}):
            rs = [r for r in mine if r["cls"] == cls]
            true = [r["iou"] for r in rs]
            res["per_class"][cls] = {"n": len(rs), "novel": rs[0]["novel"], "rho": _rho(conf(rs), true),
                                     "rho_s_iou": _rho([r["s_iou"] for r in rs], true)}
        for s in sets:
            train = [r for r in base if r["set"] != s]
            test = [r for r in mine if r["set"] == s]
            if train and test:
                res["held_out_set"][s] = {"n": len(test), "rho": _rho(conf(test, fit(train)), [r["iou"] for r in test])}
        out[method] = res
    return out


def render_confidence(res: dict) -> list[str]:
    lines = ["## Proposal confidence on real data (GT2D)", "",
             "Spearman's rho between each proposal's confidence (`hqov3d.selector.confidence`: the 2D score, 1 with "
             "GT2D, times a logistic P(BEV IoU >= 0.5) from S_IoU, S_pts and the LiDAR points in the box) and its true "
             "BEV IoU. Weights fitted on base-class proposals only (`python bench/confidence.py`).", ""]
    for method in METHODS:
        r = res[method]
        lines += [f"**{method}**: shipped weights (w_iou, w_pts, w_n, b) = {res['shipped'][method]}, refitted now "
                  f"{r['fitted']}; {r['proposals']} proposals, rho on all novel-class proposals "
                  f"{fmt(r['novel_rho'], 2)}.",
                  "", "| class | novel | proposals | rho (confidence) | rho (S_IoU alone) |",
                  "| --- | --- | --- | --- | --- |"]
        for cls, c in r["per_class"].items():
            novel = "yes" if c["novel"] else ""
            lines.append(f"| {cls} | {novel} | {c['n']} | {fmt(c['rho'], 2)} | {fmt(c['rho_s_iou'], 2)} |")
        lines += ["", "Each set held out (weights fitted on the other sets' base classes): " + "; ".join(
            f"{s} {fmt(v['rho'], 2)} ({v['n']})" for s, v in r["held_out_set"].items()), ""]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--out", type=Path, default=Path("bench/results/confidence.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run_real(args.shared, Path(tmp))
        res = analyse(proposal_rows(args.shared, Path(tmp)))
    print("\n".join(render_confidence(res)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
