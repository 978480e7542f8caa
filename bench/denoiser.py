"""ACA denoiser: novel-class box quality before / after refinement on scenes it never saw, ablations, speed.

    .venv/bin/python bench/denoiser.py [--scenes 48] [--samples 3] [--epochs 40] [--out bench/results/denoiser.json]

A synthetic world (seed 3) is generated; the denoiser trains on the base classes of its ``synth_train`` scenes only
(configs/denoiser_cpu.toml's rate) and refines GT2D proposals of the novel classes (truck, bus, motorcycle,
traffic_cone) of the held-out ``synth_val`` scenes, from IMCV and from the baseline. Variants: HQ-OV3D (diffusion
+ super-category condition), without the super-category condition, and direct one-pass regression. Also: the real
nuScenes keyframe (novel classes; a model trained on synthetic data only), a t_start sweep, refinement speed
(boxes/s on this machine, with and without the per-frame BEV pass) and training steps/s.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from hqov3d.classes import NOVEL_CLASSES
from hqov3d.config import build, parse_overrides
from hqov3d.data import DatasetSpec
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.train import train_denoiser
from hqov3d.evaluation.records import evaluate_output
from hqov3d.pipeline.propose import ProposeConfig
from hqov3d.pipeline.refine import run_refine
from hqov3d.pipeline.runner import run_propose
from hqov3d.synth.world import SynthConfig, generate_world

KEYS = ("gt", "mean_bev_iou", "mean_3d_iou", "recall_bev@0.5", "recall_3d@0.5", "recall_bev@0.25",
        "centre_error_m", "orientation_error_rad")
VARIANTS = {"HQ-OV3D (diffusion + super category)": [],
            "without super category": ["model.super_category=false"],
            "direct regression": ["model.mode=\"direct\""]}


def quality(ds, folder, classes):
    q = evaluate_output(ds, folder, classes)["all"]
    return {k: q[k] for k in KEYS}


def refine_speed(spec, props, ckpt, work) -> dict:
    from hqov3d.denoiser.refine import Refiner

    refiner = Refiner(ckpt)
    ds = spec.open()
    frame = ds.load_frame(ds.frame_ids()[0])
    boxes = np.repeat(frame.gt_boxes[:1], 2000, axis=0) + np.random.default_rng(0).normal(0, 0.2, (2000, 7)) * [1, 1, 0, 0, 0, 0, 0.1]
    names = [frame.gt_names[0]] * 2000
    refiner.refine(frame, boxes[:10], names[:10], np.ones(10))
    start = time.perf_counter()
    refiner.refine(frame, boxes, names, np.ones(2000))
    batch = 2000 / (time.perf_counter() - start)
    summary = run_refine(props, spec, ckpt, work / "speed", progress=False)
    return {"boxes_per_second_batch_of_2000": batch, "boxes_per_second_end_to_end": summary["boxes_per_second"],
            "mean_ms_per_frame": summary["mean_ms_per_frame"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=48)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--out", type=Path, default=Path("bench/results/denoiser.json"))
    args = ap.parse_args()
    res: dict = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
                 "command": "python bench/denoiser.py", "world": {"scenes": args.scenes, "samples": args.samples,
                                                                  "seed": 3}, "variants": {}}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        world = work / "world"
        generate_world(world, SynthConfig(scenes=args.scenes, samples_per_scene=args.samples, seed=3, workers=2),
                       progress=False)
        train, val = DatasetSpec(str(world), split="synth_train"), DatasetSpec(str(world), split="synth_val")
        ds = val.open()
        props = {}
        for method in ("imcv", "baseline"):
            props[method] = work / f"props-{method}"
            run_propose(val, ProposeConfig(classes=NOVEL_CLASSES, method=method), props[method], progress=False)
        res["before"] = {m: quality(ds, props[m], NOVEL_CLASSES) for m in props}
        demo = args.shared / "data" / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl"
        demo_spec = DatasetSpec(str(demo))
        if demo.exists():
            real_props = work / "props-real"
            run_propose(demo_spec, ProposeConfig(classes=NOVEL_CLASSES), real_props, progress=False)
            res["real_before"] = quality(demo_spec.open(), real_props, NOVEL_CLASSES)
        for name, overrides in VARIANTS.items():
            cfg = build(DenoiserConfig, parse_overrides(["train.lr=0.003", f"train.epochs={args.epochs}"] + overrides))
            ckpt = work / f"ckpt-{len(res['variants'])}"
            start = time.perf_counter()
            summary = train_denoiser(train, cfg, ckpt, progress=False)
            entry = {"train_seconds": time.perf_counter() - start, "frames": summary["frames"],
                     "steps_per_second": float(np.mean([h["steps_per_second"] for h in summary["history"]])),
                     "final_loss": summary["history"][-1]["loss"], "after": {}}
            for method, folder in props.items():
                out = work / f"ref-{len(res['variants'])}-{method}"
                run_refine(folder, val, ckpt, out, progress=False)
                entry["after"][method] = quality(ds, out, NOVEL_CLASSES)
            if demo.exists():
                run_refine(real_props, demo_spec, ckpt, work / f"ref-real-{len(res['variants'])}", progress=False)
                entry["real_after"] = quality(demo_spec.open(), work / f"ref-real-{len(res['variants'])}", NOVEL_CLASSES)
            if not res["variants"]:
                entry["t_start_sweep"] = {}
                for t0, steps in ((50, 1), (100, 1), (150, 2), (300, 3), (500, 4)):
                    out = work / f"sweep-{t0}"
                    run_refine(props["imcv"], val, ckpt, out, t_start=t0, ddim_steps=steps, progress=False)
                    entry["t_start_sweep"][f"{t0}/{steps}"] = quality(ds, out, NOVEL_CLASSES)
                    shutil.rmtree(out)
                entry["speed"] = refine_speed(val, props["imcv"], ckpt, work)
            res["variants"][name] = entry
            print(f"trained {name}: {entry['train_seconds']:.0f} s, {entry['steps_per_second']:.1f} steps/s")
    fmt = lambda q: " ".join(f"{q[k]:>8.3f}" if isinstance(q[k], float) else f"{q[k]:>8d}" for k in KEYS)  # noqa: E731
    print(f"\nnovel classes on held-out synthetic scenes\n{'':<48}" + " ".join(f"{k[:8]:>8}" for k in KEYS))
    for m in props:
        print(f"{m + ' proposals (HQ-OV3D* / Find n)':<48}{fmt(res['before'][m])}")
        for name, e in res["variants"].items():
            print(f"{'  + ' + name:<48}{fmt(e['after'][m])}")
    if "real_before" in res:
        print(f"\nreal nuScenes keyframe, novel classes, IMCV proposals\n{'before':<48}{fmt(res['real_before'])}")
        for name, e in res["variants"].items():
            print(f"{'  + ' + name:<48}{fmt(e['real_after'])}")
    first = next(iter(res["variants"].values()))
    print("\nt_start / DDIM steps (IMCV proposals, HQ-OV3D variant)")
    for k, q in first["t_start_sweep"].items():
        print(f"{k:<48}{fmt(q)}")
    print(f"\nspeed: {first['speed']['boxes_per_second_batch_of_2000']:.0f} boxes/s refining a batch of 2000 boxes; "
          f"{first['speed']['boxes_per_second_end_to_end'] or 0:.0f} boxes/s end to end on the val frames "
          f"(BEV raster + CNN per frame dominate at a few boxes per frame); "
          f"training {first['steps_per_second']:.1f} steps/s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
