"""Regenerate BENCHMARKS.md and bench/results/benchmarks.json: paper-shaped quality tables, ablations, the
confidence-weight sweep, IMCV with all ten classes novel, and speed.

    .venv/bin/python bench/benchmarks.py [--shared ../shared] [--scenes 48] [--epochs 80]
                                         [--only real|generators|tracks]

(``--only real`` also refits and checks the proposal confidence, ``bench/confidence.py``; ``--only generators`` reruns
the "Box generators side by side" tables of ``bench/generators.py``, two minutes; ``--only tracks`` the track-level
table of ``bench/tracks.py``, two minutes.)

Everything uses GT2D boxes, the same boxes for every row. Datasets: held-out synthetic scenes (a world of
``--scenes`` scenes x 3 keyframes, seed 3; the denoiser trains on the base classes of its ``synth_train`` scenes
only), the real nuScenes keyframe and the real KITTI frames (the denoiser never saw real data); and the "Real data"
tables of ``bench/real_data.py`` (baseline vs IMCV on every real set in ../shared) and the generator tables of
``bench/generators.py`` (the official Find n', its ray variant, IMCV with and without the continuous fit). Runs ~30
minutes on 2 cores;
``--only real`` reruns just the real-data tables (a minute or two) and keeps the rest of the last run's JSON. Metrics:
nuScenes AP / mAP / NDS through nuscenes-devkit (``hqov3d evaluate``) and pseudo-label quality.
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
from confidence import analyse, proposal_rows, render_confidence  # bench/ is on the path as a script's folder
from generators import render_generators, run_generators
from real_data import render_real, run_real
from tracks import render_tracks, run_tracks

from hqov3d.classes import NOVEL_CLASSES, NUSCENES_CLASSES
from hqov3d.config import build, parse_overrides
from hqov3d.data import DatasetSpec
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.train import train_denoiser
from hqov3d.evaluation.report import evaluate
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.refine import RefineConfig, run_refine
from hqov3d.pipeline.synth import SynthConfig, generate_world

KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist", "Truck")
RUN_KEYS = {"real": "real_data_run", "generators": "generators_run", "tracks": "tracks_run"}
DENOISERS = {"HQ-OV3D": [], "no-super": ["model.super_category=false"], "direct": ['model.mode="direct"']}


def beside(run: Path) -> Path:
    """Where a run's evaluation goes: next to it (evaluate never writes inside its input)."""
    return run.with_name(run.name + "-eval")


def scores(ds, folder, classes, out, split) -> dict:
    rep = evaluate(ds, folder, list(classes), out, split=split, pictures=False)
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
    """``--only real`` / ``--only generators``: those tables again, into the last run's JSON, and re-render."""
    res = json.loads(args.json.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        if args.only == "real":
            res["tables"]["real"] = run_real(args.shared, Path(tmp))
            res["tables"]["confidence"] = analyse(proposal_rows(args.shared, Path(tmp)))
            shown = render_real(res["tables"]["real"])
        elif args.only == "tracks":
            res["tables"]["tracks"] = run_tracks(args.shared, Path(tmp))
            shown = render_tracks(res["tables"]["tracks"])
        else:
            res["tables"]["generators"] = run_generators(args.shared, Path(tmp))
            shown = render_generators(res["tables"]["generators"])
    res[RUN_KEYS[args.only]] = {"date": time.strftime("%Y-%m-%d"), "minutes": (time.time() - started) / 60,
                                "git": _git()}
    args.json.write_text(json.dumps(res, indent=1))
    args.markdown.write_text(render(res))
    print("\n".join(shown))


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
                "seconds": time.perf_counter() - t, "frames": summary["frames"], "epochs": args.epochs,
                "steps_per_second": float(np.mean([h["steps_per_second"] for h in summary["history"]])),
                "final_loss": summary["history"][-1]["loss"]}
            print(f"trained {name} in {time.perf_counter() - t:.0f} s", flush=True)

        main_rows, speed, imcv_folders = {}, {}, {}
        for di, (dname, (spec, classes, split)) in enumerate(datasets.items()):
            ds = spec.open()
            rows = {}
            runs = {"Find n' (baseline)": ("baseline", []), "HQ-OV3D* (IMCV)": ("imcv", []),
                    "IMCV, Algorithm 1 merge without the gap test": ("imcv", ["localizer.merge_gap=inf"]),
                    "IMCV without cluster merging": ("imcv", ["localizer.merge=false"]),
                    "IMCV without selector": ("imcv", ["selector.enabled=false"])}
            folders = {}
            for row, (method, overrides) in runs.items():
                cfg = build(ProposeConfig, {"classes": list(classes), "method": method,
                                            **parse_overrides(overrides)})
                folder = work / f"d{di}-{len(folders)}"
                summary = run_propose(spec, cfg, folder, progress=False)
                folders[row] = folder
                rows[row] = scores(ds, folder, classes, beside(folder), split)
                if not overrides:
                    speed.setdefault(dname, {})[method] = summary["mean_ms_per_frame"]
            for name, label in (("HQ-OV3D", "HQ-OV3D (IMCV + ACA)"), ("no-super", "ACA without super category"),
                                ("direct", "direct-regression refiner")):
                out = work / f"d{di}-ref-{name}"
                summary = run_refine(folders["HQ-OV3D* (IMCV)"], spec, ckpts[name], out, progress=False)
                rows[label] = scores(ds, out, classes, beside(out), split)
                if name == "HQ-OV3D":
                    speed[dname]["refine"] = {"boxes_per_second": summary["boxes_per_second"],
                                              **summary["mean_ms_per_frame"]}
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
                                  workers=workers, progress=False)
            scaling[str(workers)] = {"frames": summary["processed"], "wall_seconds": summary["wall_seconds"],
                                     "frames_per_second": summary["frames_per_second"]}
        speed["workers"] = scaling

        table2 = {}
        for di, dname in enumerate(d for d in datasets if d != "real KITTI frames"):
            spec, _, split = datasets[dname]
            ds = spec.open()
            table2[dname] = {}
            for method, label in (("baseline", "Find n'"), ("imcv", "HQ-OV3D (IMCV)")):
                out = work / f"t2-{di}-{method}"
                run_propose(spec, ProposeConfig(classes=NUSCENES_CLASSES, method=method), out, progress=False)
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
            growth[f"{n} sweeps"] = {"points_per_frame": float(pts), **summary["mean_ms_per_frame"]}
        for n_classes, cls in ((1, ("car",)), (4, NOVEL_CLASSES), (10, NUSCENES_CLASSES)):
            out = work / f"dets-{n_classes}"
            summary = run_propose(datasets["synthetic (held-out scenes)"][0], ProposeConfig(classes=cls), out,
                                  progress=False)
            growth[f"{n_classes} classes"] = {"detections_per_frame": summary["detections"] / summary["frames"],
                                              **summary["mean_ms_per_frame"]}
        speed["growth"] = growth
        speed["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        res["speed"] = speed
        res["tables"]["real"] = run_real(args.shared, work / "real")
        res["tables"]["generators"] = run_generators(args.shared, work / "generators")
        res["tables"]["tracks"] = run_tracks(args.shared, work / "tracks")
        res["tables"]["confidence"] = analyse(proposal_rows(args.shared, work / "real"))
    res["total_minutes"] = (time.time() - started) / 60
    res["git"] = _git()
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    args.markdown.write_text(render(res))
    print(render(res))


def _tracking_ms(res: dict) -> float:
    """ms per frame of ``track`` on the synthetic scenes of the track-level table (0 before that table existed)."""
    sets = res["tables"].get("tracks", {})
    rows = next((s["rows"] for name, s in sets.items() if name.startswith("synthetic")), {})
    return float(rows.get("track-level", {}).get("ms_per_frame", {}).get("tracking", 0.0))


def _git() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()


def _f(v, d=3):
    return "-" if v is None else f"{v:.{d}f}"


def render(res: dict) -> str:
    L = ["# Benchmarks", "",
         f"Generated by `{res['command']}` on {res['date']} ({res['machine']}, commit {res['git']}; "
         f"{res['total_minutes']:.0f} minutes). Numbers from one run; compare rows, not machines. Raw numbers: "
         "`bench/results/benchmarks.json`. All rows use the same GT2D boxes (ground-truth 3D boxes projected into "
         "the cameras, or KITTI's 2D labels). The denoiser trained on the base classes of the synthetic training "
         "scenes only; it never saw novel classes or real data.", ""]
    tr = res["training"]["HQ-OV3D"]
    L += [f"Denoiser training: {tr['frames']} frames, {tr['epochs']} epochs, {tr['seconds'] / 60:.1f} min "
          f"({tr['steps_per_second']:.1f} steps/s, 4 frames per step).", ""]
    for dname, rows in res["tables"]["novel"].items():
        first = next(iter(rows.values()))
        classes = list(first["ap"])
        L += [f"## Novel classes: {dname}", "",
              f"AP per class, mAP and NDS ({first['evaluator']}); {first['gt']} novel GT boxes.", "",
              "| method | " + " | ".join(classes)
              + " | mAP | NDS | mean BEV IoU | mean 3D IoU | R BEV@0.5 | R 3D@0.5 |",
              "| --- " * (len(classes) + 7) + "|"]
        for row, s in rows.items():
            L.append(f"| {row} | " + " | ".join(_f(s["ap"][c]) for c in classes) + f" | {_f(s['mAP'])} | "
                     f"{_f(s['NDS'])} | {_f(s['mean_bev_iou'])} | {_f(s['mean_3d_iou'])} | {_f(s['recall_bev@0.5'])} | "
                     f"{_f(s['recall_3d@0.5'])} |")
        base, star, full = rows["Find n' (baseline)"], rows["HQ-OV3D* (IMCV)"], rows["HQ-OV3D (IMCV + ACA)"]
        ratio = lambda a, b: f"{a / b:.2f}x" if b else "-"  # noqa: E731
        L += ["", f"Novel mAP: HQ-OV3D {_f(full['mAP'])} vs HQ-OV3D* {_f(star['mAP'])} vs Find n' {_f(base['mAP'])} "
              f"(HQ-OV3D / Find n' = {ratio(full['mAP'], base['mAP'])}, HQ-OV3D* / Find n' = "
              f"{ratio(star['mAP'], base['mAP'])}).", ""]
    L += ["## Confidence weights (synthetic, HQ-OV3D)", "",
          "score = w_IoU * predicted IoU + (1 - w_IoU) * 2D score. With GT2D every 2D score is 1, so w_IoU = 0 ranks "
          "all boxes alike (the paper's sweep used GroundingDINO scores).", "",
          "| w_IoU | w_2D | novel mAP | NDS |", "| --- | --- | --- | --- |"]
    for w, s in res["tables"]["confidence_sweep"].items():
        L.append(f"| {w} | {1 - float(w):.1f} | {_f(s['mAP'])} | {_f(s['NDS'])} |")
    L += ["", "## DDIM start step and steps (synthetic, HQ-OV3D; default 150 / 2)", "",
          "| t_start / steps | novel mAP | NDS | mean 3D IoU | R BEV@0.5 | R 3D@0.5 |",
          "| --- | --- | --- | --- | --- | --- |"]
    for k, s in res["tables"]["t_start_sweep"].items():
        L.append(f"| {k} | {_f(s['mAP'])} | {_f(s['NDS'])} | {_f(s['mean_3d_iou'])} | {_f(s['recall_bev@0.5'])} | "
                 f"{_f(s['recall_3d@0.5'])} |")
    for dname, rows in res["tables"]["all_ten_novel"].items():
        classes = list(next(iter(rows.values()))["ap"])
        L += ["", f"## All ten classes novel (paper Table 2): {dname}", "",
              "| method | " + " | ".join(c[:5] for c in classes) + " | mAP | NDS | R BEV@0.5 |",
              "| --- " * (len(classes) + 4) + "|"]
        for row, s in rows.items():
            L.append(f"| {row} | " + " | ".join(_f(s["ap"][c], 2) for c in classes) + f" | {_f(s['mAP'])} | "
                     f"{_f(s['NDS'])} | {_f(s['recall_bev@0.5'])} |")
    sp = res["speed"]
    L += ["", "## Speed (2D detector excluded: GT2D)", "", "ms per frame by stage, novel classes:", "",
          "| data | method | load | ground | localizer | selector | baseline | fusion/NMS | total |",
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for dname in res["tables"]["novel"]:
        for method in ("baseline", "imcv"):
            t = sp[dname][method]
            L.append(f"| {dname} | {method} | " + " | ".join(_f(t.get(k, 0.0), 1) for k in
                     ("load", "ground", "localizer", "selector", "baseline", "nms", "total")) + " |")
        r = sp[dname]["refine"]
        L.append(f"| {dname} | ACA refine | {_f(r.get('load', 0.0), 1)} | | | | | | {_f(r.get('total', 0.0), 1)} "
                 f"({_f(r['boxes_per_second'], 0)} boxes/s end to end) |")
    L += ["", "Growth with points per frame (LiDAR sweeps merged) and detections per frame (synthetic):", "",
          "| setting | points or detections per frame | ground | localizer | selector | total ms |",
          "| --- | --- | --- | --- | --- | --- |"]
    for k, g in sp["growth"].items():
        n = g.get("points_per_frame", g.get("detections_per_frame"))
        L.append(f"| {k} | {_f(n, 0 if 'points_per_frame' in g else 1)} | {_f(g.get('ground'), 1)} | "
                 f"{_f(g.get('localizer'), 1)} | {_f(g.get('selector'), 1)} | {_f(g.get('total'), 1)} |")
    L += ["", f"Refinement, model alone (2,000 boxes in one frame, BEV pass amortised): "
          f"{sp['refine_batch_boxes_per_second']:.0f} boxes/s. End to end the per-frame BEV raster + CNN dominates "
          "at a few novel boxes per frame.", ""]
    L += ["## Scaling out", "", "Local worker processes (`hqov3d propose --workers N`, process start included), every "
          "synthetic frame, all ten classes:", "", "| workers | frames | wall s | frames/s |",
          "| --- | --- | --- | --- |"]
    for w, g in sp["workers"].items():
        L.append(f"| {w} | {g['frames']} | {_f(g['wall_seconds'], 1)} | {_f(g['frames_per_second'], 2)} |")
    ten = sp["growth"]["10 sweeps"]["total"]
    ref = sp["real nuScenes keyframe"]["refine"].get("total", 0.0) if "real nuScenes keyframe" in sp else 0.0
    track = _tracking_ms(res)
    per_frame = (ten + ref + track) / 1e3
    L += ["", f"Estimate for nuScenes trainval (28,130 keyframes, 10 sweeps merged, novel classes): "
          f"{_f(ten, 0)} ms propose (10-sweep row above) + {_f(ref, 0)} ms refine (real keyframe) + "
          f"{_f(track, 0)} ms `track` (association + consensus + reselection, synthetic all-ten row of the "
          "track-level table, which has more objects per frame than the novel classes) = "
          f"{per_frame:.2f} s per frame per core, so about {28130 * per_frame / 3600:.1f} core-hours: "
          f"{28130 * per_frame / 3600 / 2:.1f} h on one 2-core machine, "
          f"{28130 * per_frame / 3600 / 16:.2f} h on one 16-core machine, "
          f"{28130 * per_frame / 3600 / (16 * 8):.2f} h on 8 such machines with `--backend ray` "
          "(frames are independent, and so are `track`'s scenes: `--workers`; add the 2D detector's time, which "
          "dominates on a GPU-less machine).", ""]
    L += [f"Peak memory of the whole benchmark process: {sp['peak_memory_mb']:.0f} MB.", ""]
    for table, run_key, what, draw in (("real", "real_data_run", "real-data", render_real),
                                       ("generators", "generators_run", "generator", render_generators),
                                       ("tracks", "tracks_run", "track-level", render_tracks)):
        if table not in res["tables"]:
            continue
        run = res.get(run_key)
        if run:
            L += [f"(The {what} tables below were regenerated on {run['date']} at commit {run['git']} with "
                  f"`python bench/benchmarks.py --only {table}`, {run['minutes']:.1f} minutes.)", ""]
        L += draw(res["tables"][table])
    if "confidence" in res["tables"]:
        L += render_confidence(res["tables"]["confidence"])
    aca = Path(__file__).parent / "results" / "aca_real.json"
    if aca.is_file():  # bench/aca_real.py's own run (about 20 minutes), not repeated here
        from aca_real import render as render_aca

        run = json.loads(aca.read_text())
        L += render_aca(run) + [f"(From `bench/results/aca_real.json`, {run['date']}, commit {run.get('git')}.)", ""]
    return "\n".join(L)


if __name__ == "__main__":
    main()
