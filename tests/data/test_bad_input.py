"""Bad input gives a clear error naming the file and frame (or a logged skip where asked), never a crash."""
from __future__ import annotations

import logging
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from hqov3d.data import Frame, open_dataset
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.kitti import KittiDataset
from hqov3d.errors import DataError

TOKEN = "ca9a282c9e77460f8360f564131a8af5"


def _info_copy(src: Path, tmp: Path, edit=None, points: np.ndarray | bytes | None = None) -> Path:
    """Write a copy of the demo info into ``tmp`` (optionally edited, optionally with its own point file)."""
    info = load_pickle_safely(src)
    entry = info["data_list"][0]
    if edit:
        edit(info, entry)
    lidar_dir = tmp / "samples" / "LIDAR_TOP"
    lidar_dir.mkdir(parents=True, exist_ok=True)
    name = Path(entry["lidar_points"]["lidar_path"]).name
    original = src.parent / "samples" / "LIDAR_TOP" / name
    if points is None:
        shutil.copy(original, lidar_dir / name)
    else:
        (lidar_dir / name).write_bytes(points if isinstance(points, bytes) else points.astype(np.float32).tobytes())
    for cam in entry["images"]:  # images stay in the shared folder: point there by absolute path
        entry["images"][cam]["img_path"] = str(src.parent / "samples" / cam / entry["images"][cam]["img_path"])
    out = tmp / "infos.pkl"
    out.write_bytes(pickle.dumps(info))
    return out


def _points(src: Path) -> np.ndarray:
    info = load_pickle_safely(src)
    name = info["data_list"][0]["lidar_points"]["lidar_path"]
    return np.fromfile(src.parent / "samples" / "LIDAR_TOP" / name, dtype=np.float32).reshape(-1, 5)


def test_truncated_point_file(nuscenes_demo_info, tmp_path):
    raw = _points(nuscenes_demo_info).tobytes()[:-6]
    ds = open_dataset(_info_copy(nuscenes_demo_info, tmp_path, points=raw))
    with pytest.raises(DataError, match="truncated point file") as err:
        ds.load_frame(TOKEN)
    assert ".pcd.bin" in str(err.value) and TOKEN in str(err.value)


def test_empty_and_missing_point_file(nuscenes_demo_info, tmp_path):
    ds = open_dataset(_info_copy(nuscenes_demo_info, tmp_path, points=b""))
    with pytest.raises(DataError, match="empty point cloud"):
        ds.load_frame(TOKEN)
    next(tmp_path.glob("samples/LIDAR_TOP/*.bin")).unlink()
    with pytest.raises(DataError, match="does not exist"):
        ds.load_frame(TOKEN)


def test_nan_points_error_or_logged_drop(nuscenes_demo_info, tmp_path, caplog):
    pts = _points(nuscenes_demo_info)
    pts[:7, 0] = np.nan
    pts[7:9, 2] = np.inf
    info = _info_copy(nuscenes_demo_info, tmp_path, points=pts)
    with pytest.raises(DataError, match="9 of 34688 points have NaN/inf"):
        open_dataset(info).load_frame(TOKEN)
    with caplog.at_level(logging.WARNING):
        frame = open_dataset(info, nonfinite="drop").load_frame(TOKEN)
    assert len(frame.points) == 34688 - 9
    assert "dropping 9 points" in caplog.text


@pytest.mark.parametrize("matrix, message", [
    (np.eye(3), "must be a 4x4 rigid transform, got shape \\(3, 3\\)"),
    (np.diag([1.2, 1.0, 1.0, 1.0]), "is not rigid"),
    (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]), "last row"),
])
def test_bad_extrinsics(nuscenes_demo_info, tmp_path, matrix, message):
    def edit(info, entry):
        entry["images"]["CAM_BACK"]["lidar2cam"] = matrix.tolist()

    ds = open_dataset(_info_copy(nuscenes_demo_info, tmp_path, edit))
    with pytest.raises(DataError, match=message) as err:
        ds.load_frame(TOKEN)
    assert "CAM_BACK" in str(err.value) and TOKEN in str(err.value) and "infos.pkl" in str(err.value)


def test_bad_intrinsics(nuscenes_demo_info, tmp_path):
    def edit(info, entry):
        entry["images"]["CAM_FRONT"]["cam2img"] = [[1266.0, 0.0, 816.0], [0.0, 1266.0, 491.0]]

    with pytest.raises(DataError, match="3x3 camera matrix"):
        open_dataset(_info_copy(nuscenes_demo_info, tmp_path, edit)).load_frame(TOKEN)


def test_missing_image_and_unknown_camera(nuscenes_demo_info, tmp_path, caplog):
    path = _info_copy(nuscenes_demo_info, tmp_path)
    info = load_pickle_safely(path)
    info["data_list"][0]["images"]["CAM_FRONT"]["img_path"] = "nowhere.jpg"
    path.write_bytes(pickle.dumps(info))
    with caplog.at_level(logging.WARNING):
        frame = open_dataset(path).load_frame(TOKEN)
    assert "nowhere.jpg not found" in caplog.text  # the size falls back to nuScenes' fixed 1600x900
    with pytest.raises(DataError, match="does not exist") as err:
        frame.camera("CAM_FRONT").load_image()
    assert "nowhere.jpg" in str(err.value)
    with pytest.raises(DataError, match="no camera 'CAM_TOP'") as err:
        frame.camera("CAM_TOP")
    assert "CAM_FRONT" in str(err.value)


def test_duplicated_tokens_and_unknown_frame(nuscenes_demo_info, tmp_path):
    def edit(info, entry):
        info["data_list"].append(dict(entry))

    with pytest.raises(DataError, match=f"duplicated sample token {TOKEN}"):
        open_dataset(_info_copy(nuscenes_demo_info, tmp_path, edit))
    ds = open_dataset(nuscenes_demo_info)
    with pytest.raises(DataError, match="no frame 'nope'"):
        ds.load_frame("nope")


def test_skip_bad_frames_logs_and_continues(nuscenes_demo_info, tmp_path, caplog):
    def edit(info, entry):
        second = dict(entry)
        second["token"] = "f" * 32
        second["lidar_points"] = dict(entry["lidar_points"], lidar_path="missing.pcd.bin")
        info["data_list"].append(second)

    ds = open_dataset(_info_copy(nuscenes_demo_info, tmp_path, edit))
    with caplog.at_level(logging.WARNING):
        frames = list(ds.iter_frames(skip_bad=True))
    assert [f.frame_id for f in frames] == [TOKEN]
    assert "skipping frame" in caplog.text and "f" * 32 in caplog.text
    with pytest.raises(DataError):
        list(ds.iter_frames())


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("touch hqov3d_pwned",))


def test_malicious_and_truncated_pickles_are_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({"infos": [_Evil()]}))
    with pytest.raises(DataError, match="refusing to load posix.system|refusing to load os.system"):
        open_dataset(evil)
    assert not (tmp_path / "hqov3d_pwned").exists()
    good = pickle.dumps({"data_list": [], "metainfo": {}})
    (tmp_path / "cut.pkl").write_bytes(good[: len(good) // 2])
    with pytest.raises(DataError, match="truncated or corrupt pickle"):
        open_dataset(tmp_path / "cut.pkl")
    with pytest.raises(DataError, match="info file does not exist"):
        open_dataset(tmp_path / "absent.pkl", "mmdet3d")


def test_not_a_dataset(tmp_path):
    with pytest.raises(DataError, match="cannot tell the dataset format"):
        open_dataset(tmp_path)
    with pytest.raises(DataError, match="does not exist"):
        open_dataset(tmp_path / "nothing")


def test_frame_validation():
    with pytest.raises(DataError, match="empty point cloud") as err:
        Frame("f1", np.zeros((0, 4)), ("x", "y", "z", "intensity"), {}, source="cloud.bin")
    assert "cloud.bin: frame f1" in str(err.value)
    with pytest.raises(DataError, match="point channels"):
        Frame("f1", np.zeros((3, 4)), ("x", "y", "z"), {})
    with pytest.raises(DataError, match="2 gt boxes but 1 names"):
        Frame("f1", np.zeros((3, 3)), ("x", "y", "z"), {}, gt_boxes=np.ones((2, 7)), gt_names=("car",))


def _kitti_copy(kitti_root: Path, tmp: Path) -> Path:
    root = tmp / "training"
    for sub in ("velodyne", "image_2", "calib", "label_2"):
        (root / sub).mkdir(parents=True)
        src = next(kitti_root.joinpath(sub).glob("000001.*"))
        shutil.copy(src, root / sub / src.name)
    return root


def test_kitti_bad_calibration_labels_and_image(kitti_root, tmp_path):
    root = _kitti_copy(kitti_root, tmp_path)
    calib = root / "calib" / "000001.txt"
    text = calib.read_text()
    calib.write_text("\n".join("P2: 1 2 3 4 5 6 7 8 9" if line.startswith("P2:") else line
                               for line in text.splitlines()))
    with pytest.raises(DataError, match="P2 has 9 values, expected 12") as err:
        KittiDataset(root).load_frame("000001")
    assert "calib/000001.txt" in str(err.value) and "frame 000001" in str(err.value)
    calib.write_text(text.replace("Tr_velo_to_cam: 7.", "Tr_velo_to_cam: 9."))
    with pytest.raises(DataError, match="Tr_velo_to_cam is not rigid"):
        KittiDataset(root).load_frame("000001")
    calib.write_text(text)
    label = root / "label_2" / "000001.txt"
    label.write_text("Car 0.0 0 1.0 1 2 3\n")
    with pytest.raises(DataError, match="line 1: 7 fields, expected 15 or 16"):
        KittiDataset(root).load_frame("000001")
    label.unlink()
    (root / "image_2" / "000001.png").unlink()
    with pytest.raises(DataError, match="image of camera image_2 is missing"):
        KittiDataset(root).load_frame("000001")
