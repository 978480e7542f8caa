"""The point-layout checks pass every real point file shipped (no false alarm) and name the count that fits."""
from __future__ import annotations

import gzip
import pickle

import numpy as np
import pytest

from hqov3d.data import open_dataset
from hqov3d.data.io import load_pickle_safely, read_point_file
from hqov3d.data.point_layout import fitting_features, implausible, scan_order_ratio, sniff_not_points
from hqov3d.errors import DataError
from tests.support.shared import DATA, KITTI_ROOT, NUSCENES_DEMO_INFO, need

NUSCENES = ("x", "y", "z", "intensity", "ring")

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
    from hqov3d.pipeline.synth import SynthConfig, generate_world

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
    assert implausible(pts) == [] and implausible(pts, NUSCENES) == []
    floats = np.column_stack([xyz, pts[:, 3], pts[:, 3]])
    assert any("ring (feature 5)" in why for why in implausible(floats, NUSCENES))
    assert implausible(floats) == [] == implausible(floats, NUSCENES[:4] + ("time_lag",))  # a free float
    far = pts.copy()
    far[:600, 0] = 1e7
    assert "beyond 1000 m" in implausible(far)[0]


def test_binary_zeros_are_not_taken_for_text(tmp_path):
    (tmp_path / "zeros.bin").write_bytes(b"\0" * 4000)
    (tmp_path / "notes.bin").write_text("x y z intensity\n" * 100)
    assert sniff_not_points(tmp_path / "zeros.bin") is None
    assert sniff_not_points(tmp_path / "notes.bin").startswith("a text file (it starts with 'x y z intensity')")


def nuscenes_scan() -> np.ndarray:
    return np.fromfile(next(need(DATA / "nuscenes_demo").glob("samples/LIDAR_TOP/*.pcd.bin")), np.float32)


def mmdet3d_info(tmp_path, points: np.ndarray):
    """The demo info file, its one frame's LiDAR file replaced by ``points`` (no cameras)."""
    info = load_pickle_safely(need(NUSCENES_DEMO_INFO))
    entry = info["data_list"][0]
    points.astype(np.float32).tofile(tmp_path / "points.bin")
    entry["lidar_points"].update(lidar_path=str(tmp_path / "points.bin"), num_pts_feats=points.shape[1])
    entry["images"] = {}
    (tmp_path / "infos.pkl").write_bytes(pickle.dumps(info))
    return open_dataset(tmp_path / "infos.pkl").load_frame(entry["token"])


def test_merged_sweeps_with_a_time_lag_column_load(tmp_path):
    pts = nuscenes_scan().reshape(-1, 5).copy()
    pts[:, 4] = np.random.default_rng(0).choice([0.0, 0.05, 0.1, 0.15, 0.2, 0.25], len(pts))  # s, not a ring
    frame = mmdet3d_info(tmp_path, pts)
    assert np.array_equal(frame.points, pts)
    path = tmp_path / "points.bin"
    assert np.array_equal(read_point_file(path, 5, channels=NUSCENES[:4] + ("time_lag",)), pts)
    with pytest.raises(DataError, match=r"ring \(feature 5\) is not a whole number"):  # where it must be a ring
        read_point_file(path, 5, channels=NUSCENES)


def test_waymo_layout_with_elongation_loads(tmp_path):
    xyzi = np.fromfile(need(KITTI_ROOT / "training" / "velodyne" / "000001.bin"), np.float32).reshape(-1, 4)
    rng = np.random.default_rng(1)
    pts = np.column_stack([xyzi, rng.uniform(0, 1.5, len(xyzi)), np.zeros(len(xyzi))])  # elongation, a 6th
    assert np.array_equal(mmdet3d_info(tmp_path, pts).points, pts.astype(np.float32))


def test_first_float_starting_like_gzip_loads(tmp_path):
    pts = nuscenes_scan()
    pts[0] = 8.346465  # a real first x: float32 bytes 1f 8b 05 41
    pts.tofile(tmp_path / "scan.pcd.bin")
    assert (tmp_path / "scan.pcd.bin").read_bytes()[:2] == b"\x1f\x8b"
    assert np.array_equal(read_point_file(tmp_path / "scan.pcd.bin", 5, channels=NUSCENES).ravel(), pts)
    (tmp_path / "scan.bin.gz").write_bytes(gzip.compress(pts.tobytes()))  # a real gzip file is still refused
    with pytest.raises(DataError, match="not a raw float32 point file: this is a gzip file"):
        read_point_file(tmp_path / "scan.bin.gz", 5)


def test_channels_must_match_the_feature_count(tmp_path):
    nuscenes_scan().tofile(tmp_path / "scan.bin")
    with pytest.raises(ValueError, match="5 names starting with x, y, z"):
        read_point_file(tmp_path / "scan.bin", 5, channels=("x", "y", "z", "intensity"))
