"""Per-frame IMCV vs track-level pseudo-labels, on the same GT2D boxes.

    .venv/bin/python bench/tracks.py [--shared ../shared] [--json bench/results/tracks.json]
                                     [--markdown bench/results/tracks.md]

Sets: a synthetic world generated here (``synth --scenes 6 --samples-per-scene 8 --seed 7``: 48 keyframes, 4 s per
scene), all ten classes and the novel four, keyframes alone and with their two earlier sweeps merged (a moving
object's merged points are placed by its track); the Argoverse log in ../shared (20 sweeps, 8 s); the real nuScenes
keyframe (one frame: nothing to track, so its boxes must come back unchanged). KITTI tracking 0000 in ../shared has
no oxts file, so no poses: ``track`` refuses it (the row says so). Rows: per-frame IMCV (``propose``), track-level
(``track``, default: no gap filling), the same without moving each frame's copy of the track box to fit that frame
(``frame_shift = 0``), and track-level with gap filling. Judged by ``hqov3d.evaluation.quality`` over
ground truth with >= 1 LiDAR point that a camera sees: mean over GT of its matched BEV IoU (misses 0), mean 3D IoU of
matched pairs, recall at BEV IoU 0.5, yaw error (rad, modulo pi), and the first and third by the GT's LiDAR points
(1-5, 5-20, 20-100, > 100). Speed: ms per frame of association + consensus + reselection (``track``'s own timing,
frame loading not included), measured in this run.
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
from hqov3d.errors import DataError
from hqov3d.evaluation.quality import evaluate_output
from hqov3d.evaluation.tables import fmt
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.synth import SynthConfig, generate_world
from hqov3d.pipeline.track import TrackingConfig, run_track
from hqov3d.tracker import TrackConfig

ARGOVERSE = ("VEHICLE", "LARGE_VEHICLE", "PEDESTRIAN", "BICYCLIST", "MOTORCYCLE", "ON_ROAD_OBSTACLE")
BINS = ("1-5", "5-20", "20-100", "100-inf")
ROWS = {"per-frame IMCV": None, "track-level": TrackConfig(),
        "track-level, no per-frame placement": TrackConfig(frame_shift=0.0),
        "track-level + gap filling": TrackConfig(fill_gaps=True)}


def _quality(ds, out: Path, classes, subsets) -> dict:
    r = evaluate_output(ds, out, tuple(classes), subsets=subsets)
    res = {}
    for name, q in [("all", {**r["all"], "breakdown": r["breakdown"]})] + list(r["subsets"].items()):
        bins = {b["bin"]: b for b in q["breakdown"]["by_points"]}
        res[name] = {"gt": q["gt"], "mean_gt_bev_iou": q["mean_gt_bev_iou"], "mean_3d_iou": q["mean_3d_iou"],
                     "recall_bev@0.5": q["recall_bev@0.5"], "yaw_error": q["orientation_error_rad"],
                     "bins": {k: {f: bins[k][f] for f in ("gt", "mean_gt_bev_iou", "recall_bev@0.5")}
                              for k in BINS if k in bins}}
    return res


def run_set(name: str, path: str, classes, work: Path, subsets=None, sweeps: int = 1) -> dict:
    spec = DatasetSpec(path, sweeps=sweeps)
    ds = spec.open()
    per_frame = work / f"{name}-propose"
    run_propose(spec, ProposeConfig(classes=tuple(classes)), per_frame, progress=False)
    out = {"frames": len(ds.frame_ids()), "rows": {}}
    for row, tcfg in ROWS.items():
        if tcfg is None:
            out["rows"][row] = {"quality": _quality(ds, per_frame, classes, subsets)}
            continue
        folder = work / f"{name}-{row.replace(' ', '_')}"
        try:
            summary = run_track(per_frame, spec, folder, TrackingConfig(track=tcfg), progress=False)
        except DataError as exc:
            out["rows"][row] = {"error": str(exc)}
            continue
        out["rows"][row] = {"quality": _quality(ds, folder, classes, subsets), "tracks": summary.tracks,
                            "ms_per_frame": summary.mean_ms_per_frame, "boxes": summary.proposals}
    return out


def run_tracks(shared: Path, work: Path) -> dict:
    world = work / "world"
    generate_world(world, SynthConfig(scenes=6, samples_per_scene=8, seed=7, workers=min(2, os.cpu_count() or 1)))
    data = shared / "data"
    res = {"synthetic world (6 scenes x 8 keyframes)": run_set("synth", str(world), NUSCENES_CLASSES, work,
                                                              {"novel": NOVEL_CLASSES}),
           "synthetic world, 3 sweeps merged per keyframe": run_set("synth3", str(world), NUSCENES_CLASSES, work,
                                                                    {"novel": NOVEL_CLASSES}, sweeps=3)}
    argo = data / "argoverse1" / "sample_log"
    if argo.is_dir():
        res["Argoverse 1 log (20 sweeps)"] = run_set("argoverse", str(argo), ARGOVERSE, work)
    nusc = data / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl"
    if nusc.is_file():
        res["nuScenes keyframe (1 frame)"] = run_set("nuscenes", str(nusc), NUSCENES_CLASSES, work)
    kitti = data / "kitti_tracking"
    if kitti.is_dir():
        res["KITTI tracking 0000 (10 scans)"] = run_set("kitti", str(kitti), ("Car", "Van", "Pedestrian", "Cyclist"),
                                                        work)
    return res


def sparse(q: dict) -> tuple[int, float | None, float | None]:
    """(GT, BEV IoU/GT, recall BEV@0.5) over the ground truth with fewer than 20 points (the 1-5 and 5-20 bins)."""
    rows = [q["bins"][b] for b in ("1-5", "5-20") if b in q["bins"] and q["bins"][b]["gt"]]
    n = sum(r["gt"] for r in rows)
    if not n:
        return 0, None, None
    return n, *(sum(r[k] * r["gt"] for r in rows) / n for k in ("mean_gt_bev_iou", "recall_bev@0.5"))


def _change(new: float | None, old: float | None) -> str:
    return "" if new is None or not old else f" ({100 * (new / old - 1):+.0f}%)"


def render_tracks(res: dict) -> list[str]:
    L = ["## Track-level pseudo-labels", "",
         "`python bench/tracks.py`: per-frame IMCV against `hqov3d track` on the same proposals (GT2D boxes). Per "
         "ground truth with >= 1 LiDAR point: BEV IoU/GT (matched BEV IoU, misses 0) and recall at BEV IoU 0.5, "
         "overall, by the box's LiDAR points, and over the boxes with fewer than 20 points (change against the "
         "per-frame row in brackets); 3D IoU of matched pairs; yaw error in radians (modulo pi). Tracking ms: "
         "association + consensus + reselection per frame (loading not included).", ""]
    head = ("| set | subset | row | GT | BEV IoU/GT | 3D IoU | R BEV@0.5 | yaw err | < 20 pts: GT, IoU/GT, R | "
            + " | ".join(f"{b} pts IoU/R" for b in BINS) + " | tracks | tracking ms/frame |")
    L += [head, "|" + " --- |" * (head.count("|") - 1)]
    for set_name, s in res.items():
        base = s["rows"].get("per-frame IMCV", {}).get("quality", {})
        for row, r in s["rows"].items():
            if "error" in r:
                L.append(f"| {set_name} | | {row} | not run: {r['error']} |")
                continue
            for subset, q in r["quality"].items():
                bins = " | ".join(f"{fmt(q['bins'].get(b, {}).get('mean_gt_bev_iou'))} / "
                                  f"{fmt(q['bins'].get(b, {}).get('recall_bev@0.5'))}" for b in BINS)
                n, iou, rec = sparse(q)
                _, iou0, rec0 = sparse(base[subset]) if subset in base else (0, None, None)
                if row == "per-frame IMCV":
                    iou0 = rec0 = None
                low = f"{n}, {fmt(iou)}{_change(iou, iou0)}, {fmt(rec)}{_change(rec, rec0)}"
                ms = r.get("ms_per_frame", {}).get("tracking")
                L.append(f"| {set_name} | {subset} | {row} | {q['gt']} | {fmt(q['mean_gt_bev_iou'])} | "
                         f"{fmt(q['mean_3d_iou'])} | {fmt(q['recall_bev@0.5'])} | {fmt(q['yaw_error'])} | {low} | "
                         f"{bins} | {r.get('tracks', '-')} | {fmt(ms, 1)} |")
    L.append("")
    return L


def main() -> None:
    here = Path(__file__).resolve().parent
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", here.parent.parent / "shared")))
    ap.add_argument("--json", type=Path, default=here / "results" / "tracks.json")
    ap.add_argument("--markdown", type=Path, default=here / "results" / "tracks.md")
    args = ap.parse_args()
    started = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        res = run_tracks(args.shared, Path(tmp))
    lines = render_tracks(res)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"minutes": (time.time() - started) / 60, "sets": res}, indent=1))
    args.markdown.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
