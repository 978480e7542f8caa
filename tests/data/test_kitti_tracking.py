"""The real KITTI tracking sequence (image_02 and right-camera-only frames) and KITTI object frames without images."""
from __future__ import annotations

import logging
from collections import Counter
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from hqov3d.data import detect_format, open_dataset
from hqov3d.data.kitti import KittiDataset
from hqov3d.data.kitti_tracking import KittiTrackingDataset
from hqov3d.errors import DataError
from hqov3d.geometry.boxes import count_points_in_boxes, points_in_boxes
from hqov3d.geometry.iou import iou_2d_paired
from hqov3d.seeker.gt2d import GroundTruthSeeker
from tests.support.shared import DATA, need

TRACKING = DATA / "kitti_tracking" / "training"
LIDAR_ONLY = DATA / "kitti_lidar_only" / "training"
LEFT = [f"0000_{i:06d}" for i in (0, 4, 8, 12, 16)]
RIGHT = [f"0000_{i:06d}" for i in range(140, 145)]
LIDAR_ONLY_IDS = ["000142", "000152", "000157", "000177", "000190", "007475"]


@pytest.fixture(scope="module")
def tracking_root() -> Path:
    return need(TRACKING)


@pytest.fixture(scope="module")
def tracking(tracking_root) -> KittiTrackingDataset:
    return KittiTrackingDataset(tracking_root.parent)


@pytest.fixture(scope="module")
def frames(tracking) -> dict:
    return {fid: tracking.load_frame(fid) for fid in tracking.frame_ids()}


@pytest.fixture(scope="module")
def lidar_only_root() -> Path:
    return need(LIDAR_ONLY)


def _link_copy(src: Path, dst: Path, skip: tuple[str, ...] = (), drop: tuple[str, ...] = ()) -> Path:
    """A tmp copy of a KITTI split made of symlinks (never written through); ``skip`` files (relative paths) are
    left out, ``drop`` folders too."""
    for path in sorted(src.rglob("*")):
        rel = path.relative_to(src)
        if path.is_file() and str(rel) not in skip and not any(str(rel).startswith(d + "/") for d in drop):
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            (dst / rel).symlink_to(path)
    return dst


def test_all_scans_load_with_their_camera(tracking, frames):
    assert tracking.frame_ids() == LEFT + RIGHT
    assert tracking.camera_names() == ["image_02", "image_03"]
    for fid, frame in frames.items():
        assert frame.dataset == "kitti-tracking" and frame.meta["sequence"] == "0000"
        assert frame.meta["frame_index"] == int(fid[5:])
        assert list(frame.cameras) == (["image_02"] if fid in LEFT else ["image_03"])
        assert 10_000 < len(frame.points) < 40_000  # a 360-degree scan of ~120k points cropped to the view
        assert frame.meta["label_bbox2d_camera"] == "image_02"
    assert frames[RIGHT[0]].meta["missing_images"] == [str(TRACKING / "image_02" / "0000" / "000140.png")]
    assert "missing_images" not in frames[LEFT[0]].meta


def test_class_counts_and_dontcare(tracking, frames):
    counts = Counter(n for f in frames.values() for n in f.gt_names)
    assert counts == {"Car": 39, "Van": 18, "Cyclist": 10, "Pedestrian": 7}  # 12 DontCare lines are regions
    assert tracking.summary().class_counts == counts
    assert [len(frames[f].gt_names) for f in LEFT] == [3] * 5
    assert tracking.annotations(RIGHT[0]).track_ids == frames[RIGHT[0]].gt_track_ids


def test_track_ids_follow_the_same_object(frames):
    ids = list(frames)
    assert frames[LEFT[0]].gt_track_ids == ("0", "1", "2") and frames[LEFT[2]].gt_track_ids == ("0", "1", "3")
    followed = 0
    for a, b in pairwise(ids):
        fa, fb = frames[a], frames[b]
        gap = fb.meta["frame_index"] - fa.meta["frame_index"]  # 10 Hz scans
        if gap > 4:
            continue  # frames 16 -> 140: 12 s apart
        dist = np.linalg.norm(fa.gt_boxes[:, None, :3] - fb.gt_boxes[None, :, :3], axis=2)
        for i, track in enumerate(fa.gt_track_ids):
            if track in fb.gt_track_ids:
                j = fb.gt_track_ids.index(track)
                # the same object: the nearest box of the next frame, < 10 m/s away (ego: ~7 m/s), same size
                assert dist[i].argmin() == j and dist[i, j] < 1.0 * gap, (a, track, dist[i])
                np.testing.assert_allclose(fa.gt_boxes[i, 3:6], fb.gt_boxes[j, 3:6])
                followed += 1
    assert followed == 58  # the objects seen in both frames of the 8 pairs 4 or fewer scans apart


def test_projected_3d_labels_match_their_2d_boxes_in_image_02(frames):
    ious = []
    for fid in LEFT:
        frame = frames[fid]
        boxes2d, visible = frame.camera("image_02").project_boxes(frame.gt_boxes)
        assert visible.all()
        ious += iou_2d_paired(boxes2d, frame.meta["label_bbox2d"]).tolist()
    assert np.mean(ious) > 0.9, ious


def test_right_camera_frames_project_with_p3(frames):
    ious = []
    for fid in RIGHT:
        frame = frames[fid]
        cam = frame.camera("image_03")
        boxes2d, visible = cam.project_boxes(frame.gt_boxes)
        assert visible.all()
        assert (boxes2d[:, :2] >= 0).all() and (boxes2d[:, 2] <= 1242).all() and (boxes2d[:, 3] <= 375).all()
        # P3 vs P2: a point at depth z moves by (P3[0,3] - P2[0,3]) / z = -384.4 px / z from image_02 to image_03
        rect = frame.meta["rect_from_lidar"]
        depth = (frame.gt_boxes[:, :3] @ rect[:3, :3].T + rect[:3, 3])[:, 2]
        shifted = frame.meta["label_bbox2d"].copy()
        shifted[:, [0, 2]] = np.clip(shifted[:, [0, 2]] - 384.38 / depth[:, None], 0, 1242)
        whole = frame.meta["label_truncated"] == 0
        ious += iou_2d_paired(boxes2d[whole], shifted[whole]).tolist()
        # LiDAR points inside each box project inside its projected box
        inside = points_in_boxes(frame.xyz, frame.gt_boxes)
        proj = cam.project_points(frame.xyz)
        assert inside[:, frame.meta["label_occluded"] == 0].sum(axis=0).min() >= 50  # visible objects have points
        for j in range(len(frame.gt_boxes)):
            uv = proj.uv[inside[:, j] & proj.in_image]
            x1, y1, x2, y2 = boxes2d[j]
            assert ((uv[:, 0] >= x1 - 1) & (uv[:, 0] <= x2 + 1) & (uv[:, 1] >= y1 - 1) & (uv[:, 1] <= y2 + 1)).all()
    assert np.mean(ious) > 0.85, ious


def test_gt2d_uses_label_boxes_in_image_02_and_projects_into_image_03(frames):
    seeker = GroundTruthSeeker()
    right = frames[RIGHT[0]]
    dets = seeker.detect(right, {"Car": "Car"})
    assert len(dets) == 8 and {d.camera for d in dets} == {"image_03"}
    boxes2d, _ = right.camera("image_03").project_boxes(right.gt_boxes)
    for d in dets:
        np.testing.assert_allclose(d.box, boxes2d[d.gt_index])
    left = frames[LEFT[0]]
    dets = seeker.detect(left, {"Van": "Van", "Cyclist": "Cyclist"})
    assert [d.camera for d in dets] == ["image_02"] * 2
    for d in dets:
        np.testing.assert_allclose(d.box, left.meta["label_bbox2d"][d.gt_index])


def test_format_detection_and_sequence_split(tracking_root):
    assert detect_format(tracking_root.parent) == "kitti-tracking" == detect_format(tracking_root)
    assert len(open_dataset(tracking_root.parent, split="0000")) == 10
    assert len(open_dataset(tracking_root.parent, split="training")) == 10
    assert len(open_dataset(tracking_root, split="training")) == 10
    assert open_dataset(tracking_root, split="0").sequences == ["0000"]
    with pytest.raises(DataError, match="unknown sequence\\(s\\) 9999; this split has 0000"):
        open_dataset(tracking_root.parent, split="9999")
    with pytest.raises(DataError, match="no frame '0000_000001'"):
        open_dataset(tracking_root).load_frame("0000_000001")


def test_missing_scan_and_images_are_reported(tracking_root, tmp_path):
    root = _link_copy(tracking_root, tmp_path / "training", skip=("velodyne/0000/000008.bin",), drop=("image_03",))
    ds = KittiTrackingDataset(tmp_path)
    assert "0000_000008" not in ds.frame_ids() and len(ds) == 9
    assert ds.missing_frames() == {"0000_000008": "no velodyne/0000/000008.bin"}
    summary = ds.summary()
    assert "0000_000008: no velodyne/0000/000008.bin" in summary.details["not loadable"]
    assert summary.details["images"].startswith("image_02 4 frames, image_03 only 0, none 5")
    assert ds.camera_names() == ["image_02"]
    frame = ds.load_frame(RIGHT[0])  # no image: no camera, points cropped to image_02's nominal view
    assert frame.cameras == {}
    assert frame.meta["missing_images"] == [str(root / c / "0000" / "000140.png") for c in ("image_02", "image_03")]
    counts = count_points_in_boxes(frame.xyz, frame.gt_boxes)
    assert 10_000 < len(frame.points) < 40_000 and (counts[frame.meta["label_occluded"] == 0] >= 50).all()


def test_calibration_with_tracking_key_names(tracking_root, tmp_path, frames):
    # the shipped calib/0000.txt uses the object benchmark's keys; the tracking devkit's names must read the same
    _link_copy(tracking_root, tmp_path / "training", skip=("calib/0000.txt",))
    text = (tracking_root / "calib" / "0000.txt").read_text()
    assert "R0_rect:" in text and "Tr_velo_to_cam:" in text
    calib = tmp_path / "training" / "calib" / "0000.txt"
    calib.parent.mkdir()
    calib.write_text(text.replace("R0_rect:", "R_rect:").replace("Tr_velo_to_cam:", "Tr_velo_cam:"))
    frame = KittiTrackingDataset(tmp_path).load_frame(RIGHT[0])
    np.testing.assert_array_equal(frame.gt_boxes, frames[RIGHT[0]].gt_boxes)
    np.testing.assert_array_equal(frame.camera("image_03").lidar2cam, frames[RIGHT[0]].camera("image_03").lidar2cam)


@pytest.mark.parametrize("edit, message", [
    (lambda f: f[:-1], "line 3: 16 fields, expected 17 or 18"),
    (lambda f: f[:12] + ["abc"] + f[13:], "line 3: could not convert string to float: 'abc'"),
    (lambda f: f[:1] + ["x"] + f[2:], "line 3: track id 'x' is not an integer"),
])
def test_bad_tracking_label_line(tracking_root, tmp_path, edit, message):
    label = _edited_label_copy(tracking_root, tmp_path, edit)
    with pytest.raises(DataError, match=message) as err:
        KittiTrackingDataset(tmp_path).load_frame(LEFT[0])
    assert str(label) in str(err.value) and "frame 0000_000000" in str(err.value)


def _edited_label_copy(tracking_root: Path, tmp_path: Path, edit) -> Path:
    _link_copy(tracking_root, tmp_path / "training", skip=("label_02/0000.txt",))
    lines = (tracking_root / "label_02" / "0000.txt").read_text().splitlines()
    lines[2] = " ".join(edit(lines[2].split()))  # the Van of frame 0
    label = tmp_path / "training" / "label_02" / "0000.txt"
    label.parent.mkdir()
    label.write_text("\n".join(lines) + "\n")
    return label


@pytest.mark.parametrize("edit, why", [
    (lambda f: f[:10] + ["0"] + f[11:], "non-positive size"),
    (lambda f: f[:11] + ["-1.5"] + f[12:], "non-positive size"),
    (lambda f: f[:13] + ["nan"] + f[14:], "non-finite values"),
    (lambda f: f[:14] + ["inf"] + f[15:], "non-finite values"),
])
def test_one_bad_tracking_annotation_drops_only_that_box(tracking_root, tmp_path, caplog, frames, edit, why):
    label = _edited_label_copy(tracking_root, tmp_path, edit)
    with caplog.at_level(logging.WARNING):
        frame = KittiTrackingDataset(tmp_path).load_frame(LEFT[0])
    good = frames[LEFT[0]]
    assert len(frame.gt_boxes) == len(good.gt_boxes) - 1 and "Van" in good.gt_names and "Van" not in frame.gt_names
    msg = next(r.getMessage() for r in caplog.records if "dropping annotation" in r.getMessage())
    assert str(label) in msg and "frame 0000_000000" in msg and "line 3" in msg and why in msg


def test_lidar_only_object_frames(lidar_only_root):
    assert detect_format(lidar_only_root.parent) == "kitti"
    ds = open_dataset(lidar_only_root.parent)
    assert ds.frame_ids() == LIDAR_ONLY_IDS and ds.camera_names() == []
    names = []
    for fid in ds.frame_ids():
        frame = ds.load_frame(fid)
        assert frame.cameras == {}
        assert frame.meta["missing_images"] == [str(lidar_only_root / "image_2" / f"{fid}.png")]
        assert 5_000 < len(frame.points) < 40_000  # cropped to the nominal camera view
        counts = count_points_in_boxes(frame.xyz, frame.gt_boxes)
        assert (counts[frame.meta["label_occluded"] == 0] > 0).all()
        names += frame.gt_names
        assert GroundTruthSeeker().detect(frame, {"Car": "Car"}) == []  # no camera, no 2D boxes
    assert Counter(names) == {"Car": 31, "Pedestrian": 8, "Cyclist": 4, "Van": 2, "Truck": 1, "Misc": 5,
                              "Person_sitting": 2}
    assert ds.summary().details["images"] == "none: no image_2/ folder, 6 frames load LiDAR-only (no cameras)"


def test_object_frames_without_scan_or_label_are_counted(lidar_only_root, tmp_path):
    _link_copy(lidar_only_root, tmp_path / "training", skip=("velodyne/000152.bin", "label_2/000157.txt"))
    ds = KittiDataset(tmp_path)
    assert "000152" not in ds.frame_ids()
    assert ds.missing_frames() == {"000152": "no velodyne/000152.bin"}
    details = ds.summary().details
    assert details["labels"] == "1 frames have no label_2/<id>.txt (no boxes)"
    assert "000152: no velodyne/000152.bin" in details["not loadable"]
    assert len(ds.load_frame("000157").gt_boxes) == 0
