"""Regenerate BENCHMARKS.md and bench/results/benchmarks.json in one run: paper-shaped quality tables, ablations,
the confidence-weight sweep, IMCV with all ten classes novel, speed, and the tables of bench/real_data.py,
bench/generators.py, bench/tracks.py, bench/confidence.py, bench/sizes.py, bench/real_detector.py, bench/speed.py
and bench/scale_run.py (rendered by bench/benchmarks_render.py). The paper-shaped tables (novel classes, all ten
novel) follow the paper's protocol, the Appendix's size priors as given (``sizes.mode = fixed``), with one row of
the default (sizes from the data) beside; every other table runs the defaults.

    .venv/bin/python bench/benchmarks.py [--shared ../shared] [--scenes 48] [--epochs 80]
                                         [--only real|generators|tracks|sizes|real_detector|speed|scale]

``--only`` reruns those tables alone (a few minutes), prints them and writes ``bench/results/<table>.json``;
BENCHMARKS.md comes from a full run only, so its one stamp holds for every table in it.

Datasets: held-out synthetic scenes (a world of ``--scenes`` scenes x 3 keyframes, seed 3; the denoiser trains on the
base classes of its ``synth_train`` scenes only), the real nuScenes keyframe and the real KITTI frames (the denoiser
never saw real data), and every real set in ../shared for the imported tables. Metrics: nuScenes AP / mAP / NDS
through nuscenes-devkit (``hqov3d evaluate``) and pseudo-label quality. About 75 minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from benchmarks_render import render  # bench/ is on the path as a script's folder
from confidence import analyse, proposal_rows, render_confidence
from generators import render_generators, run_generators
from real_data import render_real, run_real
from real_detector import render_real_detector, run_real_detector
from scale_run import render_scale, run_scale
from sizes import render_sizes, run_size_tables
from speed import BEFORE, render_speed, run_speed
from tracks import render_tracks, run_tracks

from hqov3d.classes import NOVEL_CLASSES, NUSCENES_CLASSES
from hqov3d.config import build, parse_overrides
from hqov3d.data import DatasetSpec
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.train import train_denoiser
from hqov3d.pipeline.evaluate import EvaluateConfig, run_evaluate
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.refine import RefineConfig, run_refine
from hqov3d.pipeline.runner import RunOptions
from hqov3d.pipeline.synth import SynthConfig, generate_world

KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist", "Truck")
RUN_KEYS = ("real", "generators", "tracks", "sizes", "real_detector", "speed", "scale")
#: The paper's protocol in its tables: the Appendix's size priors as given (``sizes.mode = fixed``).
PAPER = ["sizes.mode=fixed"]
DENOISERS = {"HQ-OV3D": [], "no-super": ["model.super_category=false"], "direct": ['model.mode="direct"']}


def beside(run: Path) -> Path:
    """Where a run's evaluation goes: next to it (evaluate never writes inside its input)."""
    return run.with_name(run.name + "-eval")


def git_head() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()


def scores(ds, folder, classes, out, split) -> dict:
    rep = run_evaluate(ds, folder, out, EvaluateConfig(classes=tuple(classes), pictures=False), split=split)
    det, q = rep["detection"], rep["quality"]["subsets"]["all"]
    return {"ap": {c: v["ap"] for c, v in det["classes"].items()}, "mAP": det["subsets"]["all"]["mAP"],
            "NDS": det["subsets"]["all"]["NDS"], "mean_bev_iou": q["mean_bev_iou"], "mean_3d_iou": q["mean_3d_iou"],
            "recall_bev@0.5": q["recall_bev@0.5"], "recall_3d@0.5": q["recall_3d@0.5"], "gt": q["gt"],
            "evaluator": det["evaluator"]}


def refine_batch_speed(spec: DatasetSpec, ckpt: Path, n: int = 2000) -> float:
    """Boxes/s refining ``n`` jittered boxes in one frame: the model alone, BEV pass amortised."""
    from hqov3d.denoiser.refiner import Refiner

    refiner = Refiner(ckpt)
    ds = spec.open()
    frame = ds.load_frame(ds.frame_ids()[0])
    noise = np.random.default_rng(0).normal(0, 0.2, (n, 7)) * [1, 1, 0, 0, 0, 0, 0.1]
    boxes = np.repeat(frame.gt_boxes[:1], n, axis=0) + noise
    names = [frame.gt_names[0]] * n
    refiner.refine(frame, boxes[:10], names[:10], np.ones(10))  # warm-up (returns boxes, IoU, score, refined)
    start = time.perf_counter()
    refiner.refine(frame, boxes, names, np.ones(n))
    return n / (time.perf_counter() - start)


def _rerun_only(args: argparse.Namespace, started: float) -> None:
    """``--only real`` / ``generators`` / ``tracks``: those tables alone, printed and written to
    ``bench/results/<table>.json``; BENCHMARKS.md holds one run of everything and is left as it is."""
    with tempfile.TemporaryDirectory() as tmp:
        if args.only == "real":
            tables = {"real": run_real(args.shared, Path(tmp)),
                      "confidence": analyse(proposal_rows(args.shared, Path(tmp)))}
            shown = render_real(tables["real"]) + render_confidence(tables["confidence"])
        elif args.only == "tracks":
            tables = {"tracks": run_tracks(args.shared, Path(tmp))}
            shown = render_tracks(tables["tracks"])
        elif args.only == "sizes":
            tables = {"sizes": run_size_tables(args.shared, Path(tmp))}
            shown = render_sizes(tables["sizes"])
        elif args.only == "real_detector":
            tables = {"real_detector": run_real_detector(args.shared, Path(tmp))}
            shown = render_real_detector(tables["real_detector"])
        elif args.only == "speed":
            tables = {"speed": run_speed(args.shared, Path(tmp), BEFORE)}
            shown = render_speed(tables["speed"])
        elif args.only == "scale":
            tables = {"scale": run_scale(work=Path(tmp) / "scale")}
            shown = render_scale(tables["scale"]).splitlines()
        else:
            tables = {"generators": run_generators(args.shared, Path(tmp))}
            shown = render_generators(tables["generators"])
    out = args.json.with_name(f"{args.only}.json")
    out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "git": git_head(),
                               "minutes": (time.time() - started) / 60, "tables": tables}, indent=1))
    print("\n".join(shown))
    print(f"(written to {out}; BENCHMARKS.md comes from a full run only)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--scenes", type=int, default=48)
    ap.add_argument("--epochs", type=int, default=80)
    ap.add_argument("--json", type=Path, default=Path("bench/results/benchmarks.json"))
    ap.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    ap.add_argument("--only", choices=tuple(RUN_KEYS),
                    help="rerun only these tables; the rest comes from --json")
    args = ap.parse_args()
    started = time.time()
    if args.only:
        _rerun_only(args, started)
        return
    res: dict = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                 f"Python {platform.python_version()}", "command": "python bench/benchmarks.py", "tables": {}}
    demo_info = args.shared / "data" / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl"
    kitti = args.shared / "data" / "kitti"
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        world = work / "world"
        t = time.perf_counter()
        generate_world(world, SynthConfig(scenes=args.scenes, samples_per_scene=3, seed=3, workers=2), progress=False)
        res["synth_seconds"] = time.perf_counter() - t
        datasets = {"synthetic (held-out scenes)": (DatasetSpec(str(world), split="synth_val"), NOVEL_CLASSES,
                                                    "synth_val")}
        if demo_info.exists():
            datasets["real nuScenes keyframe"] = (DatasetSpec(str(demo_info)), NOVEL_CLASSES, None)
        if kitti.exists():
            datasets["real KITTI frames"] = (DatasetSpec(str(kitti)), KITTI_CLASSES, None)

        ckpts = {}
        for name, overrides in DENOISERS.items():
            cfg = build(DenoiserConfig, parse_overrides(["train.lr=0.003", f"train.epochs={args.epochs}"] + overrides))
            t = time.perf_counter()
            summary = train_denoiser(DatasetSpec(str(world), split="synth_train"), cfg, work / f"ck-{name}",
                                     progress=False)
            ckpts[name] = work / f"ck-{name}"
            res.setdefault("training", {})[name] = {
                "seconds": time.perf_counter() - t, "frames": summary.frames, "epochs": args.epochs,
                "steps_per_second": float(np.mean([h["steps_per_second"] for h in summary.history])),
                "final_loss": summary.last_loss}
            print(f"trained {name} in {time.perf_counter() - t:.0f} s", flush=True)

        main_rows, speed, imcv_folders = {}, {}, {}
        for di, (dname, (spec, classes, split)) in enumerate(datasets.items()):
            ds = spec.open()
            rows = {}
            runs = {"Find n' (baseline)": ("baseline", PAPER), "HQ-OV3D* (IMCV)": ("imcv", PAPER),
                    "IMCV, Algorithm 1 merge without the gap test": ("imcv", PAPER + ["localizer.merge_gap=inf"]),
                    "IMCV without cluster merging": ("imcv", PAPER + ["localizer.merge=false"]),
                    "IMCV without selector": ("imcv", PAPER + ["selector.enabled=false"]),
                    "IMCV, sizes from the data (the default)": ("imcv", [])}
            folders = {}
            for row, (method, overrides) in runs.items():
                cfg = build(ProposeConfig, {"classes": list(classes), "method": method,
                                            **parse_overrides(overrides)})
                folder = work / f"d{di}-{len(folders)}"
                summary = run_propose(spec, cfg, folder, progress=False)
                folders[row] = folder
                rows[row] = scores(ds, folder, classes, beside(folder), split)
                if overrides == PAPER:
                    speed.setdefault(dname, {})[method] = summary.mean_ms_per_frame
                elif not overrides:
                    speed[dname]["imcv, sizes from the data"] = summary.mean_ms_per_frame
            for name, label in (("HQ-OV3D", "HQ-OV3D (IMCV + ACA)"), ("no-super", "ACA without super category"),
                                ("direct", "direct-regression refiner")):
                out = work / f"d{di}-ref-{name}"
                summary = run_refine(folders["HQ-OV3D* (IMCV)"], spec, ckpts[name], out, progress=False)
                rows[label] = scores(ds, out, classes, beside(out), split)
                if name == "HQ-OV3D":
                    speed[dname]["refine"] = {"boxes_per_second": summary.boxes_per_second,
                                              **summary.mean_ms_per_frame}
            out = work / f"d{di}-ref-baseline"
            run_refine(folders["Find n' (baseline)"], spec, ckpts["HQ-OV3D"], out, progress=False)
            rows["Find n' + ACA"] = scores(ds, out, classes, beside(out), split)
            main_rows[dname] = rows
            imcv_folders[dname] = folders["HQ-OV3D* (IMCV)"]
            print(f"evaluated {dname}", flush=True)
        res["tables"]["novel"] = main_rows

        spec, classes, split = datasets["synthetic (held-out scenes)"]
        ds = spec.open()
        sweep = {}
        for w in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0):
            out = work / f"sweep-{w}"
            run_refine(imcv_folders["synthetic (held-out scenes)"], spec, ckpts["HQ-OV3D"], out,
                       RefineConfig(iou_weight=w), progress=False)
            sweep[f"{w:.1f}"] = scores(ds, out, classes, beside(out), split)
        res["tables"]["confidence_sweep"] = sweep

        t_sweep = {}
        for t0, steps in ((50, 1), (100, 1), (150, 2), (300, 3), (500, 4)):
            out = work / f"tstart-{t0}"
            run_refine(imcv_folders["synthetic (held-out scenes)"], spec, ckpts["HQ-OV3D"], out,
                       RefineConfig(t_start=t0, steps=steps), progress=False)
            t_sweep[f"{t0}/{steps}"] = scores(ds, out, classes, beside(out), split)
        res["tables"]["t_start_sweep"] = t_sweep
        speed["refine_batch_boxes_per_second"] = refine_batch_speed(spec, ckpts["HQ-OV3D"])
        scaling = {}
        for workers in (1, 2):
            out = work / f"workers-{workers}"
            summary = run_propose(DatasetSpec(str(world)), ProposeConfig(classes=NUSCENES_CLASSES), out,
                                  RunOptions(workers=workers), progress=False)
            scaling[str(workers)] = {"frames": summary.processed, "wall_seconds": summary.wall_seconds,
                                     "frames_per_second": summary.frames_per_second}
        speed["workers"] = scaling

        table2 = {}
        for di, dname in enumerate(d for d in datasets if d != "real KITTI frames"):
            spec, _, split = datasets[dname]
            ds = spec.open()
            table2[dname] = {}
            for method, label in (("baseline", "Find n'"), ("imcv", "HQ-OV3D (IMCV)")):
                out = work / f"t2-{di}-{method}"
                run_propose(spec, build(ProposeConfig, {"classes": list(NUSCENES_CLASSES), "method": method,
                                                        **parse_overrides(PAPER)}), out, progress=False)
                table2[dname][label] = scores(ds, out, NUSCENES_CLASSES, beside(out), split)
        res["tables"]["all_ten_novel"] = table2

        sweeps_world = work / "sweeps"
        generate_world(sweeps_world, SynthConfig(scenes=2, samples_per_scene=3, sweeps_per_sample=9, seed=5),
                       progress=False)
        run_propose(DatasetSpec(str(sweeps_world)), ProposeConfig(), work / "warm-up", progress=False)
        growth = {}
        for n in (1, 3, 10):
            out = work / f"sw-{n}"
            summary = run_propose(DatasetSpec(str(sweeps_world), sweeps=n), ProposeConfig(), out, progress=False)
            frame = DatasetSpec(str(sweeps_world), sweeps=n).open()
            pts = np.mean([len(frame.load_frame(f).points) for f in frame.frame_ids()])
            growth[f"{n} sweeps"] = {"points_per_frame": float(pts), **summary.mean_ms_per_frame}
        for n_classes, cls in ((1, ("car",)), (4, NOVEL_CLASSES), (10, NUSCENES_CLASSES)):
            out = work / f"dets-{n_classes}"
            summary = run_propose(datasets["synthetic (held-out scenes)"][0], ProposeConfig(classes=cls), out,
                                  progress=False)
            growth[f"{n_classes} classes"] = {"detections_per_frame": summary.detections / summary.frames,
                                              **summary.mean_ms_per_frame}
        speed["growth"] = growth
        speed["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        res["speed"] = speed
        res["tables"]["real"] = run_real(args.shared, work / "real")
        res["tables"]["generators"] = run_generators(args.shared, work / "generators")
        res["tables"]["tracks"] = run_tracks(args.shared, work / "tracks")
        res["tables"]["confidence"] = analyse(proposal_rows(args.shared, work / "real"))
        res["tables"]["sizes"] = run_size_tables(args.shared, work / "sizes")
        res["tables"]["real_detector"] = run_real_detector(args.shared, work / "real_detector")
        res["tables"]["speed"] = run_speed(args.shared, work / "speed", BEFORE)
        # the trainval estimate from this run's 10-sweep frame
        res["tables"]["scale"] = run_scale(work=work / "scale", frame_ms=growth["10 sweeps"]["total"])
    res["total_minutes"] = (time.time() - started) / 60
    res["git"] = git_head()
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    args.markdown.write_text(render(res))
    print(render(res))


if __name__ == "__main__":
    main()
