"""Shared fixtures: the real sample data in ../shared (or $HQOV3D_SHARED) and a small synthetic world. The helpers
the tests share live in tests/support."""
from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.shared import KITTI_ROOT, MINI_INFOS, NUSCENES_DEMO_INFO, need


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
    from hqov3d.pipeline.synth import SynthConfig, generate_world

    out = tmp_path_factory.mktemp("synth_world")
    generate_world(out, SynthConfig(scenes=3, samples_per_scene=2, sweeps_per_sample=2, seed=7), progress=False)
    return out
