"""Scene statistics of real nuScenes, derived once from v1.0-mini annotations and shipped with the package.

``derive_stats`` reads the mmdet3d mini-val infos and mini-train ground-truth database (``shared/data/
nuscenes_mini_infos``) and reduces them to a compact table per detection class: frequency, log-size mean and
covariance, range / lateral-offset / relative-yaw histograms in the ego frame, nearest-neighbour spacing, and
the median LiDAR points per box by range (the sparsity a synthetic LiDAR should match). Only these derived
numbers are shipped (``nuscenes_mini_stats.json``); regenerate with ``hqov3d synth-stats DIR``.
"""
from __future__ import annotations

import json
from collections import defaultdict
from functools import lru_cache
from pathlib import Path

import numpy as np

from hqov3d.classes import NUSCENES_CLASSES
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.mmdet3d import convert_legacy_boxes
from hqov3d.geometry.boxes import transform_boxes, wrap_angle
from hqov3d.geometry.transforms import pose_matrix

STATS_FILE = Path(__file__).with_name("nuscenes_mini_stats.json")
RANGE_BINS = [0, 5, 10, 15, 20, 25, 30, 35, 40, 45, 50, 55, 60, 70]
LATERAL_BINS = [0, 1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 30, 50, 70]
YAW_BINS = 24
SPARSITY_BINS = [0, 10, 20, 30, 40, 50]


def _frames(infos_path: Path, dbinfos_path: Path) -> tuple[list[tuple[np.ndarray, list[str], np.ndarray | None]],
                                                           np.ndarray]:
    """Per-frame (ego-frame boxes, names, num_lidar_pts) from both files, and the mean lidar2ego."""
    infos = load_pickle_safely(infos_path)["infos"]
    frames, lidar2egos = [], []
    for info in infos:
        lidar2ego = pose_matrix(info["lidar2ego_translation"], info["lidar2ego_rotation"])
        lidar2egos.append(lidar2ego)
        keep = np.isin(info["gt_names"], NUSCENES_CLASSES)
        boxes = transform_boxes(convert_legacy_boxes(info["gt_boxes"][keep], "mmdet3d-v0"), lidar2ego)
        frames.append((boxes, list(info["gt_names"][keep]), np.asarray(info["num_lidar_pts"])[keep]))
    mean_l2e = np.mean(lidar2egos, axis=0)
    u, _, vt = np.linalg.svd(mean_l2e[:3, :3])
    mean_l2e[:3, :3] = u @ vt
    db = load_pickle_safely(dbinfos_path)
    per_sample: dict[str, list] = defaultdict(list)
    for name, records in db.items():
        if name not in NUSCENES_CLASSES:
            continue
        for rec in records:
            per_sample[rec["image_idx"]].append((name, np.asarray(rec["box3d_lidar"][:7], dtype=np.float64)))
    for recs in per_sample.values():
        raw = np.stack([r[1] for r in recs])
        raw[:, 2] += raw[:, 5] / 2.0  # dbinfos store the bottom centre
        frames.append((transform_boxes(convert_legacy_boxes(raw, "mmdet3d-v0"), mean_l2e),
                       [r[0] for r in recs], None))
    return frames, mean_l2e


def derive_stats(infos_path: str | Path, dbinfos_path: str | Path) -> dict:
    """Reduce real nuScenes annotations to the synthetic world's statistics table (see module docstring)."""
    frames, mean_l2e = _frames(Path(infos_path), Path(dbinfos_path))
    boxes = np.concatenate([f[0] for f in frames])
    names = np.array([n for f in frames for n in f[1]])
    frame_of = np.concatenate([np.full(len(f[1]), i) for i, f in enumerate(frames)])
    totals = np.array([len(f[1]) for f in frames])
    out: dict = {
        "source": "nuScenes v1.0-mini: mmdet3d mini-val infos + mini-train gt database (CC BY-NC-SA 4.0)",
        "frames": len(frames), "boxes": int(len(names)),
        "objects_per_frame": {"mean": float(totals.mean()), "std": float(totals.std()),
                              "quantiles_10_50_90": np.quantile(totals, [0.1, 0.5, 0.9]).tolist()},
        "lidar2ego": mean_l2e.tolist(),
        "range_bins": RANGE_BINS, "lateral_bins": LATERAL_BINS, "yaw_bins": YAW_BINS,
        "sparsity_bins": SPARSITY_BINS, "classes": {},
    }
    for cls in NUSCENES_CLASSES:
        sel = names == cls
        b = boxes[sel]
        if len(b) == 0:
            continue
        log_size = np.log(b[:, 3:6])
        rng = np.hypot(b[:, 0], b[:, 1])
        yaw_rel = wrap_angle(b[:, 6])
        nn = []
        for fi in np.unique(frame_of[sel]):
            xy = b[frame_of[sel] == fi, :2]
            if len(xy) > 1:
                d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
                np.fill_diagonal(d, np.inf)
                nn.extend(d.min(axis=1).tolist())
        entry = {
            "count": int(sel.sum()),
            "frequency": float(sel.mean()),
            "log_size_mean": log_size.mean(axis=0).tolist(),
            "log_size_cov": np.cov(log_size.T).tolist() if len(b) > 2 else np.diag([1e-3] * 3).tolist(),
            "range_hist": np.histogram(np.clip(rng, 0, RANGE_BINS[-1] - 1e-6), RANGE_BINS)[0].tolist(),
            "lateral_hist": np.histogram(np.clip(np.abs(b[:, 1]), 0, LATERAL_BINS[-1] - 1e-6),
                                         LATERAL_BINS)[0].tolist(),
            "left_fraction": float((b[:, 1] > 0).mean()),
            "front_fraction": float((b[:, 0] > 0).mean()),
            "yaw_hist": np.histogram(yaw_rel, YAW_BINS, (-np.pi, np.pi))[0].tolist(),
            "bottom_z": {"mean": float((b[:, 2] - b[:, 5] / 2).mean()), "std": float((b[:, 2] - b[:, 5] / 2).std())},
            "nn_distance_quantiles_10_50_90": np.quantile(nn, [0.1, 0.5, 0.9]).tolist() if nn else None,
            "per_frame_mean": float(sel.sum() / len(frames)),
        }
        # Sparsity reference from the mini-val infos (the keyframe sweep counts).
        pts = [(np.hypot(f[0][:, 0], f[0][:, 1])[np.array(f[1]) == cls], f[2][np.array(f[1]) == cls])
               for f in frames if f[2] is not None]
        r = np.concatenate([p[0] for p in pts]) if pts else np.zeros(0)
        n = np.concatenate([p[1] for p in pts]) if pts else np.zeros(0)
        medians = []
        for lo, hi in zip(SPARSITY_BINS[:-1], SPARSITY_BINS[1:]):
            m = (r >= lo) & (r < hi)
            medians.append(float(np.median(n[m])) if m.sum() >= 3 else None)
        entry["median_lidar_points_by_range"] = medians
        entry["zero_point_fraction"] = float((n == 0).mean()) if len(n) else None
        out["classes"][cls] = entry
    return out


@lru_cache(maxsize=1)
def load_stats(path: str | None = None) -> dict:
    """The shipped statistics table (or another one written by ``derive_stats``)."""
    return json.loads(Path(path or STATS_FILE).read_text())
