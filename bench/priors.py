"""Measure native size priors from the real boxes in ../shared: median l, w, h over distinct objects per class.

    .venv/bin/python bench/priors.py [--shared ../shared] [--out bench/results/priors.json]

KITTI's three real folders (object, LiDAR-only object, tracking) pool into one KITTI vocabulary; Argoverse's log is
its own. A class with at least ``MIN_OBJECTS`` distinct objects (tracks) gets a ``measured`` prior in
``hqov3d.classes.NATIVE_PRIORS``; the others keep published statistics or the paper's prior of their nuScenes class.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from hqov3d.classes import NATIVE_PRIORS, PRIORS, to_nuscenes_name
from hqov3d.data import open_dataset
from hqov3d.data.statistics import size_statistics

MIN_OBJECTS = 10
SOURCES = {"KITTI": ("kitti", "kitti_lidar_only", "kitti_tracking"), "Argoverse": ("argoverse1/sample_log",)}


def measure(shared: Path) -> dict[str, dict]:
    out = {}
    for vocab, folders in SOURCES.items():
        found = [shared / "data" / f for f in folders if (shared / "data" / f).exists()]
        if found:
            out[vocab] = size_statistics([open_dataset(p) for p in found])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path(os.environ.get("HQOV3D_SHARED", "../shared")))
    ap.add_argument("--out", type=Path, default=Path("bench/results/priors.json"))
    args = ap.parse_args()
    stats = measure(args.shared)
    print(f"{'vocabulary':<10} {'class':<18} {'objects':>7} {'boxes':>6}  {'measured l, w, h':<20} built-in (source)")
    for vocab, table in stats.items():
        for name, s in table.items():
            prior = PRIORS.get(name) or PRIORS.get(to_nuscenes_name(name) or "")
            source = NATIVE_PRIORS[name][1] if name in NATIVE_PRIORS else ("paper" if prior else "none")
            print(f"{vocab:<10} {name:<18} {s['objects']:>7} {s['boxes']:>6}  {str(s['median_lwh']):<20} "
                  f"{prior} ({source})")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"min_objects": MIN_OBJECTS, "stats": stats}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
