"""Memory a large detections file costs `propose --workers 2` on the shared KITTI frames.

The file holds the shared FPN detections plus ``--foreign`` records for frames not in the run (what a detections
file of a whole dataset looks like to a run on part of it). Reported: the peak resident memory summed over the
command's process tree (sampled from /proc every 50 ms), with the large file and with the shared file alone; the
difference is what the foreign records cost. ``--source DIR`` runs another checkout's hqov3d (say the commit before
a change) the same way.

    python bench/detections_memory.py [--foreign 200000] [--source DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HQOV3D_SHARED", ROOT.parent / "shared")) / "data"
KITTI = SHARED / "kitti" / "training"
DETECTIONS = SHARED / "detections" / "kitti_object_fpn2d.jsonl"


def tree_rss_mb(pid: int) -> float:
    """Resident memory of ``pid`` and all its descendants (MB)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    total_kb, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            total_kb += next(int(line.split()[1]) for line in Path(f"/proc/{p}/status").read_text().splitlines()
                             if line.startswith("VmRSS:"))
        except (OSError, StopIteration):
            pass
        todo += children.get(p, [])
    return total_kb / 1024


def peak_propose(detections: Path, out: Path, source: Path) -> tuple[float, float, int]:
    """(peak tree RSS MB, wall s, exit code) of one two-worker propose run."""
    env = {**os.environ, "PYTHONPATH": str(source)}
    cmd = [sys.executable, "-m", "hqov3d.cli", "propose", str(KITTI), "--seeker", "file", "--detections",
           str(detections), "--classes", "Car,Pedestrian,Cyclist", "--workers", "2", "--out", str(out)]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=source)
    peak = 0.0
    while proc.poll() is None:
        peak = max(peak, tree_rss_mb(proc.pid))
        time.sleep(0.05)
    return peak, time.perf_counter() - start, proc.returncode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--foreign", type=int, default=200_000, help="records for frames not in the run")
    parser.add_argument("--source", type=Path, default=ROOT, help="checkout whose hqov3d runs")
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "detections_memory.json")
    args = parser.parse_args()
    if not KITTI.is_dir() or not DETECTIONS.is_file():
        sys.exit(f"needs the shared KITTI frames and detections ({KITTI}, {DETECTIONS})")
    with tempfile.TemporaryDirectory() as tmp:
        large = Path(tmp) / "large.jsonl"
        with open(large, "w") as f:
            f.write(DETECTIONS.read_text())
            for i in range(args.foreign):
                f.write(json.dumps({"frame": f"9{i:06d}", "camera": "image_2", "label": "Car",
                                    "box": [100.0 + i % 500, 120.5, 180.25 + i % 500, 200.0],
                                    "score": 0.5 + (i % 1000) / 2000}) + "\n")
        rows = {}
        alone, with_foreign = "shared file alone", f"+ {args.foreign} foreign records"
        for name, path in ((alone, DETECTIONS), (with_foreign, large)):
            peak, wall, code = peak_propose(path, Path(tmp) / name.replace(" ", "_"), args.source.resolve())
            rows[name] = {"peak_tree_rss_mb": round(peak, 1), "wall_s": round(wall, 1), "exit_code": code}
        size_mb = large.stat().st_size / 2**20
    extra = rows[with_foreign]["peak_tree_rss_mb"] - rows[alone]["peak_tree_rss_mb"]
    print(f"propose --workers 2, KITTI shared frames; large file {size_mb:.1f} MB; source {args.source}")
    print(f"{'detections':<32} {'peak RSS (MB)':>14} {'wall (s)':>9} {'exit':>5}")
    for name, row in rows.items():
        print(f"{name:<32} {row['peak_tree_rss_mb']:>14.0f} {row['wall_s']:>9.1f} {row['exit_code']:>5}")
    print(f"extra memory of the foreign records: {extra:.0f} MB ({extra / size_mb:.1f}x the file)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"file_mb": round(size_mb, 1), "source": str(args.source), "rows": rows,
                                     "extra_mb": round(extra, 1)}, indent=1))


if __name__ == "__main__":
    main()
