"""Copies of the shared real data to corrupt (the shared folder itself is never written) and checksums that show no
input file changed."""
from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

from tests.support.shared import DATA, KITTI_ROOT, need

FRAME = "000001"  # the KITTI frame kitti_copy copies
TOKEN = "ca9a282c9e77460f8360f564131a8af5"  # the sample of the nuScenes demo info file
LOG = DATA / "argoverse1" / "sample_log"


def checksums(*roots: Path) -> dict[str, str]:
    """SHA-256 of every file below ``roots`` (what "no input changed" compares)."""
    out = {}
    for root in roots:
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for path in files:
            out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def digest(root: Path) -> dict[str, str]:
    """sha256 of every file below ``root`` (or of ``root`` itself)."""
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def kitti_copy(tmp: Path) -> Path:
    """A copy of the real KITTI frame 000001 (velodyne, image, calib, labels) to corrupt."""
    src = need(KITTI_ROOT / "training")
    root = tmp / "kitti" / "training"
    for sub in ("velodyne", "image_2", "calib", "label_2"):
        (root / sub).mkdir(parents=True)
        shutil.copy(next((src / sub).glob(f"{FRAME}.*")), root / sub)
    return root


def log_copy(tmp: Path, name: str = "log_copy", replace: dict[str, bytes] | None = None) -> Path:
    """A log folder in ``tmp`` whose files are symlinks to the real Argoverse log's, except ``replace`` (relative
    path -> bytes, written as real files); the shared folder is never written."""
    replace = replace or {}
    out = tmp / name
    for src in LOG.rglob("*"):
        rel = src.relative_to(LOG)
        dst = out / rel
        if src.is_dir():
            dst.mkdir(parents=True, exist_ok=True)
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        if str(rel) in replace:
            dst.write_bytes(replace[str(rel)])
        else:
            dst.symlink_to(src)
    return out
