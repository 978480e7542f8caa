"""Class sizes from the data against hand-given priors: IMCV's box quality per class when its size prior is missing,
the table's, the table's scaled by 0.7 and 1.4, or the true median of the class's ground truth (the reference), with
the sizes measured from the run (``sizes.mode = data``, the default) and kept as given (``fixed``, the paper's).

    .venv/bin/python bench/sizes.py [--shared ../shared] [--json bench/results/sizes.json]

Sets: KITTI tracking 0000 (Car, Van, Cyclist), the Argoverse log (LARGE_VEHICLE, ON_ROAD_OBSTACLE, OTHER_MOVER; all
six of its classes proposed) and a synthetic world (``synth --scenes 6 --samples-per-scene 5 --seed 5``, all ten
classes). The same GT2D boxes for every row. Per class: mean over ground truth (>= 1 LiDAR point, in a camera's view)
of its matched BEV IoU, misses 0 (``hqov3d.evaluation.quality``), and the size the run used against the median size of
the class's ground truth (the labels are read here, to score, never by the run). "no prior" proposes with
``sizes.table = false`` (the class starts from its own clusters).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hqov3d.classes import NUSCENES_CLASSES, find_prior
from hqov3d.config import build
from hqov3d.data import DatasetSpec
from hqov3d.data.run_summary import read_run_summary
from hqov3d.evaluation.quality import evaluate_output
from hqov3d.evaluation.tables import fmt
from hqov3d.pipeline.propose import ProposeConfig, run_classes, run_propose
from hqov3d.pipeline.runner import RunOptions
from hqov3d.pipeline.synth import SynthConfig, generate_world

SETS = (("KITTI tracking 0000", "kitti_tracking", ("Car", "Van", "Cyclist"), ("Car", "Van", "Cyclist")),
        ("Argoverse log", "argoverse1/sample_log",
         ("VEHICLE", "LARGE_VEHICLE", "PEDESTRIAN", "BICYCLIST", "ON_ROAD_OBSTACLE", "OTHER_MOVER"),
         ("LARGE_VEHICLE", "ON_ROAD_OBSTACLE", "OTHER_MOVER")))
ROWS = ("no prior", "table", "table x0.7", "table x1.4", "true median")


def true_medians(dataset, classes) -> dict[str, tuple[float, float, float]]:
    """Median (l, w, h) of each class's ground-truth boxes (the score's reference, not the run's input)."""
    cmap = run_classes(ProposeConfig(classes=tuple(classes)), dataset)
    sizes: dict[str, list] = {c: [] for c in classes}
    for fid in dataset.frame_ids():
        ann = dataset.annotations(fid)
        for name, box in zip(cmap.user_names(ann.names), ann.boxes):
            if name is not None:
                sizes[name].append(box[3:6])
    return {c: tuple(float(v) for v in np.median(np.array(v), axis=0)) for c, v in sizes.items() if v}


def _cfg(classes, row: str, mode: str, truth: dict, dataset) -> ProposeConfig:
    cmap = run_classes(ProposeConfig(classes=tuple(classes)), dataset)
    table = {c: find_prior(c, {}, cmap.members[c])[0] for c in classes}
    priors = {"table x0.7": {c: tuple(0.7 * table[c]) for c in classes},
              "table x1.4": {c: tuple(1.4 * table[c]) for c in classes},
              "true median": truth}.get(row, {})
    return build(ProposeConfig, {"classes": list(classes), "priors": {c: list(v) for c, v in priors.items()},
                                 "sizes": {"mode": mode, "table": row != "no prior"}})


def run_set(name: str, path: str, classes, scored, work: Path) -> dict:
    spec = DatasetSpec(path)
    dataset = spec.open()
    truth = true_medians(dataset, classes)
    out = {"frames": len(dataset.frame_ids()), "truth": truth, "rows": {}}
    for mode in ("data", "fixed"):
        for row in ROWS:
            if mode == "fixed" and row == "no prior":
                continue  # a fixed size needs one
            folder = work / f"{name}-{mode}-{row}".replace(" ", "_")
            start = time.perf_counter()
            run_propose(spec, _cfg(classes, row, mode, truth, dataset), folder, progress=False)
            seconds = time.perf_counter() - start
            summary = read_run_summary(folder)
            q = evaluate_output(dataset, folder, tuple(scored))
            out["rows"][f"{mode}: {row}"] = {
                "classes": {c: {"mean_gt_bev_iou": q["classes"][c]["mean_gt_bev_iou"], "gt": q["classes"][c]["gt"],
                                "size": list(summary.class_sizes[c].size), "source": summary.class_sizes[c].source,
                                "instances": summary.class_sizes[c].instances}
                            for c in scored if c in q["classes"]},
                "all": q["all"]["mean_gt_bev_iou"], "seconds": seconds, "sizing_seconds": summary.sizing_seconds,
                "frames": summary.frames}
        print(f"{name}: {mode} done", flush=True)
    return out


def run_sizes(shared: Path, work: Path, scenes: int = 6) -> dict:
    out = {}
    for name, rel, classes, scored in SETS:
        path = shared / "data" / rel
        if path.exists():
            out[name] = run_set(name, str(path), classes, scored, work)
        else:
            print(f"skipping {name}: {path} not found")
    world = work / "world"
    generate_world(world, SynthConfig(scenes=scenes, samples_per_scene=5, seed=5, workers=2), progress=False)
    out["synthetic"] = run_set("synthetic", str(world), NUSCENES_CLASSES, NUSCENES_CLASSES, work)
    return out


def run_length(work: Path, scenes: int = 24) -> dict:
    """propose's seconds per frame with the sizes measured (``data``) and as given (``fixed``, today's) on the
    first 10, 30 and all frames of a larger synthetic world (``scenes`` x 5 frames): the measurement is a cost per
    run (at most ``sizes.sample_frames`` frames, ``sizes.max_instances`` instances a class), not per frame."""
    world = work / "long_world"
    generate_world(world, SynthConfig(scenes=scenes, samples_per_scene=5, seed=11, workers=2), progress=False)
    rows = {}
    for frames in (10, 30, scenes * 5):
        row = {}
        for mode in ("fixed", "data"):
            folder = work / f"long-{mode}-{frames}"
            start = time.perf_counter()
            run_propose(DatasetSpec(str(world)), build(ProposeConfig, {"classes": list(NUSCENES_CLASSES),
                                                                       "sizes": {"mode": mode}}),
                        folder, RunOptions(limit=frames), progress=False)
            row[mode] = (time.perf_counter() - start) / frames
            row[f"{mode}_sizing"] = read_run_summary(folder).sizing_seconds / frames
        rows[str(frames)] = row
    return rows


def run_size_tables(shared: Path, work: Path, scenes: int = 6) -> dict:
    """Every table of this script: per set and row (:func:`run_sizes`) and the cost against run length."""
    return {**run_sizes(shared, work, scenes), "run length": run_length(work)}


def render_sizes(res: dict) -> list[str]:
    """Markdown: per set and class, the mean BEV IoU per GT of each row and the size it used."""
    lines = ["## Class sizes from the data (no prior, wrong priors, the true median)", "",
             "Mean BEV IoU per ground-truth box (misses 0) per class, the same GT2D boxes for every row, and the size "
             "(l, w, h m) the run used; `data`: sizes measured from the run's well-observed instances (the default), "
             "`fixed`: the prior as given (the paper's protocol). `true median`: the class's ground-truth median as "
             "the prior (the reference). `python bench/sizes.py`.", ""]
    for name, s in res.items():
        if name == "run length":
            continue
        classes = [c for c in next(iter(s["rows"].values()))["classes"]]
        lines += [f"### {name} ({s['frames']} frames)", "",
                  "| row | " + " | ".join(classes) + " | all classes | s/frame (of it sizing) |",
                  "| --- " * (len(classes) + 3) + "|",
                  "| GT median size | " + " | ".join("/".join(f"{v:.2f}" for v in s["truth"][c]) for c in classes)
                  + " | | |"]
        for row, r in s["rows"].items():
            cells = []
            for c in classes:
                m = r["classes"].get(c)
                size = "/".join(f"{v:.2f}" for v in m["size"]) if m else ""
                cells.append("-" if m is None else f"{fmt(m['mean_gt_bev_iou'])} ({size})")
            per = r["seconds"] / max(r["frames"], 1)
            lines.append(f"| {row} | " + " | ".join(cells) + f" | {fmt(r['all'])} | {per:.2f} "
                         f"({r['sizing_seconds'] / max(r['frames'], 1):.2f}) |")
        lines.append("")
    if "run length" in res:
        lines += ["### The measurement's cost against the run's length", "",
                  "propose's seconds per frame on the first N frames of a synthetic world (24 scenes, seed 11, all ten "
                  "classes, one worker), sizes as given (`fixed`, the paper's and the earlier default) and measured "
                  "(`data`: of it the measurement pass, at most `sizes.sample_frames` frames and "
                  "`sizes.max_instances` instances a class, a cost per run).", "",
                  "| frames | fixed s/frame | data s/frame (of it sizing) | data / fixed |",
                  "| --- | --- | --- | --- |"]
        for frames, r in res["run length"].items():
            lines.append(f"| {frames} | {r['fixed']:.3f} | {r['data']:.3f} ({r['data_sizing']:.3f}) | "
                         f"{r['data'] / r['fixed']:.2f}x |")
        lines.append("")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--json", type=Path, default=Path("bench/results/sizes.json"))
    ap.add_argument("--scenes", type=int, default=6)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        res = run_size_tables(args.shared, Path(tmp), args.scenes)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    print("\n".join(render_sizes(res)))


if __name__ == "__main__":
    main()
