"""Behaviour unchanged? Every command of the README on the synthetic world and on every shared real set, run by one
version of the code, compared file by file with the same run by another.

    .venv/bin/python bench/identical.py run OUT [--shared ../shared]     # this checkout's outputs into OUT (new)
    .venv/bin/python bench/identical.py compare REFERENCE OUT            # exit 1 on any difference
    .venv/bin/python bench/identical.py check REFERENCE [--shared ...]  # run into a temporary folder, then compare
    ... [--propose-set sizes.mode=fixed]                               # an override on every propose command
    ... [--ignore-key fingerprint]                                     # a JSON key not compared

Compared: every frame record, native label file (KITTI, Argoverse), ``results_nusc.json``, ``metrics.json``,
``report.md``, exported info file (unpickled), KITTI export, review page frame data, denoiser weights and what each
command printed, after dropping what is meant to change between runs: timings, absolute paths (replaced by
``<OUT>`` / ``<SHARED>``), run summaries' and manifests' layout (``summary.json``, ``manifest.json``,
``checkpoint.json`` are not behaviour; a track run's record fingerprint digests its source records with their
timings). JSON is compared as parsed values with sorted keys (key order is not behaviour), NaN equal to NaN, floats
equal up to 1e-12 relative (:func:`_same` says why); every other file byte for byte. Every run works in one fixed
folder (fingerprints hold absolute paths) with one BLAS thread (so no summation order changes a last bit), and is
moved to OUT when done.

To check a change: run the unchanged code into REFERENCE first (``git worktree add ../orig <base>``, then
``cd ../orig && /path/to/.venv/bin/python /path/to/bench/identical.py run REFERENCE``: ``-m hqov3d.cli`` imports the
package of the current folder), then ``check REFERENCE`` here.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HQOV3D = [sys.executable, "-m", "hqov3d.cli"]
#: Keys whose values are timings or machine state, dropped wherever they appear in a JSON file.
VOLATILE = {"timings_ms", "wall_seconds", "frames_per_second", "boxes_per_second", "mean_ms_per_frame",
            "tracking_ms_per_frame", "seconds", "steps_per_second", "seconds_per_epoch", "elapsed_s"}
#: Files that describe a run rather than its results (their layout may change; their results are elsewhere).
NOT_BEHAVIOUR = {"summary.json", "manifest.json", "checkpoint.json", "synth_summary.json", "index.js"}
SKIP_SUFFIXES = {".tmp", ".log"}

TINY_DENOISER = """[denoiser]
[denoiser.bev]
extent = 40.0
cell = 0.5
[denoiser.model]
channels = 16
d_model = 32
[denoiser.train]
epochs = 2
lr = 0.001
batch_frames = 2
noisy_copies = 2
seed = 0
"""


def commands(out: Path, shared: Path) -> list[tuple[str, list[str]]]:
    """(name, argv) of every command, in order; a later command may read an earlier one's folder."""
    d = shared / "data"
    syn = str(out / "synth")
    nus = str(d / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl")
    kitti, track0, argo = str(d / "kitti" / "training"), str(d / "kitti_tracking"), str(d / "argoverse1" / "sample_log")
    o = lambda name: str(out / name)  # noqa: E731
    all10 = "car,truck,bus,trailer,construction_vehicle,pedestrian,motorcycle,bicycle,traffic_cone,barrier"
    argo_cls = "LARGE_VEHICLE,MOTORCYCLE,ON_ROAD_OBSTACLE,VEHICLE,PEDESTRIAN,BICYCLIST"
    cmds = [
        ("synth", ["synth", "--out", syn, "--scenes", "4", "--samples-per-scene", "3", "--seed", "11"]),
        ("synth-info", ["info", syn]),
        ("s-imcv", ["propose", syn, "--out", o("s-imcv")]),
        ("s-imcv10-sweeps", ["propose", syn, "--classes", all10, "--sweeps", "2", "--out", o("s-imcv10")]),
        ("s-baseline", ["propose", syn, "--method", "baseline", "--out", o("s-baseline")]),
        ("s-ray", ["propose", syn, "--method", "baseline-ray", "--out", o("s-ray")]),
        ("s-oracle", ["propose", syn, "--masks", "oracle", "--workers", "2", "--out", o("s-oracle")]),
        ("s-temporal", ["propose", syn, "--temporal", "--out", o("s-temporal")]),
        ("s-denoiser", ["train-denoiser", syn, "--split", "synth_train", "--config", str(out / "tiny.toml"),
                        "--out", o("s-denoiser")]),
        ("s-aca", ["refine", o("s-imcv"), "--data", syn, "--checkpoint", o("s-denoiser"), "--out", o("s-aca")]),
        ("s-track", ["track", o("s-imcv"), "--data", syn, "--out", o("s-track")]),
        ("s-track-aca", ["track", o("s-imcv"), "--data", syn, "--fill-gaps", "--checkpoint", o("s-denoiser"),
                         "--workers", "2", "--out", o("s-track-aca")]),
    ]
    for run in ("s-imcv", "s-baseline", "s-aca", "s-track", "s-imcv10"):
        cmds.append((f"eval-{run}", ["evaluate", o(run), "--data", syn, "--out", o(f"eval/{run}")]))
    cmds += [
        ("s-compare", ["compare", f"imcv={o('eval/s-imcv')}", f"base={o('eval/s-baseline')}",
                       f"aca={o('eval/s-aca')}", f"track={o('eval/s-track')}"]),
        ("s-export-mmdet3d", ["export", o("s-aca"), "--data", syn, "--to", "mmdet3d", "--out",
                              o("export/s-aca.pkl")]),
        ("s-export-openpcdet", ["export", o("s-track"), "--data", syn, "--to", "openpcdet", "--out",
                                o("export/s-track-pcdet.pkl")]),
        ("s-review", ["review", o("s-track"), "--data", syn, "--out", o("review/s-track")]),
        ("n-imcv", ["propose", nus, "--classes", all10, "--out", o("n-imcv")]),
        ("n-baseline", ["propose", nus, "--classes", all10, "--method", "baseline", "--out", o("n-baseline")]),
        ("n-ray", ["propose", nus, "--method", "baseline-ray", "--out", o("n-ray")]),
        ("n-track", ["track", o("n-imcv"), "--data", nus, "--out", o("n-track")]),
        ("eval-n-imcv", ["evaluate", o("n-imcv"), "--data", nus, "--out", o("eval/n-imcv")]),
        ("n-export", ["export", o("n-imcv"), "--data", nus, "--out", o("export/n-imcv.pkl")]),
        ("k-imcv", ["propose", kitti, "--classes", "Car,Truck,Pedestrian,Cyclist", "--out", o("k-imcv")]),
        ("k-baseline", ["propose", kitti, "--classes", "Car,Truck,Pedestrian,Cyclist", "--method", "baseline",
                        "--out", o("k-baseline")]),
        ("k-file", ["propose", kitti, "--seeker", "file", "--detections",
                    str(d / "detections" / "kitti_object_fpn2d.jsonl"), "--classes", "Car,Pedestrian,Cyclist",
                    "--set", "seeker.score_threshold=0.0", "--out", o("k-file")]),
        ("eval-k-imcv", ["evaluate", o("k-imcv"), "--data", kitti, "--out", o("eval/k-imcv")]),
        ("eval-k-file", ["evaluate", o("k-file"), "--data", kitti, "--out", o("eval/k-file")]),
        ("k-export", ["export", o("k-imcv"), "--data", kitti, "--to", "kitti", "--base-classes", "Car,Pedestrian",
                      "--out", o("export/k-imcv")]),
        ("t-imcv", ["propose", track0, "--classes", "Car,Van,Pedestrian,Cyclist", "--out", o("t-imcv")]),
        ("eval-t-imcv", ["evaluate", o("t-imcv"), "--data", track0, "--out", o("eval/t-imcv")]),
        ("a-imcv", ["propose", argo, "--classes", argo_cls, "--out", o("a-imcv")]),
        ("a-baseline", ["propose", argo, "--classes", argo_cls, "--method", "baseline", "--out", o("a-baseline")]),
        ("a-track", ["track", o("a-imcv"), "--data", argo, "--out", o("a-track")]),
        ("eval-a-imcv", ["evaluate", o("a-imcv"), "--data", argo, "--out", o("eval/a-imcv")]),
        ("eval-a-track", ["evaluate", o("a-track"), "--data", argo, "--out", o("eval/a-track")]),
        ("a-export", ["export", o("a-track"), "--data", argo, "--to", "kitti", "--base-classes", "VEHICLE,PEDESTRIAN",
                      "--out", o("export/a-track")]),
        ("l-info", ["info", str(d / "kitti_lidar_only" / "training")]),
    ]
    return cmds


#: Where every run works: fingerprints hold absolute paths, so two runs compare only from the same folder.
WORK = Path(tempfile.gettempdir()) / "hqov3d-identical-work"
#: Timings in what the commands print.
TIMING = re.compile(r"[0-9.]+ (ms/frame|boxes/s|steps/s|frames/s)")


def run_all(dest: Path, shared: Path, propose_set: list[str] | None = None) -> int:
    """Run every command in :data:`WORK`, then move the results to ``dest``; each command's stdout and exit status
    go to ``stdout/<name>.txt``. One BLAS / OpenMP thread: summation order then never changes a last bit."""
    if dest.exists():
        raise SystemExit(f"{dest} exists; choose a new folder")
    shutil.rmtree(WORK, ignore_errors=True)
    out = WORK
    out.mkdir(parents=True)
    (out / "tiny.toml").write_text(TINY_DENOISER)
    (out / "stdout").mkdir()
    env = {**os.environ, "PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    failed = 0
    for name, argv in commands(out, shared):
        if argv[0] == "propose":  # e.g. sizes.mode=fixed: a switch meant to keep an earlier version's behaviour
            argv = argv + [a for kv in propose_set or () for a in ("--set", kv)]
        proc = subprocess.run(HQOV3D + argv, cwd=Path.cwd(), env=env, capture_output=True, text=True)
        text = TIMING.sub(r"<T> \1", proc.stdout.replace(str(out), "<OUT>").replace(str(shared), "<SHARED>"))
        (out / "stdout" / f"{name}.txt").write_text(f"exit {proc.returncode}\n{text}")
        (out / "stdout" / f"{name}.log").write_text(proc.stderr)
        print(f"{name:<22} exit {proc.returncode}", flush=True)
        failed += proc.returncode != 0
    shutil.move(str(out), str(dest))
    return failed


def _plain(value, roots: dict[str, str], drop: frozenset[str] = frozenset()):
    """A JSON / unpickled value with volatile keys (and ``drop``) dropped, arrays as lists and root paths replaced."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _plain(v, roots, drop) for k, v in value.items() if k not in VOLATILE and k not in drop}
    if isinstance(value, (list, tuple)):
        return [_plain(v, roots, drop) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), roots, drop)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return "NaN"  # equal to itself
    if isinstance(value, str):
        for root, name in roots.items():
            value = value.replace(root, name)
        return value
    return value


def _load(path: Path, roots: dict[str, str], drop: frozenset[str] = frozenset()):
    if path.suffix in (".json", ".jsonl"):
        return _plain(json.loads(path.read_text()), roots, drop)
    if path.suffix == ".pkl":
        with open(path, "rb") as f:
            return _plain(pickle.load(f), roots, drop)  # our own export, not an untrusted file
    if path.suffix == ".js" and path.read_text().startswith("HQOV3D_REVIEW.frame("):  # a review page's frame data
        text = path.read_text().strip()
        return _plain(json.loads(text[len("HQOV3D_REVIEW.frame("):-2]), roots, drop)
    if path.suffix in (".txt", ".md", ".js", ".toml"):
        text = path.read_text()
        for root, name in roots.items():
            text = text.replace(root, name)
        return text
    return path.read_bytes()


def compare(reference: Path, out: Path, shared: Path, ignore: frozenset[str] = frozenset()) -> list[str]:
    """Every difference between two run folders (empty: the same behaviour); ``ignore``: JSON keys left out too
    (``fingerprint`` where the configuration gained settings: it digests them all)."""
    diffs = []

    def files(root: Path) -> set[str]:
        return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and p.name not in NOT_BEHAVIOUR
                and p.suffix not in SKIP_SUFFIXES and "synth" not in p.relative_to(root).parts[:1]}

    a, b = files(reference), files(out)
    diffs += [f"only in {reference}: {f}" for f in sorted(a - b)] + [f"only in {out}: {f}" for f in sorted(b - a)]
    roots = {str(WORK): "<OUT>", str(shared.resolve()): "<SHARED>"}
    for rel in sorted(a & b):
        left, right = _load(reference / rel, roots, ignore), _load(out / rel, roots, ignore)
        for side in (left, right):  # a track run's fingerprint digests its source records, timings included
            if isinstance(side, dict) and "+track" in str(side.get("method")) and "fingerprint" in side:
                side["fingerprint"] = "<digest of the source records>"
        if not _same(left, right):
            diffs.append(f"differs: {rel}" + _first_difference(left, right))
    return diffs


def _same(a, b) -> bool:
    """Equal, floats up to 1e-12 relative: a float written at full precision (Argoverse label files) carries numpy's
    summation noise, whose last bit follows the arrays' memory alignment (two runs of one version that parse
    records of different lengths can differ there); everything rounded (records, KITTI labels) compares exactly."""
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _first_difference(a, b, where: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f" (key {where}.{k} only on one side)"
            if a[k] != b[k]:
                return _first_difference(a[k], b[k], f"{where}.{k}")
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f" ({where}: {len(a)} vs {len(b)} items)"
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                return _first_difference(x, y, f"{where}[{i}]")
    if isinstance(a, str) and isinstance(b, str):
        for i, (x, y) in enumerate(zip(a.splitlines(), b.splitlines())):
            if x != y:
                return f" ({where} line {i + 1}: {x[:100]!r} vs {y[:100]!r})"
    return f" ({where}: {str(a)[:100]} vs {str(b)[:100]})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("action", choices=("run", "compare", "check"))
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", ROOT.parent / "shared")))
    parser.add_argument("--ignore-key", action="append", default=[], metavar="KEY",
                        help="a JSON key not compared (repeatable), e.g. fingerprint")
    parser.add_argument("--propose-set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override added to every propose command (repeatable)")
    args = parser.parse_args()
    shared = args.shared.resolve()
    if args.action == "run":
        return 1 if run_all(args.folders[0].resolve(), shared, args.propose_set) else 0
    if args.action == "compare":
        reference, out = (f.resolve() for f in args.folders[:2])
    else:
        reference = args.folders[0].resolve()
        out = Path(tempfile.mkdtemp(prefix="hqov3d-identical-")) / "run"
        run_all(out, shared, args.propose_set)
    diffs = compare(reference, out, shared, frozenset(args.ignore_key))
    print("\n".join(diffs) if diffs else f"identical: every compared file of {reference} and {out}")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
