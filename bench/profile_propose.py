"""Where ``propose --seeker gt2d --method imcv`` spends its time: stage ms per frame, top functions, first-call warm-up.

    .venv/bin/python bench/profile_propose.py [--shared ../shared] [--repeat 3] [--top 15]
                                              [--cases kitti,kitti-tracking,nuscenes-novel,nuscenes-all10]
                                              [--out bench/results/profile_propose.json]

Per case (the real KITTI object frames and KITTI tracking frames with Car, Van, Pedestrian, Cyclist; the
real nuScenes keyframe with the paper's novel classes and with all ten): one untimed run (imports, first calls),
then ``--repeat`` runs whose per-stage ``timings_ms`` (what ``propose`` records per frame) are averaged over frames;
the table shows the median over runs. One more run under cProfile gives the top functions by own time and the
cumulative time of the localizer's pieces (cProfile inflates Python-heavy code; compare its rows with each other,
not with the stage table). Warm-up: a fresh interpreter per dataset imports ``hqov3d.pipeline.propose`` and runs
propose twice on the first frame; the first run minus the second is what a user with one frame pays once.
Thread pools are pinned to one thread (``OMP_NUM_THREADS`` etc., unless set) since the targets are per core.
No assertions: timings are machine-dependent; compare rows within one run.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import pstats  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist", "Truck")
TRACKING_CLASSES = ("Car", "Van", "Pedestrian", "Cyclist")
NUSCENES_PKL = "nuscenes_demo/n015-2018-07-24-11-22-45+0800.pkl"
STAGES = ("load", "seeker", "ground", "localizer", "selector", "nms", "total")
#: cumulative time of these functions (name as cProfile reports it: file suffix, function)
WATCH = (("localizer/localizer.py", "localize"), ("localizer/localizer.py", "cluster_candidates"),
         ("localizer/dbscan.py", "eps_components"), ("localizer/localizer.py", "merge_clusters"),
         ("localizer/localizer.py", "geometry_scores"), ("localizer/localizer.py", "projected_iou"),
         ("localizer/fit.py", "fit_box"), ("localizer/fit.py", "_hull_points"),
         ("localizer/ground.py", "fit"), ("selector/selector.py", "select"),
         ("selector/selector.py", "candidate_boxes"), ("selector/continuous.py", "fit_many"),
         ("selector/fit_terms.py", "fit_terms"), ("geometry/projection.py", "project_boxes"),
         ("selector/views.py", "fuse_views"), ("generators/imcv.py", "_localize"),
         ("generators/imcv.py", "_finish"))


def cases(data: Path) -> dict[str, tuple[str, tuple[str, ...] | None]]:
    from hqov3d.classes import NUSCENES_CLASSES

    return {"kitti": (str(data / "kitti"), KITTI_CLASSES),
            "kitti-tracking": (str(data / "kitti_tracking"), TRACKING_CLASSES),
            "nuscenes-novel": (str(data / NUSCENES_PKL), None),
            "nuscenes-all10": (str(data / NUSCENES_PKL), NUSCENES_CLASSES)}


def _config(classes):
    from hqov3d.pipeline.propose import ProposeConfig
    from hqov3d.seeker import SeekerConfig

    kw = {} if classes is None else {"classes": classes}
    return ProposeConfig(method="imcv", seeker=SeekerConfig(seeker="gt2d"), **kw)


def _run(path: str, classes, limit: int | None = None) -> tuple[dict, list[dict], float]:
    """One propose run into a fresh folder: (summary, per-frame timings, wall ms)."""
    from hqov3d.data import DatasetSpec
    from hqov3d.data.records import read_records
    from hqov3d.pipeline.propose import run_propose
    from hqov3d.pipeline.runner import RunOptions

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        summary = run_propose(DatasetSpec(path), _config(classes), Path(tmp) / "out", RunOptions(limit=limit),
                              progress=False)
        wall = (time.perf_counter() - start) * 1e3
        frames = [rec.timings_ms for rec in read_records(Path(tmp) / "out").values()]
    return summary, frames, wall


def _short(func: tuple[str, int, str]) -> str:
    file, line, name = func
    if file == "~":
        return name
    parts = Path(file).parts
    for anchor in ("hqov3d", "sklearn", "scipy", "numpy"):
        if anchor in parts:
            return "/".join(parts[parts.index(anchor):]) + f":{line}({name})"
    return f"{Path(file).name}:{line}({name})"


def profile_case(path: str, classes, repeat: int, top: int) -> dict:
    _run(path, classes)  # imports and first calls
    runs = [_run(path, classes) for _ in range(repeat)]
    frames = runs[0][0].frames
    per_run = [{s: statistics.fmean(f.get(s, 0.0) for f in fr) for s in STAGES} for _, fr, _ in runs]
    stages = {s: statistics.median(r[s] for r in per_run) for s in STAGES}
    prof = cProfile.Profile()
    prof.enable()
    _run(path, classes)
    prof.disable()
    st = pstats.Stats(prof)
    rows = [(f, v[2], v[3], v[1]) for f, v in st.stats.items()]  # func, tottime, cumtime, calls
    own = sorted(rows, key=lambda r: -r[1])[:top]
    watch = {}
    for f, _tt, ct, calls in rows:
        for suffix, name in WATCH:
            if f[0].endswith(suffix) and f[2] == name:
                key = f"{suffix}:{name}"
                prev = watch.get(key, (0.0, 0))
                watch[key] = (prev[0] + ct, prev[1] + calls)
    summary = runs[0][0]
    return {"frames": frames, "detections": summary.detections, "proposals": summary.proposals,
            "ms_per_frame": stages, "ms_per_frame_runs": per_run,
            "profile_top_own": [{"function": _short(f), "own_ms_per_frame": tt * 1e3 / frames,
                                 "cum_ms_per_frame": ct * 1e3 / frames, "calls": calls} for f, tt, ct, calls in own],
            "profile_watch": {k: {"cum_ms_per_frame": ct * 1e3 / frames, "calls": calls}
                              for k, (ct, calls) in sorted(watch.items(), key=lambda kv: -kv[1][0])}}


def warmup_child(path: str, classes: str) -> None:
    """In a fresh interpreter: import time, then propose on the first frame twice (prints JSON)."""
    start = time.perf_counter()
    import hqov3d.pipeline.propose  # noqa: F401

    imported = (time.perf_counter() - start) * 1e3
    cls = None if classes == "-" else tuple(classes.split(","))
    _, first, wall1 = _run(path, cls, limit=1)
    _, second, wall2 = _run(path, cls, limit=1)
    mods = sorted(m for m in ("sklearn", "scipy.spatial", "scipy.sparse.csgraph", "torch", "cv2", "PIL")
                  if m in sys.modules)
    print(json.dumps({"import_ms": imported, "first_run_ms": wall1, "second_run_ms": wall2,
                      "first_frame": first[0], "second_frame": second[0], "modules_loaded": mods}))


def warmup(path: str, classes) -> dict:
    arg = "-" if classes is None else ",".join(classes)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                          os.environ.get("PYTHONPATH", "")])}
    start = time.perf_counter()
    out = subprocess.run([sys.executable, __file__, "--warmup-child", path, arg], capture_output=True, text=True,
                         env=env, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_ms"] = (time.perf_counter() - start) * 1e3
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--cases", default="kitti,kitti-tracking,nuscenes-novel,nuscenes-all10")
    ap.add_argument("--no-warmup", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("bench/results/profile_propose.json"))
    ap.add_argument("--warmup-child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.warmup_child:
        warmup_child(*args.warmup_child)
        return
    plan = {k: v for k, v in cases(args.shared / "data").items() if k in args.cases.split(",")}
    results: dict[str, dict] = {}
    warm: dict[str, dict] = {}
    for name, (path, classes) in plan.items():
        if not Path(path).exists():
            print(f"skipping {name}: {path} not found")
            continue
        if not args.no_warmup and name in ("kitti", "nuscenes-novel"):  # once per dataset
            warm[name] = warmup(path, classes)
        results[name] = profile_case(path, classes, args.repeat, args.top)

    print(f"\nms per frame by stage (median over {args.repeat} runs of the per-frame mean; GT2D seeker, imcv)")
    print(f"{'case':<16}{'frames':>7}{'dets':>6}" + "".join(f"{s:>10}" for s in STAGES) + f"{'loc+sel':>10}")
    for name, r in results.items():
        m = r["ms_per_frame"]
        print(f"{name:<16}{r['frames']:>7}{r['detections']:>6}" + "".join(f"{m[s]:>10.1f}" for s in STAGES)
              + f"{m['localizer'] + m['selector']:>10.1f}")
    for name, r in results.items():
        print(f"\n{name}: top {args.top} functions by own time under cProfile (ms per frame)")
        print(f"{'own':>9}{'cum':>9}{'calls':>9}  function")
        for row in r["profile_top_own"]:
            print(f"{row['own_ms_per_frame']:>9.2f}{row['cum_ms_per_frame']:>9.2f}{row['calls']:>9}  {row['function']}")
        print(f"{name}: cumulative time of pipeline pieces (ms per frame, cProfile)")
        for key, v in r["profile_watch"].items():
            print(f"{v['cum_ms_per_frame']:>9.2f}{v['calls']:>9}  {key}")
    if warm:
        print("\nfirst-call warm-up, fresh interpreter, first frame only (ms)")
        print(f"{'dataset':<16}{'process':>9}{'import':>9}{'run 1':>9}{'run 2':>9}{'loc 1':>9}{'loc 2':>9}"
              f"{'sel 1':>9}{'sel 2':>9}")
        for name, w in warm.items():
            f1, f2 = w["first_frame"], w["second_frame"]
            print(f"{name:<16}{w['process_ms']:>9.0f}{w['import_ms']:>9.0f}{w['first_run_ms']:>9.0f}"
                  f"{w['second_run_ms']:>9.0f}{f1['localizer']:>9.1f}{f2['localizer']:>9.1f}{f1['selector']:>9.1f}"
                  f"{f2['selector']:>9.1f}")
            print(f"{'':<16}modules loaded after the runs: {', '.join(w['modules_loaded'])}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, "
                                    f"{os.cpu_count()} cores", "python": platform.python_version(),
                                    "command": "python bench/profile_propose.py " + " ".join(sys.argv[1:]),
                                    "threads": os.environ.get("OMP_NUM_THREADS"), "cases": results,
                                    "warmup": warm}, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
