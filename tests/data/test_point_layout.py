"""The point-layout checks pass every real point file shipped (no false alarm) and name the count that fits."""
from __future__ import annotations

import numpy as np
import pytest

from hqov3d.data.point_layout import fitting_features, implausible, scan_order_ratio, sniff_not_points
from tests.conftest import DATA, need

REAL = [("kitti/training/velodyne/*.bin", 4), ("kitti_lidar_only/training/velodyne/*.bin", 4),
        ("kitti_tracking/training/velodyne/0000/*.bin", 4), ("nuscenes_demo/samples/LIDAR_TOP/*.pcd.bin", 5)]


@pytest.mark.parametrize("pattern, features", REAL, ids=[p.split("/")[0] for p, _ in REAL])
def test_real_point_files_are_plausible_and_in_scan_order(pattern, features):
    files = sorted(need(DATA).glob(pattern))
    assert files, pattern
    for path in files:
        assert sniff_not_points(path) is None, path
        flat = np.fromfile(path, dtype=np.float32)
        points = flat.reshape(-1, features)
        assert implausible(points) == [], path
        assert scan_order_ratio(points) < 0.1, path
        assert fitting_features(flat, exclude=0) == [features], path  # the only count that keeps the scan order


def test_synthetic_world_points_are_plausible(tmp_path):
    from hqov3d.synth.world import SynthConfig, generate_world

    generate_world(tmp_path, SynthConfig(scenes=1, samples_per_scene=1, sweeps_per_sample=1, seed=5), progress=False)
    files = sorted(tmp_path.glob("s*/LIDAR_TOP/*.pcd.bin"))  # samples/ and sweeps/
    assert len(files) == 2
    for path in files:
        assert implausible(np.fromfile(path, dtype=np.float32).reshape(-1, 5)) == [], path


def test_wrong_layouts_are_implausible():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-50, 50, (3000, 3)).astype(np.float32)
    assert "intensity" in implausible(xyz.reshape(-1, 4))[0]  # an x, y, z file read as 4 features
    pts = np.column_stack([xyz, rng.uniform(0, 255, 3000), rng.integers(0, 32, 3000)]).astype(np.float32)
    assert implausible(pts) == []
    assert any("ring" in why for why in implausible(np.column_stack([xyz, pts[:, 3], pts[:, 3]])))
    far = pts.copy()
    far[:600, 0] = 1e7
    assert "beyond 1000 m" in implausible(far)[0]


def test_binary_zeros_are_not_taken_for_text(tmp_path):
    (tmp_path / "zeros.bin").write_bytes(b"\0" * 4000)
    (tmp_path / "notes.bin").write_text("x y z intensity\n" * 100)
    assert sniff_not_points(tmp_path / "zeros.bin") is None
    assert sniff_not_points(tmp_path / "notes.bin").startswith("a text file (it starts with 'x y z intensity')")
