"""Shared fixtures: the real sample data in ../shared (or $HQOV3D_SHARED) and a small synthetic world."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HQOV3D_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data"
NUSCENES_DEMO_INFO = DATA / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl"
MINI_INFOS = DATA / "nuscenes_mini_infos"
KITTI_ROOT = DATA / "kitti"


def need(path: Path) -> Path:
    """``path`` of the shared real data, or skip the test saying where it was looked for."""
    if not path.exists():
        pytest.skip(f"real sample data not found at {path} (set HQOV3D_SHARED to the shared/ folder)")
    return path


@pytest.fixture(scope="session")
def nuscenes_demo_info() -> Path:
    return need(NUSCENES_DEMO_INFO)


@pytest.fixture(scope="session")
def mini_infos() -> Path:
    return need(MINI_INFOS)


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    return need(KITTI_ROOT / "training")


@pytest.fixture(scope="session")
def synth_world(tmp_path_factory) -> Path:
    """Three scenes of two keyframes with two sweeps each (two train scenes, one val scene)."""
    from hqov3d.synth.world import SynthConfig, generate_world

    out = tmp_path_factory.mktemp("synth_world")
    generate_world(out, SynthConfig(scenes=3, samples_per_scene=2, sweeps_per_sample=2, seed=7), progress=False)
    return out
