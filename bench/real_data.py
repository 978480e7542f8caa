"""IMCV vs the official Find n' Propagate box seeker (the baseline) on every real data set in ../shared, same GT2D
boxes, per class.

    .venv/bin/python bench/real_data.py [--shared ../shared] [--out bench/results/real_data.json]

``bench/benchmarks.py`` runs the same function for BENCHMARKS.md ("Real data" tables); ``--only real`` there
regenerates just those tables. Quality: ``hqov3d.evaluation.quality`` (ground truth with >= 1 LiDAR point; mean BEV /
3D IoU of matched pairs, mean over GT of its matched BEV IoU with misses as 0, recall at BEV / 3D IoU 0.5, yaw error),
split by LiDAR points per box.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from hqov3d.classes import NOVEL_CLASSES, NUSCENES_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.evaluation.quality import evaluate_output
from hqov3d.evaluation.tables import fmt
from hqov3d.pipeline.propose import ProposeConfig, run_propose

#: name, path below shared/data, classes, novel classes (the rest are base)
REAL_SETS = (
    ("nuScenes keyframe (1 sample, 6 cameras)", "nuscenes_demo/n015-2018-07-24-11-22-45+0800.pkl", NUSCENES_CLASSES,
     NOVEL_CLASSES),
    ("KITTI object (6 frames)", "kitti", ("Car", "Truck", "Pedestrian", "Cyclist"), ("Truck",)),
    ("KITTI tracking 0000 (10 scans)", "kitti_tracking", ("Car", "Van", "Pedestrian", "Cyclist"), ("Van",)),
    ("Argoverse 1 log (20 sweeps)", "argoverse1/sample_log",
     ("LARGE_VEHICLE", "MOTORCYCLE", "ON_ROAD_OBSTACLE", "VEHICLE", "PEDESTRIAN", "BICYCLIST"),
     ("LARGE_VEHICLE", "MOTORCYCLE", "ON_ROAD_OBSTACLE")),
)
METHODS = ("baseline", "imcv")


def run_real(shared: Path, work: Path) -> dict:
    """Propose with both methods on every real set present; quality per class, subset and point-count bin."""
    out: dict = {}
    for name, rel, classes, novel in REAL_SETS:
        path = shared / "data" / rel
        if not path.exists():
            print(f"skipping {name}: {path} not found")
            continue
        spec = DatasetSpec(str(path))
        dataset = spec.open()
        base = tuple(c for c in classes if c not in novel)
        out[name] = {"path": rel, "classes": list(classes), "novel": list(novel), "frames": len(dataset)}
        for method in METHODS:
            folder = work / f"{rel.replace('/', '_')}-{method}"
            summary = run_propose(spec, ProposeConfig(classes=classes, method=method), folder, progress=False)
            q = {"all": evaluate_output(dataset, folder, classes, subsets={"novel": novel, "base": base})}
            q.update(q["all"].pop("subsets"))  # one pass over the frames for all three
            out[name][method] = {"quality": q, "ms_per_frame": summary.mean_ms_per_frame,
                                 "failed": len(summary.failed)}
        print(f"done {name}", flush=True)
    return out


COLS = (("gt", "GT"), ("mean_gt_bev_iou", "BEV IoU/GT"), ("mean_bev_iou", "matched BEV"),
        ("mean_3d_iou", "matched 3D"), ("recall_bev@0.5", "R BEV@0.5"), ("recall_3d@0.5", "R 3D@0.5"),
        ("orientation_error_rad", "yaw err"))


def render_real(real: dict) -> list[str]:
    """Markdown tables of :func:`run_real`'s result."""
    lines = ["## Real data: Find n' baseline vs IMCV, same GT2D boxes", "",
             "Every real set in ../shared, ground truth with at least one LiDAR point. `BEV IoU/GT`: mean over ground "
             "truth of its matched BEV IoU, misses as 0; `matched`: mean over matched pairs; yaw error in radians "
             "modulo pi.", ""]
    for name, r in real.items():
        lines += [f"### {name}", "", f"Novel: {', '.join(r['novel'])}; {r['frames']} frames.", "",
                  "| class | method | " + " | ".join(c for _, c in COLS) + " |", "| --- " * (len(COLS) + 2) + "|"]
        rows = [(c, lambda q, c=c: q["all"]["classes"].get(c)) for c in r["classes"]]
        rows += [(f"**{s}**", lambda q, s=s: q.get(s)) for s in ("novel", "base", "all")]
        for label, pick in rows:
            for method in METHODS:
                m = pick(r[method]["quality"]) if label != "**all**" else r[method]["quality"]["all"]["all"]
                if not m or not m.get("gt"):
                    continue
                lines.append(f"| {label} | {method} | " + " | ".join(fmt(m.get(k)) for k, _ in COLS) + " |")
        lines += ["", "By LiDAR points per box (all classes): GT / recall BEV@0.5 / mean matched BEV IoU", "",
                  "| points | " + " | ".join(METHODS) + " |", "| --- " * (len(METHODS) + 1) + "|"]
        bins = [b["bin"] for b in r["imcv"]["quality"]["all"]["breakdown"]["by_points"]]
        for i, b in enumerate(bins):
            cells = []
            for method in METHODS:
                x = r[method]["quality"]["all"]["breakdown"]["by_points"][i]
                cells.append(f"{x['gt']} / {fmt(x['recall_bev@0.5'])} / {fmt(x['mean_matched_bev_iou'])}")
            if r["imcv"]["quality"]["all"]["breakdown"]["by_points"][i]["gt"]:
                lines.append(f"| {b} | " + " | ".join(cells) + " |")
        t = {m: r[m]["ms_per_frame"].get("total", 0.0) for m in METHODS}
        lines += ["", "ms per frame (GT2D, load included): " + ", ".join(f"{m} {v:.0f}" for m, v in t.items()), ""]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--out", type=Path, default=Path("bench/results/real_data.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        real = run_real(args.shared, Path(tmp))
    print("\n".join(render_real(real)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(real, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
