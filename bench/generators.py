"""Box generators side by side (issue 16): the faithful Find n' baseline, the ray variant, and IMCV without and with
the continuous fit, on the same frames, points, cameras and GT2D boxes (box masks).

    .venv/bin/python bench/generators.py [--shared ../shared] [--json bench/results/generators.json]
                                         [--markdown bench/results/generators.md]

Sets: a synthetic world generated here (``synth --scenes 2 --samples-per-scene 5 --seed 5``: 10 keyframes) with the
novel classes truck, bus, motorcycle, traffic_cone and with all ten classes; the real nuScenes keyframe (novel and all
ten), KITTI object, KITTI tracking 0000 and the Argoverse log in ../shared. Judged by ``hqov3d.evaluation.quality``:
the mean over ground truth with >= 1 LiDAR point of its matched BEV IoU (misses count 0), the mean 3D IoU of matched
pairs, recall at BEV IoU 0.5, yaw error (radians, modulo pi); per class the first of these. Timings: ms per frame
of each stage measured inside this one run (compare rows of one run only; the machine is shared).
``bench/benchmarks.py`` renders the same tables into BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from hqov3d.classes import NOVEL_CLASSES, NUSCENES_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.evaluation.quality import evaluate_output
from hqov3d.evaluation.tables import fmt
from hqov3d.localizer import LocalizerConfig
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.synth import SynthConfig, generate_world
from hqov3d.selector import ContinuousFitConfig, SelectorConfig

SYNTH_NOVEL = ("truck", "bus", "motorcycle", "traffic_cone")

#: label -> ProposeConfig keyword arguments
GENERATORS = {
    "Find n' (official algorithm)": {"method": "baseline"},
    "Find n' ray variant": {"method": "baseline-ray"},
    "IMCV, paper selector, first fitting seed": {"selector": SelectorConfig(refine=False),
                                                "localizer": LocalizerConfig(stop_iou=0.3)},
    "IMCV, paper selector, every seed": {"selector": SelectorConfig(refine=False)},
    "IMCV + continuous fit (default)": {},
    "IMCV + fit, coarse lattice for clusters of <= 10 returns": {"selector": SelectorConfig(coarse_points=10)},
    "IMCV + continuous fit + free space": {"selector": SelectorConfig(fit=ContinuousFitConfig(w_free=0.3))},
}
METRICS = (("mean_gt_bev_iou", "BEV IoU/GT"), ("mean_3d_iou", "3D IoU"), ("recall_bev@0.5", "R BEV@0.5"),
           ("orientation_error_rad", "yaw err"))
STAGES = ("localizer", "selector", "baseline", "nms", "total")


def sets(shared: Path, world: Path) -> list[tuple[str, str, tuple[str, ...]]]:
    """(name, path, classes) of every set present."""
    data = shared / "data"
    nusc = str(data / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl")
    plan = [("synthetic novel (10 keyframes)", str(world), SYNTH_NOVEL),
            ("synthetic all ten", str(world), NUSCENES_CLASSES),
            ("nuScenes keyframe novel", nusc, NOVEL_CLASSES),
            ("nuScenes keyframe all ten", nusc, NUSCENES_CLASSES),
            ("KITTI object (6 frames)", str(data / "kitti"), ("Car", "Truck", "Pedestrian", "Cyclist")),
            ("KITTI tracking 0000 (10 scans)", str(data / "kitti_tracking"), ("Car", "Van", "Pedestrian", "Cyclist")),
            ("Argoverse 1 log (20 sweeps)", str(data / "argoverse1" / "sample_log"),
             ("VEHICLE", "LARGE_VEHICLE", "PEDESTRIAN", "BICYCLIST", "MOTORCYCLE", "ON_ROAD_OBSTACLE"))]
    out = []
    for name, path, classes in plan:
        if Path(path).exists():
            out.append((name, path, classes))
        else:
            print(f"skipping {name}: {path} not found")
    return out


def run_generators(shared: Path, work: Path, generators: dict = GENERATORS) -> dict:
    """Every generator on every set; quality (all and per class) and stage timings."""
    work.mkdir(parents=True, exist_ok=True)
    world = work / "synth-s2-seed5"
    if not world.exists():
        generate_world(world, SynthConfig(scenes=2, samples_per_scene=5, seed=5), progress=False)
    out: dict = {}
    for si, (name, path, classes) in enumerate(sets(shared, world)):
        spec = DatasetSpec(path)
        dataset = spec.open()
        out[name] = {"classes": list(classes), "frames": len(dataset), "rows": {}}
        for gi, (label, kwargs) in enumerate(generators.items()):
            folder = work / f"s{si}-g{gi}"
            summary = run_propose(spec, ProposeConfig(classes=classes, **kwargs), folder, progress=False)
            q = evaluate_output(dataset, folder, classes)
            out[name]["rows"][label] = {
                "all": {k: q["all"][k] for k, _ in METRICS} | {"gt": q["all"]["gt"], "pred": q["all"]["pred"]},
                "classes": {c: q["classes"][c]["mean_gt_bev_iou"] for c in q["classes"] if q["classes"][c]["gt"]},
                "by_points": q["breakdown"]["by_points"],
                "ms": {s: summary.mean_ms_per_frame.get(s, 0.0) for s in STAGES}}
        print(f"done {name}", flush=True)
    return out


def render_generators(res: dict) -> list[str]:
    """Markdown tables of :func:`run_generators`' result."""
    lines = ["## Box generators side by side (same frames, points, cameras and GT2D boxes)", "",
             "`python bench/generators.py` (also run by `bench/benchmarks.py`). `BEV IoU/GT`: mean over ground truth "
             "with >= 1 LiDAR point of its matched BEV IoU, misses as 0; `3D IoU`: mean over matched pairs; yaw "
             "error in radians modulo pi; stage timings in ms per frame, this run, one process. \"first fitting "
             "seed\" is the earlier IMCV (the merge restarted from the next cluster only while the box projected "
             "below IoU 0.3); every other IMCV row compares the boxes of its first `localizer.seed_attempts` seeds "
             "and keeps the best.", ""]
    for name, r in res.items():
        labels = list(r["rows"])
        classes = sorted({c for row in r["rows"].values() for c in row["classes"]})
        lines += [f"### {name}", "", f"{r['frames']} frames; classes {', '.join(r['classes'])}; "
                  f"{next(iter(r['rows'].values()))['all']['gt']} ground-truth boxes with points.", "",
                  "| generator | " + " | ".join(c for _, c in METRICS) + " | " + " | ".join(classes)
                  + " | localizer ms | selector ms | baseline ms | total ms |",
                  "| --- " * (len(METRICS) + len(classes) + 5) + "|"]
        best = {k: max(r["rows"][g]["all"][k] or 0 for g in labels) for k, _ in METRICS if k != "orientation_error_rad"}
        for g in labels:
            row = r["rows"][g]
            cells = []
            for k, _ in METRICS:
                v = row["all"][k]
                cells.append(f"**{fmt(v)}**" if k in best and v is not None and v >= best[k] - 1e-9 else fmt(v))
            cells += [fmt(row["classes"].get(c)) for c in classes]
            cells += [fmt(row["ms"][s], 1) for s in ("localizer", "selector", "baseline", "total")]
            lines.append(f"| {g} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--json", type=Path, default=Path("bench/results/generators.json"))
    ap.add_argument("--markdown", type=Path, default=None)
    args = ap.parse_args()
    started = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        res = run_generators(args.shared, Path(tmp))
    text = "\n".join(render_generators(res))
    print(text)
    print(f"\n{(time.time() - started) / 60:.1f} min")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "results": res}, indent=1))
    if args.markdown:
        args.markdown.write_text(text + "\n")


if __name__ == "__main__":
    main()
