"""The real sample data in ../shared (or $HQOV3D_SHARED) and ``need``, the one way a test asks for it."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("HQOV3D_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data"
NUSCENES_DEMO_INFO = DATA / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl"
MINI_INFOS = DATA / "nuscenes_mini_infos"
KITTI_ROOT = DATA / "kitti"


def need(path: Path) -> Path:
    """``path`` of the shared real data, or skip the test saying where it was looked for (fail instead where
    ``HQOV3D_REQUIRE_SHARED=1``, as in CI: real-data tests must not skip there unnoticed)."""
    if not path.exists():
        message = f"real sample data not found at {path} (set HQOV3D_SHARED to the shared/ folder)"
        if os.environ.get("HQOV3D_REQUIRE_SHARED") == "1":
            pytest.fail(message, pytrace=False)
        pytest.skip(message)
    return path
