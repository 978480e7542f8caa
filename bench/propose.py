"""IMCV vs the official Find n' Propagate box seeker (the baseline) on the same GT2D boxes: box quality and speed.

    .venv/bin/python bench/propose.py [--shared ../shared] [--synth-scenes 8] [--out bench/results/propose.json]

Datasets: the real nuScenes keyframe (paper's novel classes, and all ten classes), the real KITTI frames (Car,
Pedestrian, Cyclist, Truck; Misc has no size prior), and a synthetic world generated here (seed 0). Quality is
matched-box BEV / 3D IoU and recall at IoU 0.25 / 0.5 (hqov3d.evaluation.quality). Speed is ms per frame per stage
measured inside one run on this machine (the seeker is GT2D, so no 2D model time); compare methods within a run.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from hqov3d.classes import NOVEL_CLASSES, NUSCENES_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.evaluation.quality import evaluate_output
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.synth import SynthConfig, generate_world

KEYS = ("gt", "pred", "mean_bev_iou", "mean_3d_iou", "recall_bev@0.25", "recall_bev@0.5", "recall_3d@0.25",
        "recall_3d@0.5", "precision_bev@0.5", "centre_error_m", "orientation_error_rad")
STAGES = ("ground", "localizer", "selector", "baseline", "nms", "total")


def run_case(name: str, spec: DatasetSpec, classes: tuple[str, ...], work: Path) -> dict:
    dataset = spec.open()
    out = {}
    for method in ("baseline", "imcv"):
        folder = work / f"{name}-{method}"
        summary = run_propose(spec, ProposeConfig(classes=classes, method=method), folder, progress=False)
        quality = evaluate_output(dataset, folder, classes)["all"]
        out[method] = {"quality": quality, "ms_per_frame": summary.mean_ms_per_frame,
                       "frames": summary.frames, "failed": len(summary.failed)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--synth-scenes", type=int, default=8)
    ap.add_argument("--out", type=Path, default=Path("bench/results/propose.json"))
    args = ap.parse_args()
    data = args.shared / "data"
    cases: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        world = work / "synth"
        generate_world(world, SynthConfig(scenes=args.synth_scenes, samples_per_scene=4, seed=0, workers=2),
                       progress=False)
        plan = [
            ("nuscenes-demo novel", DatasetSpec(str(data / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl")),
             NOVEL_CLASSES),
            ("nuscenes-demo all10", DatasetSpec(str(data / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl")),
             NUSCENES_CLASSES),
            ("kitti all", DatasetSpec(str(data / "kitti")), ("Car", "Pedestrian", "Cyclist", "Truck")),
            ("synthetic novel", DatasetSpec(str(world)), NOVEL_CLASSES),
            ("synthetic all10", DatasetSpec(str(world)), NUSCENES_CLASSES),
        ]
        for name, spec, classes in plan:
            if not Path(spec.path).exists():
                print(f"skipping {name}: {spec.path} not found")
                continue
            cases[name] = run_case(name.replace(" ", "-"), spec, tuple(classes), work)
    print(f"\n{'dataset':<22}{'method':<10}" + "".join(f"{k[:14]:>15}" for k in KEYS))
    for name, res in cases.items():
        for method, r in res.items():
            q = r["quality"]
            print(f"{name:<22}{method:<10}" + "".join(
                f"{q[k]:>15d}" if isinstance(q[k], int) else f"{(q[k] if q[k] is not None else float('nan')):>15.3f}"
                for k in KEYS))
        b, i = res["baseline"]["quality"], res["imcv"]["quality"]
        ratio = i["recall_bev@0.5"] / b["recall_bev@0.5"] if b["recall_bev@0.5"] else float("inf")
        print(f"{'':<22}{'ratio':<10}recall_bev@0.5 imcv/baseline = {ratio:.2f}")
    print(f"\nms per frame by stage (mean over frames, GT2D seeker)\n{'dataset':<22}{'method':<10}"
          + "".join(f"{s:>11}" for s in STAGES))
    for name, res in cases.items():
        for method, r in res.items():
            print(f"{name:<22}{method:<10}" + "".join(f"{r['ms_per_frame'].get(s, 0.0):>11.1f}" for s in STAGES))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, "
                                    f"{os.cpu_count()} cores", "command": "python bench/propose.py",
                                    "synthetic_world": {"scenes": args.synth_scenes, "samples_per_scene": 4, "seed": 0},
                                    "cases": cases}, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
