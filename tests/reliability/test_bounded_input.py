"""Bounded input: points beyond any sensor's range, files of the wrong layout or kind, and hostile sizes in a
detections file end in a clear error naming the file (or a logged drop / skip), never a silent wrong box, and
nothing is decoded or allocated for a size that is absurd. No input file is ever written to."""
from __future__ import annotations

import json
import logging
import pickle
import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from hqov3d.data import open_dataset
from hqov3d.data.io import MAX_POINT_RANGE_M, load_pickle_safely, read_point_file
from hqov3d.data.kitti import KittiDataset
from hqov3d.errors import DataError
from hqov3d.seeker import detections_file
from hqov3d.seeker.detections_file import FileSeeker, load_detections
from hqov3d.seeker.rle import decode_rle
from tests.support.files import FRAME, LOG, TOKEN, digest, kitti_copy, log_copy
from tests.support.shared import NUSCENES_DEMO_INFO, need


def velo(root: Path) -> Path:
    return root / "velodyne" / f"{FRAME}.bin"


def nuscenes_points() -> Path:
    info = load_pickle_safely(need(NUSCENES_DEMO_INFO))
    return NUSCENES_DEMO_INFO.parent / "samples" / "LIDAR_TOP" / info["data_list"][0]["lidar_points"]["lidar_path"]


# ------------------------------------------------------------------------------------------------ points


def test_points_beyond_range_are_bad_input_like_nan(tmp_path, caplog):
    root = kitti_copy(tmp_path)
    pts = np.fromfile(velo(root), dtype=np.float32).reshape(-1, 4)
    pts[[10, 20, 30], 0] = 5000.0  # beyond any sensor (still finite)
    pts[40, 2] = -2 * MAX_POINT_RANGE_M
    pts[50, 1] = np.nan
    pts.tofile(velo(root))
    before = digest(root)
    with pytest.raises(DataError, match=r"5 of 120268 points have NaN/inf values \(1\) or a coordinate beyond "
                                         r"1000 m .*\(4\)") as err:
        KittiDataset(root).load_frame(FRAME)
    assert str(velo(root)) in str(err.value) and f"frame {FRAME}" in str(err.value)
    with caplog.at_level(logging.WARNING):
        frame = KittiDataset(root, fov_only=False, nonfinite="drop").load_frame(FRAME)
    assert len(frame.points) == 120268 - 5 and np.abs(frame.xyz).max() <= MAX_POINT_RANGE_M
    assert any(str(velo(root)) in r.getMessage() and "dropping 5 points" in r.getMessage() for r in caplog.records)
    assert digest(root) == before


def test_only_far_points_name_the_range(tmp_path, caplog):
    root = kitti_copy(tmp_path)
    pts = np.fromfile(velo(root), dtype=np.float32).reshape(-1, 4)
    pts[:3, 1] = 1e6
    pts.tofile(velo(root))
    with pytest.raises(DataError, match=r"3 of 120268 points have a coordinate beyond 1000 m"):
        read_point_file(velo(root), 4, FRAME)
    with caplog.at_level(logging.WARNING):
        assert len(read_point_file(velo(root), 4, FRAME, nonfinite="drop")) == 120268 - 3
    assert "dropping 3 points with a coordinate beyond 1000 m" in caplog.text


def test_argoverse_points_beyond_range(tmp_path, caplog):
    from hqov3d.data.argoverse import ArgoverseDataset
    from hqov3d.data.ply import read_ply_vertices

    need(LOG / "lidar")
    fid = ArgoverseDataset(LOG).frame_ids()[0]
    name = f"lidar/PC_{fid}.ply"
    raw = (LOG / name).read_bytes()
    data = read_ply_vertices(LOG / name).copy()
    data["z"][[5, 6]] = 3e4
    root = log_copy(tmp_path, replace={name: raw[:raw.index(b"end_header\n") + 11] + data.tobytes()})
    with pytest.raises(DataError, match=r"2 of \d+ points have a coordinate beyond 1000 m") as err:
        ArgoverseDataset(root).load_frame(fid)
    assert f"PC_{fid}.ply" in str(err.value) and f"frame {fid}" in str(err.value)
    with caplog.at_level(logging.WARNING):
        assert len(ArgoverseDataset(root, nonfinite="drop").load_frame(fid).points) == len(data) - 2
    assert "dropping 2 points with a coordinate beyond 1000 m" in caplog.text


def test_kitti_scan_read_as_five_features_says_four_fit(tmp_path):
    root = kitti_copy(tmp_path)
    pts = np.fromfile(velo(root), dtype=np.float32).reshape(-1, 4)
    keep = len(pts) - len(pts) % 5  # a whole number of 5-float records too
    pts[:keep].tofile(velo(root))
    before = digest(root)
    with pytest.raises(DataError, match=r"read as 5 float32 features per point, the values are implausible .*ring .*"
                                        r"it reads plausibly as 4 features per point \(x, y, z, intensity") as err:
        read_point_file(velo(root), 5, FRAME, channels=("x", "y", "z", "intensity", "ring"))  # nuScenes'
    assert str(velo(root)) in str(err.value) and f"frame {FRAME}" in str(err.value)
    # the same scan where an info file (nuScenes layout: 5 features) points to it
    info = load_pickle_safely(need(NUSCENES_DEMO_INFO))
    entry = info["data_list"][0]
    entry["lidar_points"]["lidar_path"] = str(velo(root))
    entry["images"] = {}
    (tmp_path / "infos.pkl").write_bytes(pickle.dumps(info))
    with pytest.raises(DataError, match=r"4 features per point") as err:
        open_dataset(tmp_path / "infos.pkl").load_frame(TOKEN)
    assert str(velo(root)) in str(err.value) and TOKEN in str(err.value)
    assert digest(root) == before


def test_nuscenes_sweep_read_as_four_features_says_five_fit(tmp_path):
    root = kitti_copy(tmp_path)
    shutil.copy(nuscenes_points(), velo(root))  # 34688 x 5 floats: a whole number of 4-float records as well
    before = digest(root)
    with pytest.raises(DataError, match=r"read as 4 float32 features.*intensity \(feature 4\) is negative for "
                                        r"\d+% .*plausibly as 5 features per point \(x, y, z, intensity, ring") as err:
        KittiDataset(root).load_frame(FRAME)
    assert str(velo(root)) in str(err.value) and f"frame {FRAME}" in str(err.value)
    assert digest(root) == before


def test_float64_points_fit_no_float32_count(tmp_path):
    root = kitti_copy(tmp_path)
    pts = np.fromfile(velo(root), dtype=np.float32).reshape(-1, 4)
    pts[:30000].astype(np.float64).tofile(velo(root))  # 8-byte numbers: 30000 x 8 float32 "values"
    with pytest.raises(DataError, match=r"implausible.*no float32 feature count from 3 to 8"):
        read_point_file(velo(root), 4, FRAME)


@pytest.mark.parametrize("kind, what", [("png", "a PNG image"), ("jpg", "a JPEG image"), ("text", "a text file")])
def test_image_or_text_as_point_file_is_refused_before_reading(tmp_path, monkeypatch, kind, what):
    root = kitti_copy(tmp_path)
    if kind == "png":
        shutil.copy(root / "image_2" / f"{FRAME}.png", velo(root))
    elif kind == "jpg":
        shutil.copy(next(need(NUSCENES_DEMO_INFO).parent.glob("samples/CAM_FRONT/*.jpg")), velo(root))
    else:
        velo(root).write_text("".join(f"{i}.0 {i}.5 -1.0 0.3\n" for i in range(40000)))
    before = digest(root)

    def no_decode(*args, **kwargs):
        raise AssertionError("the point file was decoded")

    monkeypatch.setattr(np, "fromfile", no_decode)
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match=f"not a raw float32 point file: this is {what}") as err:
            KittiDataset(root).load_frame(FRAME)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert str(velo(root)) in str(err.value) and f"frame {FRAME}" in str(err.value)
    assert peak < 2 * 2**20, peak
    assert digest(root) == before


def test_info_file_without_camera_entries_is_loud(tmp_path, caplog):
    from hqov3d.classes import NOVEL_CLASSES
    from hqov3d.data import DatasetSpec
    from hqov3d.pipeline.propose import ProposeConfig, run_propose

    info = load_pickle_safely(need(NUSCENES_DEMO_INFO))
    entry = info["data_list"][0]
    entry["lidar_points"]["lidar_path"] = str(nuscenes_points())
    del entry["images"]
    data = tmp_path / "data"
    data.mkdir()
    (data / "infos.pkl").write_bytes(pickle.dumps(info))
    before = digest(data)
    with caplog.at_level(logging.WARNING):
        ds = open_dataset(data / "infos.pkl")
    assert any(str(data / "infos.pkl") in r.getMessage() and "1 of 1 frames have no camera entries" in r.getMessage()
               for r in caplog.records), caplog.text
    assert ds.summary().details["images"] == "1 of 1 frames have no camera entries"
    summary = run_propose(DatasetSpec(str(data / "infos.pkl")), ProposeConfig(classes=NOVEL_CLASSES),
                          tmp_path / "out", progress=False)
    assert set(summary.failed) == {TOKEN} and "no camera" in summary.failed[TOKEN]  # not "ok" with 0 boxes
    assert digest(data) == before


# ------------------------------------------------------------------------------------------------ detections


def _write_dets(path: Path, records: list[dict]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def _rec(mask=None, frame="f0", score=0.9) -> dict:
    rec = {"frame": frame, "camera": "CAM_FRONT", "box": [100, 100, 200, 180], "score": score, "label": "truck"}
    return rec if mask is None else dict(rec, mask=mask)


def _no_decode(monkeypatch):
    from pycocotools import mask as mask_utils

    def boom(*args, **kwargs):
        raise AssertionError("an RLE was decoded")

    monkeypatch.setattr(mask_utils, "decode", boom)
    monkeypatch.setattr(mask_utils, "frPyObjects", boom)


@pytest.mark.parametrize("mask, says", [
    ({"size": [100000, 100000], "counts": "PPa0"}, r"mask size 100000x100000 is absurd"),
    ({"size": [900, 1600], "counts": [10**12, 5]}, r"run lengths sum to 1000000000005 pixels"),
    ({"size": [900, 1600], "counts": "huge"}, r"run lengths sum to|not a COCO RLE string"),
    ({"size": [900, 1600], "counts": [-5, 1440005]}, r"negative run length"),
    ({"size": [900, True], "counts": []}, r"mask size must be \[height, width\]"),
    ({"size": [900, 1600], "counts": 12}, r"COCO RLE string or a list"),
])
def test_hostile_masks_are_refused_before_decoding(tmp_path, monkeypatch, caplog, mask, says):
    if mask["counts"] == "huge":  # a compressed string with a run of 10^9 pixels
        from pycocotools import mask as mask_utils

        huge = mask_utils.frPyObjects({"size": [900, 1600], "counts": [10**9, 5]}, 900, 1600)["counts"].decode()
        mask = dict(mask, counts=huge)
    path = _write_dets(tmp_path / "dets.jsonl", [_rec(), _rec(mask)])
    before = digest(path)
    _no_decode(monkeypatch)
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match=says) as err:
            load_detections(path)
        with caplog.at_level(logging.WARNING):
            kept = load_detections(path, skip_invalid=True)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert str(path) in str(err.value) and "record 2" in str(err.value)
    assert len(kept["f0"]) == 1 and "skipped 1 invalid detection records (first: record 2" in caplog.text
    assert peak < 4 * 2**20, peak
    assert digest(path) == before


def test_mask_of_another_size_than_the_image_is_refused_before_decoding(monkeypatch):
    from pycocotools import mask as mask_utils

    small = mask_utils.encode(np.asfortranarray(np.ones((90, 160), np.uint8)))
    small["counts"] = small["counts"].decode()
    _no_decode(monkeypatch)
    with pytest.raises(ValueError, match=r"mask size \(160, 90\) differs from the image size \(1600, 900\)"):
        decode_rle(small, np.array([0, 0, 10, 10.0]), (1600, 900))


def test_valid_mask_still_decodes(tmp_path):
    from pycocotools import mask as mask_utils

    from hqov3d.data.frame import Frame
    from hqov3d.geometry.camera import Camera

    full = np.zeros((900, 1600), np.uint8)
    full[110:150, 120:170] = 1
    rle = mask_utils.encode(np.asfortranarray(full))
    rle["counts"] = rle["counts"].decode()
    seeker = FileSeeker(_write_dets(tmp_path / "dets.jsonl", [_rec(rle), _rec({"size": [900, 1600],
                                                                                 "counts": [1440000]})]))
    cam = Camera("CAM_FRONT", np.array([[1000.0, 0, 800], [0, 1000, 450], [0, 0, 1]]), np.eye(4), (1600, 900))
    frame = Frame("f0", np.ones((10, 4)), ("x", "y", "z", "intensity"), {"CAM_FRONT": cam})
    dets = seeker.detect(frame, {"truck": "truck"})
    assert len(dets) == 2 and dets[0].mask.shape == (80, 100) and dets[0].mask.sum() == 40 * 50
    assert not dets[1].mask.any()


def test_detection_count_is_capped_per_camera_by_score(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(detections_file, "MAX_DETECTIONS_PER_CAMERA", 50)  # the same cap, a smaller file
    scores = [0.1] * 10 + [0.5] * 42 + [0.9] * 3  # 55 in CAM_FRONT of f0: 5 of the 0.1s go, the last in the file
    recs = [dict(_rec(score=s), box=[100, 100, 200 + i, 180]) for i, s in enumerate(scores)]
    side = [dict(_rec(score=0.2), camera="CAM_BACK", box=[100, 100, 200 + i, 180]) for i in range(50)] \
        + [_rec(frame="f1")]  # at the cap (50 distinct ones: repeats are one detection) / another frame
    path = _write_dets(tmp_path / "dets.jsonl", recs + side)
    for skip in (False, True):
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            kept = load_detections(path, skip_invalid=skip)
        front = [r["box2d"][2] - 200 for r in kept["f0"] if r["camera"] == "CAM_FRONT"]
        assert front == [*range(5), *range(10, 55)] and len(kept["f0"]) == 100 and len(kept["f1"]) == 1
        warned = [r.getMessage() for r in caplog.records]
        assert len(warned) == 1 and str(path) in warned[0], warned
        assert "frame f0 camera CAM_FRONT: 55 detections" in warned[0] and "dropping 5" in warned[0]
