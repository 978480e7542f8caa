"""Synthetic world benchmark: generation speed (1 and 2 workers), points per frame and LiDAR sparsity vs real.

    .venv/bin/python bench/synth_world.py [--scenes 4] [--samples 5] [--out bench/results/synth_world.json]

Prints a table and writes JSON. Speed is frames (keyframes with 6 camera renders, masks and the configured sweeps)
per second of wall time on this machine; compare ratios from one run, not numbers across machines.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from hqov3d.data import open_dataset
from hqov3d.pipeline.synth import SynthConfig, generate_world
from hqov3d.synth.stats import SPARSITY_BINS, load_stats


def sparsity(root: Path) -> dict[str, list]:
    ds = open_dataset(root)
    rows: dict[str, list] = {}
    for fid in ds.frame_ids():
        ann = ds.annotations(fid)
        r = np.hypot(ann.boxes[:, 0], ann.boxes[:, 1])
        for name, rr, k in zip(ann.names, r, ann.num_points):
            rows.setdefault(name, []).append((rr, k))
    out = {}
    for cls, vals in rows.items():
        arr = np.array(vals)
        med = []
        for lo, hi in zip(SPARSITY_BINS[:-1], SPARSITY_BINS[1:]):
            m = (arr[:, 0] >= lo) & (arr[:, 0] < hi)
            med.append(float(np.median(arr[m, 1])) if m.sum() >= 3 else None)
        out[cls] = {"boxes": len(arr), "median_points_by_range": med,
                    "zero_point_fraction": float((arr[:, 1] == 0).mean())}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--samples", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("bench/results/synth_world.json"))
    args = ap.parse_args()
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            cfg = SynthConfig(scenes=args.scenes, samples_per_scene=args.samples, workers=workers)
            start = time.perf_counter()
            summary = generate_world(Path(tmp) / f"w{workers}", cfg, progress=False)
            runs[workers] = {"frames": summary.frames, "seconds": time.perf_counter() - start,
                             "frames_per_second": summary.frames_per_second,
                             "points_per_frame": summary.points_per_frame}
        sparse = sparsity(Path(tmp) / "w1")
    real = load_stats()["classes"]
    print(f"{'workers':>8} {'frames':>7} {'seconds':>8} {'frames/s':>9} {'points/frame':>13}")
    for w, r in runs.items():
        print(f"{w:>8} {r['frames']:>7} {r['seconds']:>8.1f} {r['frames_per_second']:>9.2f} "
              f"{r['points_per_frame']['mean']:>13.0f}")
    print(f"speed-up with 2 workers: {runs[2]['frames_per_second'] / runs[1]['frames_per_second']:.2f}x")
    print("\nmedian LiDAR points per box by range "
          + " / ".join(f"{a}-{b}" for a, b in zip(SPARSITY_BINS[:-1], SPARSITY_BINS[1:])) + " m")
    for cls in ("car", "pedestrian", "truck", "motorcycle", "traffic_cone", "barrier"):
        if cls not in sparse:
            continue
        fmt = lambda v: " / ".join("-" if x is None else f"{x:.0f}" for x in v)  # noqa: E731
        print(f"  {cls:<13} synthetic {fmt(sparse[cls]['median_points_by_range']):<28} "
              f"real {fmt(real[cls]['median_lidar_points_by_range'])}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, "
                                    f"{os.cpu_count()} cores", "command": "python bench/synth_world.py",
                                    "runs": runs, "sparsity": sparse,
                                    "real_sparsity": {c: real[c]["median_lidar_points_by_range"] for c in real}},
                                   indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
