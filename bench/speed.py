"""IMCV's stage times before and after a change, on every shared set, with the boxes compared: same records?

    .venv/bin/python bench/speed.py [--before REV] [--shared ../shared] [--repeat 3]
                                    [--out bench/results/speed.json]

``--before REV`` (default ``3d849c1``, the code before issue 25) is unpacked with ``git archive`` into a temporary
folder; each version runs in its own fresh process (``PYTHONPATH`` points at its code, one BLAS thread: the targets
are per core), the two take turns per case. Per case: one untimed run (imports, first calls), then ``--repeat`` runs;
each stage is the median over runs of the per-frame mean of what ``propose`` records (``timings_ms``). Every box,
name and score of the last run is compared between the versions: "identical" means equal floats, not close ones.

First call: a fresh ``python -m hqov3d.cli propose DATA --limit 1`` per version and dataset, wall time of the whole
process (what a user proposing one frame waits), and the same command's ``-X importtime`` top imports.

Cases: the real KITTI object frames, KITTI tracking 0000, the nuScenes keyframe (novel classes and all ten), the
Argoverse log, the synthetic novel frames (the held-out scenes of a world of 12 scenes x 3 keyframes, seed 3) and
ten merged nuScenes-like sweeps (a synthetic world with 9 sweeps before each keyframe, seed 5). No assertions:
timings are machine-dependent; compare the two columns of one run.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The code before issue 25's batching.
BEFORE = "3d849c1"
NUSCENES = "nuscenes_demo/n015-2018-07-24-11-22-45+0800.pkl"
ALL_TEN = ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle",
           "traffic_cone", "barrier")
STAGES = ("load", "seeker", "ground", "localizer", "selector", "nms", "total")
#: loc + sel targets of issue 25 (ms per frame, one core), by case
TARGETS = {"KITTI object": 40.0, "KITTI tracking 0000": 40.0, "nuScenes keyframe (novel)": 15.0,
           "synthetic novel": 15.0}


def cases(shared: Path, work: Path) -> dict[str, tuple[str, dict, str | None]]:
    """name -> (dataset path, DatasetSpec keywords, classes or None for the dataset's default)."""
    data = shared / "data"
    return {"KITTI object": (str(data / "kitti"), {}, "Car,Pedestrian,Cyclist,Truck"),
            "KITTI tracking 0000": (str(data / "kitti_tracking"), {}, "Car,Van,Pedestrian,Cyclist"),
            "nuScenes keyframe (novel)": (str(data / NUSCENES), {}, None),
            "nuScenes keyframe (all ten)": (str(data / NUSCENES), {}, ",".join(ALL_TEN)),
            "Argoverse log": (str(data / "argoverse1"), {}, None),
            "synthetic novel": (str(work / "world"), {"split": "synth_val"}, None),
            "10 synthetic sweeps": (str(work / "sweeps"), {"sweeps": 10}, None)}


def make_worlds(work: Path) -> None:
    from hqov3d.pipeline.synth import SynthConfig, generate_world

    generate_world(work / "world", SynthConfig(scenes=12, samples_per_scene=3, seed=3), progress=False)
    generate_world(work / "sweeps", SynthConfig(scenes=2, samples_per_scene=3, sweeps_per_sample=9, seed=5),
                   progress=False)


def child(path: str, spec_kw: str, classes: str, repeat: int, out: str) -> None:
    """In a fresh process of one version: the stage times and the boxes of one case (JSON into ``out``)."""
    import hqov3d
    from hqov3d.data import DatasetSpec
    from hqov3d.data.records import read_records
    from hqov3d.pipeline.propose import ProposeConfig, run_propose
    from hqov3d.pipeline.runner import RunOptions
    from hqov3d.seeker import SeekerConfig

    kw = {} if classes == "-" else {"classes": tuple(classes.split(","))}
    cfg = ProposeConfig(method="imcv", seeker=SeekerConfig(seeker="gt2d"), **kw)
    per_run, boxes, cpu = [], {}, []
    for i in range(repeat + 1):  # the first run pays imports and first calls: not timed
        used = resource.getrusage(resource.RUSAGE_SELF)
        with tempfile.TemporaryDirectory() as tmp:
            run_propose(DatasetSpec(path, **json.loads(spec_kw)), cfg, Path(tmp) / "out", RunOptions(), progress=False)
            records = read_records(Path(tmp) / "out")
        frames = [r.timings_ms for r in records.values()]
        now = resource.getrusage(resource.RUSAGE_SELF)
        cpu.append((now.ru_utime + now.ru_stime - used.ru_utime - used.ru_stime) * 1e3 / max(len(frames), 1))
        if i:
            per_run.append({s: statistics.fmean(f.get(s, 0.0) for f in frames) for s in STAGES})
        boxes = {fid: [[*map(float, p.box), p.name, float(p.score)] for p in r.proposals]
                 for fid, r in sorted(records.items())}
    Path(out).write_text(json.dumps({"code": hqov3d.__file__, "frames": len(boxes), "runs": per_run,
                                     "ms_per_frame": {s: statistics.median(r[s] for r in per_run) for s in STAGES},
                                     "cpu_ms_per_frame": statistics.median(cpu[1:]),
                                     "detections_boxes": sum(len(b) for b in boxes.values()), "boxes": boxes}))


def _env(code: Path) -> dict:
    """A child's environment: its version's code first, one BLAS / OpenMP thread (set here, not at import, so a
    script importing this module keeps its own threads)."""
    return {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1"}


def run_case(code: Path, case: tuple[str, dict, str | None], repeat: int, work: Path) -> dict:
    path, spec_kw, classes = case
    out = work / f"case-{time.monotonic_ns()}.json"
    subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", path, json.dumps(spec_kw),
                    classes or "-", str(repeat), str(out)], env=_env(code), cwd=work, check=True)
    return json.loads(out.read_text())


def first_call(code: Path, path: str, classes: str | None, work: Path) -> dict:
    """Wall ms of a fresh ``hqov3d propose DATA --limit 1`` process, and its slowest top-level imports."""
    out = work / f"first-{time.monotonic_ns()}"
    cmd = [sys.executable, "-X", "importtime", "-m", "hqov3d.cli", "propose", path, "--seeker", "gt2d",
           "--limit", "1", "--out", str(out)] + (["--classes", classes] if classes else [])
    start = time.perf_counter()
    proc = subprocess.run(cmd, env=_env(code), cwd=code, capture_output=True, text=True, check=True)
    wall = (time.perf_counter() - start) * 1e3
    imports = []
    for line in proc.stderr.splitlines():
        parts = line.split("|")
        if line.startswith("import time:") and len(parts) == 3 and parts[1].strip().isdigit():
            name = parts[2].rstrip()
            if len(name) - len(name.lstrip()) <= 1:  # imported by hqov3d itself, not by another package
                imports.append((int(parts[1]) / 1e3, name.strip()))
    return {"wall_ms": wall, "top_imports_ms": sorted(imports, reverse=True)[:6]}


def unpack(rev: str, into: Path) -> Path:
    into.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def render_speed(res: dict) -> list[str]:
    """Markdown of :func:`run_speed`'s result (a BENCHMARKS.md section)."""
    lines = ["## IMCV per frame before and after batching (issue 25)", "",
             f"`python bench/speed.py --before {res['before']}` (also run by `bench/benchmarks.py`). ms per frame "
             f"by stage, before ({res['before']}) and after ({res['after']}), GT2D seeker, IMCV defaults, one core; "
             f"median of {res['repeat']} runs. Identical: every box, name and score equal.", "",
             "| set | frames | boxes | localizer before / after | selector before / after | loc + sel before / after "
             "| target | total before / after | identical |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, c in res["cases"].items():
        b, a = c["before"]["ms_per_frame"], c["after"]["ms_per_frame"]
        ls_b, ls_a = b["localizer"] + b["selector"], a["localizer"] + a["selector"]
        target = TARGETS.get(name)
        lines.append(f"| {name} | {c['after']['frames']} | {c['after']['detections_boxes']} | {b['localizer']:.1f} / "
                     f"{a['localizer']:.1f} | {b['selector']:.1f} / {a['selector']:.1f} | {ls_b:.1f} / {ls_a:.1f} "
                     f"({ls_b / max(ls_a, 1e-9):.2f}x) | {'' if target is None else f'<= {target:.0f}'} | "
                     f"{b['total']:.1f} / {a['total']:.1f} | {'yes' if c['identical'] else 'NO'} |")
    lines += ["", "First call: a fresh `hqov3d propose DATA --limit 1` process, wall ms (imports, reading, one frame, "
              "writing):", "", "| data | before | after | slowest imports after (ms) |", "| --- | --- | --- | --- |"]
    for name, f in res["first_call"].items():
        top = ", ".join(f"{m} {ms:.0f}" for ms, m in f["after"]["top_imports_ms"][:4])
        lines.append(f"| {name} | {f['before']['wall_ms']:.0f} | {f['after']['wall_ms']:.0f} | {top} |")
    return lines + [""]


def run_speed(shared: Path, work: Path, before_rev: str = BEFORE, repeat: int = 3,
              chosen: set[str] | None = None) -> dict:
    """Every case in both versions, and the first-call times (see the module docstring)."""
    shared = shared.resolve()  # the children run in other folders
    before = unpack(before_rev, work / "before")
    make_worlds(work)
    res = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
           "python": platform.python_version(), "before": before_rev, "repeat": repeat,
           "after": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                   text=True).stdout.strip(), "cases": {}, "first_call": {}}
    for name, case in cases(shared, work).items():
        if chosen is not None and name not in chosen:
            continue
        if not Path(case[0]).exists():
            print(f"skipping {name}: {case[0]} not found")
            continue
        runs = {"before": run_case(before, case, repeat, work), "after": run_case(ROOT, case, repeat, work)}
        res["cases"][name] = {**runs, "identical": runs["before"]["boxes"] == runs["after"]["boxes"]}
        for side in runs.values():
            del side["boxes"]
        b, a = (runs[side]["ms_per_frame"] for side in ("before", "after"))
        print(f"{name}: loc+sel {b['localizer'] + b['selector']:.1f} -> {a['localizer'] + a['selector']:.1f} ms, "
              f"identical {res['cases'][name]['identical']}", flush=True)
    for name, path, classes in (("KITTI object", "kitti", "Car,Pedestrian,Cyclist,Truck"),
                                ("nuScenes keyframe", NUSCENES, None)):
        if (shared / "data" / path).exists():
            res["first_call"][name] = {side: first_call(code, str(shared / "data" / path), classes, work)
                                       for side, code in (("before", before), ("after", ROOT))}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", default=BEFORE)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", ROOT.parent / "shared")))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench/results/speed.json")
    ap.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child[:3], int(args.child[3]), args.child[4])
        return
    with tempfile.TemporaryDirectory() as tmp:
        res = run_speed(args.shared, Path(tmp), args.before, args.repeat,
                        None if args.cases is None else set(args.cases.split(",")))
    res["command"] = "python bench/speed.py " + " ".join(sys.argv[1:])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print("\n".join(render_speed(res)))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
