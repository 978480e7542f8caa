"""Does the ACA denoiser help on real LiDAR? Train on real base classes, refine IMCV proposals of held-out real data.

    .venv/bin/python bench/aca_real.py [--shared ../shared] [--epochs 60] [--out bench/results/aca_real.json]

Held out by log / sequence, never by box:
* ``KITTI tracking 0000`` (novel Van): trained on KITTI object + LiDAR-only frames and the Argoverse log;
* ``Argoverse log`` (novel LARGE_VEHICLE, ON_ROAD_OBSTACLE): trained on the three KITTI folders;
* ``nuScenes keyframe`` (novel truck, bus, traffic_cone): the first protocol's models.
Base classes: KITTI Car, Pedestrian, Cyclist; Argoverse VEHICLE, PEDESTRIAN, BICYCLIST (their other classes are
novel and never reach a batch). Variants: real only; synthetic pre-training then real fine-tuning; synthetic only.
Rows before / after refinement (and with ``--gate``) per novel class: matched mean 3D / BEV IoU, recall at 3D IoU 0.5
and 0.25, centre / size / yaw errors, Spearman of the predicted IoU with the true 3D IoU, devkit mAP, and "base GT
kept": the mean 3D IoU of the held-out set's base-class ground-truth boxes with themselves once refined (1.0: a
perfect box stays put).
Variants (``--variants``, comma-separated): ``real``, ``synth+real`` (synthetic pre-training), ``synth``,
``real+pairs`` (also IMCV's own base-class proposals, ``train.proposal_pairs``), ``real+pairs+points`` (and the
box-frame point encoder, ``model.box_points``), ``real+pairs-nosuper`` / ``real+pairs-direct`` (the paper's ablations).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hqov3d.classes import resolve_classes
from hqov3d.config import build, parse_overrides
from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_record
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.train import train_denoiser
from hqov3d.evaluation.groundtruth import frame_ground_truth
from hqov3d.evaluation.tables import fmt
from hqov3d.geometry.iou import iou_3d_paired
from hqov3d.pipeline.evaluate import EvaluateConfig, run_evaluate
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.refine import RefineConfig, run_refine
from hqov3d.pipeline.synth import SynthConfig, generate_world
from hqov3d.pipeline.train import run_train_denoiser

BASE = ("Car", "Pedestrian", "Cyclist", "VEHICLE", "PEDESTRIAN", "BICYCLIST")
NOVEL = ("Van", "Truck", "Tram", "LARGE_VEHICLE", "ON_ROAD_OBSTACLE", "MOTORCYCLE")
EVAL = {  # name: (path below data/, classes proposed, novel classes, training folders)
    "KITTI tracking 0000": ("kitti_tracking", ("Car", "Van", "Pedestrian", "Cyclist"), ("Van",),
                            ("kitti", "kitti_lidar_only", "argoverse1/sample_log")),
    "Argoverse log": ("argoverse1/sample_log", ("VEHICLE", "PEDESTRIAN", "LARGE_VEHICLE", "ON_ROAD_OBSTACLE"),
                      ("LARGE_VEHICLE", "ON_ROAD_OBSTACLE"), ("kitti", "kitti_lidar_only", "kitti_tracking")),
    "nuScenes keyframe": ("nuscenes_demo/n015-2018-07-24-11-22-45+0800.pkl",
                          ("car", "pedestrian", "truck", "bus", "traffic_cone"), ("truck", "bus", "traffic_cone"),
                          ("kitti", "kitti_lidar_only", "argoverse1/sample_log")),
}
VARIANTS = {  # real-data variants: their extra denoiser settings
    "real": lambda work: [],
    "synth+real": lambda work: [f'train.init_from="{work / "ck-synth"}"'],
    "real+pairs": lambda work: ["train.proposal_pairs=8"],
    "real+pairs+points": lambda work: ["train.proposal_pairs=8", "model.box_points=64"],
    # the paper's ablations, on real data, of the real+pairs model
    "real+pairs-nosuper": lambda work: ["train.proposal_pairs=8", "model.super_category=false"],
    "real+pairs-direct": lambda work: ["train.proposal_pairs=8", 'model.mode="direct"'],
}
KEYS = ("gt", "mean_3d_iou", "mean_bev_iou", "recall_3d@0.5", "recall_3d@0.25", "centre_error_m", "size_error",
        "orientation_error_rad")


def predicted_iou_rho(ds, folder: Path, classes) -> float | None:
    """Spearman of each refined box's predicted IoU with its true 3D IoU (best over its class's ground truth)."""
    from scipy.stats import spearmanr

    cmap = resolve_classes(classes, ds.vocabulary)
    pred, true = [], []
    for fid in ds.frame_ids():
        gt, names, _ = frame_ground_truth(ds, fid, cmap, 0, camera_view=False)
        names = np.array(names, dtype=object)
        rec = read_record(folder, fid)
        for p in rec.proposals if rec is not None else []:
            g = gt[names == p.name]
            if p.refinement is None:
                continue
            pred.append(p.refinement.iou_pred)
            true.append(float(iou_3d_paired(np.repeat([p.box], len(g), 0), g).max()) if len(g) else 0.0)
    return float(spearmanr(pred, true).correlation) if len(pred) > 3 and np.ptp(pred) > 0 else None


def ground_truth_kept(ds, checkpoint: Path, classes, novel) -> float | None:
    """Mean 3D IoU of the held-out set's base-class ground-truth boxes with themselves refined: a denoiser that
    understood the returns would leave a perfect box nearly where it is."""
    from hqov3d.denoiser.refiner import Refiner

    refiner = Refiner(checkpoint, gate=False)  # what the network does to a box, not what the gate keeps
    cmap = resolve_classes(classes, ds.vocabulary)
    kept = []
    for fid in ds.frame_ids():
        frame = ds.load_frame(fid)
        gt, names, _ = frame_ground_truth(ds, fid, cmap, 1, camera_view=False)
        base = np.array([n not in novel for n in names], dtype=bool)
        if base.any():
            out, *_ = refiner.refine(frame, gt[base], list(np.array(names)[base]), np.ones(int(base.sum())))
            kept += list(iou_3d_paired(out, gt[base]))
    return float(np.mean(kept)) if kept else None


def scores(ds, folder: Path, classes, novel, work: Path) -> dict:
    rep = run_evaluate(ds, folder, work / f"eval-{folder.name}", EvaluateConfig(classes=tuple(classes),
                                                                                novel=tuple(novel), pictures=False))
    q = rep["quality"]
    out = {"novel": {k: q["subsets"]["novel"].get(k) for k in KEYS},
           "per_class": {c: {k: q["classes"].get(c, {}).get(k) for k in KEYS} for c in novel},
           "mAP_novel": rep["detection"]["subsets"]["novel"]["mAP"],
           "ap": {c: rep["detection"]["classes"][c]["ap"] for c in novel}}
    out["iou_rho"] = predicted_iou_rho(ds, folder, novel)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--set", action="append", default=[], help="denoiser config overrides for every variant")
    ap.add_argument("--variants", default="real,synth+real,synth")
    ap.add_argument("--out", type=Path, default=Path("bench/results/aca_real.json"))
    args = ap.parse_args()
    data = args.shared / "data"
    import subprocess

    git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    res: dict = {"date": time.strftime("%Y-%m-%d"), "git": git or None, "epochs": args.epochs, "overrides": args.set,
                 "protocols": {}}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        common = [f"train.epochs={args.epochs}", "train.lr=0.003", *args.set]

        def real_cfg(train_on, extra=()):
            vocab = {n for f in train_on for n in DatasetSpec(str(data / f)).open().vocabulary}
            base = [c for c in BASE if c in vocab]  # the base classes these training sets have
            return build(DenoiserConfig, {**parse_overrides(common + list(extra)), "base_classes": base,
                                          "novel_classes": list(NOVEL)})
        ckpts: dict[tuple, Path] = {}
        variants = args.variants.split(",")
        res["variants"] = variants
        if "synth" in variants or "synth+real" in variants:
            world = work / "world"
            generate_world(world, SynthConfig(scenes=12, samples_per_scene=3, seed=11, workers=2), progress=False)
            t = time.perf_counter()
            synth_cfg = build(DenoiserConfig, parse_overrides(common))  # the paper's split on the synthetic world
            train_denoiser(DatasetSpec(str(world)), synth_cfg, work / "ck-synth", progress=False)
            res["synth_training_s"] = time.perf_counter() - t
        for name, (rel, classes, novel, train_on) in EVAL.items():
            if not (data / rel).exists():
                continue
            spec = DatasetSpec(str(data / rel))
            ds = spec.open()
            props = work / f"props-{rel.replace('/', '_')}"
            run_propose(spec, ProposeConfig(classes=classes), props, progress=False)
            rows = {"IMCV": scores(ds, props, classes, novel, work)}
            for variant in variants:
                key = (variant, train_on)
                if key not in ckpts:
                    if variant == "synth":
                        ckpts[key] = work / "ck-synth"
                    else:
                        cfg = real_cfg(train_on, VARIANTS[variant](work))
                        folder = work / f"ck-{variant}-{len(ckpts)}"
                        t = time.perf_counter()
                        summary = run_train_denoiser([DatasetSpec(str(data / f)) for f in train_on], cfg, folder,
                                                     progress=False)
                        res.setdefault("training", {})[f"{variant} on {', '.join(train_on)}"] = {
                            "seconds": time.perf_counter() - t, "frames": summary.frames,
                            "boxes": sum(json.loads((folder / "checkpoint.json").read_text())["trained_on"]
                                         ["box_counts"].values())}
                        ckpts[key] = folder
                for gate, fuse in ((False, "proposal"), (True, "proposal"), (False, "2d")):
                    out = work / f"ref-{rel.replace('/', '_')}-{variant}-{gate}-{fuse}"
                    run_refine(props, spec, ckpts[key], out, RefineConfig(gate=gate, fuse_with=fuse), progress=False)
                    label = variant + (", gate" if gate else "") + (", fused w/ 2D score" if fuse == "2d" else "")
                    rows[f"IMCV + ACA ({label})"] = scores(ds, out, classes, novel, work)
                    if not gate and fuse == "proposal":
                        rows[f"IMCV + ACA ({label})"]["gt_kept"] = ground_truth_kept(ds, ckpts[key], classes, novel)
            res["protocols"][name] = {"train_on": list(train_on), "novel": list(novel), "rows": rows}
            print(f"done {name}", flush=True)
    print("\n".join(render(res)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))


def render(res: dict) -> list[str]:
    lines = ["## ACA on real data, held out by log / sequence", "",
             f"`python bench/aca_real.py --epochs {res['epochs']} --variants {','.join(res['variants'])}`"
             if res.get("variants") else f"`python bench/aca_real.py --epochs {res['epochs']}`"
             + (f" with {' '.join('--set ' + s for s in res['overrides'])}" if res["overrides"] else "") + ".", ""]
    for name, p in res["protocols"].items():
        lines += [f"### {name} (novel {', '.join(p['novel'])}; denoiser trained on {', '.join(p['train_on'])})", "",
                  "| row | GT | mean 3D IoU | mean BEV IoU | R 3D@0.5 | R 3D@0.25 | centre m | size | yaw "
                  "| IoU-pred rho | mAP | base GT kept |", "| --- " * 12 + "|"]
        for row, s in p["rows"].items():
            n = s["novel"]
            lines.append(f"| {row} | {n['gt']} | " + " | ".join(fmt(n[k]) for k in KEYS[1:]) +
                         f" | {fmt(s['iou_rho'])} | {fmt(s['mAP_novel'])} | {fmt(s.get('gt_kept'))} |")
        lines.append("")
    if res.get("training"):
        lines += ["Training time (2 CPU cores, the epochs above):", "", "| run | frames | base boxes | seconds | "
                  "s per 1,000 base boxes per epoch |", "| --- " * 5 + "|"]
        for run, tr in res["training"].items():
            per = tr["seconds"] / max(tr["boxes"], 1) * 1000 / res["epochs"]
            lines.append(f"| {run} | {tr['frames']} | {tr['boxes']} | {tr['seconds']:.0f} | {per:.2f} |")
        lines.append("")
    return lines


if __name__ == "__main__":
    main()
