"""The real Argoverse 1 sample log: points, poses, calibration against the image, boxes, tracks; and bad input."""
from __future__ import annotations

import json
import math
import os
import tracemalloc
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from hqov3d.data import detect_format, open_dataset
from hqov3d.data.argoverse import ArgoverseDataset
from hqov3d.data.ply import read_ply, read_ply_vertices
from hqov3d.errors import DataError
from hqov3d.geometry.boxes import count_points_in_boxes, points_in_boxes
from hqov3d.geometry.projection import project_points
from hqov3d.geometry.transforms import check_rigid, pose_matrix
from tests.support.files import LOG, log_copy
from tests.support.shared import need

CAM = "stereo_front_left"
README_COUNTS = {"VEHICLE": 838, "ON_ROAD_OBSTACLE": 205, "PEDESTRIAN": 87, "LARGE_VEHICLE": 73,
                 "OTHER_MOVER": 15, "MOTORCYCLE": 11, "BICYCLIST": 3}


@pytest.fixture(scope="module")
def argo_log() -> Path:
    need(LOG / "lidar")
    return LOG


@pytest.fixture(scope="module")
def ds(argo_log) -> ArgoverseDataset:
    return ArgoverseDataset(argo_log)


@pytest.fixture(scope="module")
def frames(ds) -> list:
    return [ds.load_frame(f) for f in ds.frame_ids()]


def test_all_frames_load_with_points_poses_and_cameras(ds, frames):
    ids = ds.frame_ids()
    assert len(ids) == 20 and ids == sorted(ids) and len(set(ids)) == 20
    for fid, fr in zip(ids, frames):
        assert fr.dataset == "argoverse" and fr.meta["log_id"] == "sample_log" == ds.log_of(fid)
        assert fr.point_channels == ("x", "y", "z", "intensity", "ring")
        assert fr.points.dtype == np.float32 and 85_000 < len(fr.points) < 95_000
        assert fr.points[:, 3].min() >= 0 and fr.points[:, 3].max() <= 255
        ring = fr.channel("ring")
        assert np.array_equal(ring, np.round(ring)) and set(np.unique(ring)) <= set(range(32))
        assert math.isclose(fr.timestamp, int(fid) * 1e-9)
        assert list(fr.cameras) == [CAM] and fr.meta["cameras_without_image"] == []
        assert fr.camera(CAM).image_size == (2464, 2056) and fr.meta["image_gap_s"][CAM] < 0.03
        assert fr.gt_track_ids is not None and len(fr.gt_track_ids) == len(fr.gt_boxes) > 0
    # The same cloud as a plain PLY read.
    raw = read_ply(ds.point_file(ids[0]))
    np.testing.assert_array_equal(frames[0].points[:, 2], raw["z"])
    assert ds.camera_names() == [CAM] and ds.missing_frames() == {}


def test_box_counts_match_the_readme(ds):
    counts = Counter(n for f in ds.frame_ids() for n in ds.annotations(f).names)
    assert dict(counts) == README_COUNTS
    summary = ds.summary()
    assert summary.boxes == 1232 and summary.class_counts == README_COUNTS
    assert summary.details["images"].startswith(f"{CAM} 20/20 frames") and summary.details["unlabelled"].startswith("0")


def test_lidar2global_is_rigid_and_matches_the_pose_files(ds, frames):
    assert len(frames) == len(ds.frame_ids()) == 20
    for fid, fr in zip(ds.frame_ids(), frames):
        pose = json.loads((LOG / "poses" / f"city_SE3_egovehicle_{fid}.json").read_text())
        expected = pose_matrix(pose["translation"], pose["rotation"])  # pyquaternion: an independent conversion
        check_rigid(ds.lidar2global(fid))
        np.testing.assert_allclose(ds.lidar2global(fid), expected, atol=1e-9)
        np.testing.assert_allclose(fr.lidar2global, expected, atol=1e-9)


def test_points_land_in_the_image_where_the_camera_looks(frames):
    """LiDAR points ahead of the car (inside the camera's field of view in the egovehicle frame) project into
    the image; points behind it never do."""
    assert len(frames) == 20
    for fr in frames:
        cam = fr.camera(CAM)
        xyz = fr.xyz.astype(np.float64)
        ahead = (xyz[:, 0] > 5) & (xyz[:, 0] < 80) & (np.abs(xyz[:, 1]) < 0.25 * xyz[:, 0]) \
            & (np.abs(xyz[:, 2] - 1.36) < 0.2 * xyz[:, 0])
        assert ahead.sum() > 5000
        in_image = cam.project_points(fr.points).in_image
        assert in_image[ahead].mean() > 0.99
        assert not in_image[xyz[:, 0] < 0].any()


def _intensity_brightness(img: np.ndarray, uv: np.ndarray, intensity: np.ndarray, shift=(0, 0)) -> float:
    q = np.clip((uv + np.asarray(shift)).astype(int), 0, [img.shape[1] - 1, img.shape[0] - 1])
    return float(np.corrcoef(img[q[:, 1], q[:, 0]], intensity)[0, 1])


@pytest.mark.parametrize("index", [0, 1, 19])
def test_calibration_aligns_painted_road_markings(frames, index):
    """Painted crosswalk stripes are bright in the image and reflective to the LiDAR: ground points' intensity
    correlates with the pixels they project on, and shifting the projection by any offset up to 40 px does not
    beat the calibration by more than a few pixels."""
    fr = frames[index]
    cam = fr.camera(CAM)
    img = cam.load_image().mean(axis=2)
    proj = cam.project_points(fr.points)
    ground = proj.in_image & (fr.points[:, 2] < 0.0) & (proj.depth < 30)
    uv, inten = proj.uv[ground], fr.points[ground, 3]
    grid = {(du, dv): _intensity_brightness(img, uv, inten, (du, dv))
            for du in range(-40, 41, 4) for dv in range(-40, 41, 4)}
    best = max(grid, key=grid.get)
    assert grid[0, 0] > 0.4, grid[0, 0]
    assert max(abs(best[0]), abs(best[1])) <= 8, (best, grid[best], grid[0, 0])


def test_ego_motion_between_sweep_and_image_is_compensated(ds, frames):
    """Frame 1's image is 21 ms before the sweep at 11 m/s: without the motion compensation the near road
    markings miss."""
    fr = frames[1]
    cam = fr.camera(CAM)
    img = cam.load_image().mean(axis=2)
    cam_from_ego = ds.calibration("sample_log")[CAM][1]
    scores = {}
    for name, lidar2cam in (("compensated", cam.lidar2cam), ("raw", cam_from_ego)):
        proj = project_points(fr.points, cam.intrinsics, lidar2cam, cam.image_size)
        near_ground = proj.in_image & (fr.points[:, 2] < 0.0) & (proj.depth < 15)
        scores[name] = _intensity_brightness(img, proj.uv[near_ground], fr.points[near_ground, 3])
    assert scores["compensated"] > scores["raw"] + 0.2, scores


@pytest.mark.slow
def test_boxes_with_points_project_around_their_points(frames):
    checked = 0
    for fr in frames[::4]:
        cam = fr.camera(CAM)
        counts = count_points_in_boxes(fr.xyz, fr.gt_boxes)
        boxes2d, visible = cam.project_boxes(fr.gt_boxes)
        centre_depth = fr.gt_boxes[:, :3] @ cam.lidar2cam[2, :3] + cam.lidar2cam[2, 3]
        img = None
        for j in np.flatnonzero((counts >= 50) & visible & (centre_depth > 1)):
            inside = points_in_boxes(fr.xyz, fr.gt_boxes[j:j + 1])[:, 0]
            proj = cam.project_points(fr.points[inside])
            if proj.in_image.mean() < 0.9:  # the box leaves the image: its 2D box is clipped
                continue
            x1, y1, x2, y2 = boxes2d[j]
            uv = proj.uv[proj.in_image]
            hit = (uv[:, 0] >= x1 - 2) & (uv[:, 0] <= x2 + 2) & (uv[:, 1] >= y1 - 2) & (uv[:, 1] <= y2 + 2)
            assert hit.mean() >= 0.95, (fr.frame_id, j, fr.gt_names[j])
            img = cam.load_image() if img is None else img
            crop = img[int(y1):int(math.ceil(y2)), int(x1):int(math.ceil(x2))]
            assert crop.size and crop.std() > 5, (fr.frame_id, j)  # texture, not a blank area
            checked += 1
    assert checked >= 15, checked  # 20 boxes in the sample


def _tracks(ds) -> dict[str, list[tuple[int, str, np.ndarray, float, np.ndarray]]]:
    """Track id -> [(frame index, class, (3,) centre in the city frame, heading in the city frame, lwh, range)]."""
    out = defaultdict(list)
    for k, fid in enumerate(ds.frame_ids()):
        ann, pose = ds.annotations(fid), ds.lidar2global(fid)
        centres = ann.boxes[:, :3] @ pose[:3, :3].T + pose[:3, 3]
        heading = np.stack([np.cos(ann.boxes[:, 6]), np.sin(ann.boxes[:, 6]), np.zeros(len(ann.boxes))], 1) \
            @ pose[:3, :3].T
        for j, track in enumerate(ann.track_ids):
            out[track].append((k, ann.names[j], centres[j], math.atan2(heading[j, 1], heading[j, 0]),
                               ann.boxes[j, 3:6], float(np.hypot(*ann.boxes[j, :2]))))
    return out


def test_track_ids_are_stable_across_frames(ds):
    tracks = _tracks(ds)
    assert all(len({t[0] for t in obs}) == len(obs) for obs in tracks.values())  # once per frame
    assert all(len({t[1] for t in obs}) == 1 for obs in tracks.values())  # one class per track
    long = [obs for obs in tracks.values() if len(obs) == 20]
    assert len(long) >= 20
    for obs in long:  # in the city frame an object moves at most ~8 m between sweeps 0.4 s apart
        steps = np.linalg.norm(np.diff([t[2][:2] for t in obs], axis=0), axis=1)
        assert steps.max() < 8
        np.testing.assert_allclose([t[4] for t in obs], np.repeat([obs[0][4]], 20, axis=0), atol=0.3)


def test_length_runs_along_the_heading_of_moving_vehicles(ds):
    """Heading convention: vehicles that drive > 10 m move along their yaw (box +x, the ``length`` axis).
    Left out: slow tracks (~1 m label jitter between sweeps makes their direction of motion meaningless) and
    boxes over 60 m away (the sample has three LiDAR-less ~100 m VEHICLE tracks that move sideways to their yaw)."""
    errors = []
    for obs in _tracks(ds).values():
        obs = [t for t in obs if t[5] < 60]
        if len(obs) < 5:
            continue
        centres, yaws = np.array([t[2][:2] for t in obs]), np.array([t[3] for t in obs])
        if obs[0][1] != "VEHICLE" or np.linalg.norm(centres[-1] - centres[0]) < 10:
            continue
        steps = np.diff(centres, axis=0)
        moving = np.linalg.norm(steps, axis=1) > 1.0  # > 2.5 m/s: the direction of motion is well defined
        motion = np.arctan2(steps[moving, 1], steps[moving, 0])
        mid = np.angle(np.exp(1j * yaws[:-1][moving]) + np.exp(1j * yaws[1:][moving]))  # heading mid-step
        errors += np.abs(np.angle(np.exp(1j * (motion - mid)))).tolist()
    assert len(errors) >= 40
    errors = np.degrees(errors)  # turning while starting off leaves a few steps ~20 deg off; length across: ~90
    assert np.median(errors) < 3 and np.percentile(errors, 95) < 12 and errors.max() < 30, errors


def test_detect_format_and_split(argo_log):
    assert detect_format(argo_log) == "argoverse" and detect_format(argo_log.parent) == "argoverse"
    parent = open_dataset(argo_log.parent, split="sample_log")
    assert isinstance(parent, ArgoverseDataset) and len(parent) == 20 and list(parent.logs) == ["sample_log"]
    with pytest.raises(DataError, match=r"unknown log.*no_such_log.*logs found: \['sample_log'\]") as err:
        open_dataset(argo_log.parent, split="sample_log,no_such_log")
    assert str(argo_log.parent) in str(err.value)


def test_two_logs_and_duplicate_sweeps(argo_log, tmp_path):
    log_copy(tmp_path, "log_a")
    log_copy(tmp_path, "log_b")
    assert detect_format(tmp_path) == "argoverse"
    with pytest.raises(DataError, match="sweep .* is in logs log_a and log_b; .* must be unique"):
        open_dataset(tmp_path)  # the same sweeps twice
    ds = ArgoverseDataset(tmp_path, split="log_b")
    assert len(ds) == 20 and ds.log_of(ds.frame_ids()[0]) == "log_b"


def test_missing_labels_missing_sweeps_and_far_images(argo_log, tmp_path):
    ids = ArgoverseDataset(argo_log).frame_ids()
    root = log_copy(tmp_path)
    (root / "lidar" / f"PC_{ids[0]}.ply").unlink()
    (root / "per_sweep_annotations_amodal" / f"tracked_object_labels_{ids[1]}.json").unlink()
    ds = ArgoverseDataset(root, max_image_gap_s=0.001)
    assert len(ds) == 19 and ds.missing_frames() == {ids[0]: f"no lidar/PC_{ids[0]}.ply"}
    assert len(ds.annotations(ids[1]).boxes) == 0
    frame = ds.load_frame(ids[1])
    assert frame.cameras == {} and frame.meta["cameras_without_image"] == [CAM] and len(frame.gt_boxes) == 0
    details = ds.summary().details
    assert details["images"].startswith(f"{CAM} 0/19 frames") and details["unlabelled"].startswith("1 ")
    assert "not loadable" in details


def _ply_bytes(fields: str, count: int | str, body: bytes, fmt: str = "binary_little_endian") -> bytes:
    return f"ply\nformat {fmt} 1.0\nelement vertex {count}\n{fields}end_header\n".encode() + body


def test_truncated_ply_body(argo_log, tmp_path):
    ids = ArgoverseDataset(argo_log).frame_ids()
    name = f"lidar/PC_{ids[2]}.ply"
    ds = ArgoverseDataset(log_copy(tmp_path, replace={name: (argo_log / name).read_bytes()[:-100]}))
    with pytest.raises(DataError, match="truncated PLY body") as err:
        ds.load_frame(ids[2])
    assert f"PC_{ids[2]}.ply" in str(err.value) and f"frame {ids[2]}" in str(err.value)
    assert len(list(ds.iter_frames(skip_bad=True))) == 19


def test_absurd_vertex_count_fails_before_allocating(argo_log, tmp_path):
    ids = ArgoverseDataset(argo_log).frame_ids()
    name = f"lidar/PC_{ids[0]}.ply"
    raw = (argo_log / name).read_bytes()
    count = raw.split(b"element vertex ")[1].split(b"\n")[0]
    ds = ArgoverseDataset(log_copy(tmp_path, replace={name: raw.replace(count, b"1000000000000", 1)}))
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match="declares 1000000000000 vertices") as err:
            ds.load_frame(ids[0])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 5_000_000 and f"frame {ids[0]}" in str(err.value)
    assert len(ds.load_frame(ids[1]).points) > 85_000


def test_calibration_without_the_stereo_camera(argo_log, tmp_path):
    calib = json.loads((argo_log / "vehicle_calibration_info.json").read_text())
    calib["camera_data_"] = [c for c in calib["camera_data_"] if c["key"] != f"image_raw_{CAM}"]
    ds = ArgoverseDataset(log_copy(tmp_path, replace={"vehicle_calibration_info.json": json.dumps(calib).encode()}))
    fid = ds.frame_ids()[0]
    with pytest.raises(DataError, match=f"no calibration entry 'image_raw_{CAM}'") as err:
        ds.load_frame(fid)
    assert "vehicle_calibration_info.json" in str(err.value) and f"frame {fid}" in str(err.value)
    assert len(ds.annotations(fid).boxes) == 63  # the labels do not need the calibration


def test_malformed_label_json_and_tilted_box(argo_log, tmp_path):
    ids = ArgoverseDataset(argo_log).frame_ids()
    name = f"per_sweep_annotations_amodal/tracked_object_labels_{ids[0]}.json"
    boxes = json.loads((argo_log / name).read_text())
    boxes[2]["rotation"] = {"x": 0.5, "y": 0.0, "z": 0.0, "w": math.sqrt(0.75)}  # 60 degrees of roll
    ds = ArgoverseDataset(log_copy(tmp_path, replace={name: json.dumps(boxes).encode()}))
    with pytest.raises(DataError, match="box 2: roll/pitch tilt"):
        ds.annotations(ids[0])
    (tmp_path / "log_copy" / name).write_text('[{"center": ')
    with pytest.raises(DataError, match="label file is not valid JSON"):
        ds.annotations(ids[0])


def test_nonfinite_points_error_or_drop(argo_log, tmp_path):
    ids = ArgoverseDataset(argo_log).frame_ids()
    name = f"lidar/PC_{ids[0]}.ply"
    raw = (argo_log / name).read_bytes()
    head = raw.index(b"end_header\n") + len(b"end_header\n")
    data = read_ply_vertices(argo_log / name).copy()
    data["x"][[3, 10, 20]] = [np.nan, np.inf, np.nan]
    root = log_copy(tmp_path, replace={name: raw[:head] + data.tobytes()})
    with pytest.raises(DataError, match="3 of .* points have NaN/inf"):
        ArgoverseDataset(root).load_frame(ids[0])
    assert len(ArgoverseDataset(root, nonfinite="drop").load_frame(ids[0]).points) == len(data) - 3


@pytest.mark.parametrize("content, match", [
    (_ply_bytes("property float x\n", 2, b"\0" * 8, fmt="ascii"), "only binary_little_endian"),
    (_ply_bytes("property float x\n", 2, b"\0" * 8, fmt="binary_big_endian"), "only binary_little_endian"),
    (_ply_bytes("property list uchar int vertex_indices\n", 2, b""), "list property"),
    (_ply_bytes("property float x\n", 2, b"\0" * 9), "1 unexpected bytes"),
    (_ply_bytes("property float x\n", -1, b""), "not a non-negative integer"),
    (b"ply\nformat binary_little_endian 1.0\nelement face 1\nproperty float x\nelement vertex 1\n"
     b"property float x\nend_header\n" + b"\0" * 8, "element 'face' before 'vertex'"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n" + b"\0" * 8, "no 'end_header'"),
    (b"PK\x03\x04" + b"\0" * 100, "not a PLY file"),
])
def test_ply_reader_refuses_what_it_does_not_support(tmp_path, content, match):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(DataError, match=match) as err:
        read_ply_vertices(path, "f0")
    assert str(path) in str(err.value) and "frame f0" in str(err.value)


def test_ply_reader_types_and_later_elements(tmp_path):
    fields = "".join(f"property {t} {t}_v\n" for t in ("char", "uint8", "int16", "ushort", "int32", "uint",
                                                         "float", "float64"))
    dtype = np.dtype([("char_v", "i1"), ("uint8_v", "u1"), ("int16_v", "<i2"), ("ushort_v", "<u2"),
                      ("int32_v", "<i4"), ("uint_v", "<u4"), ("float_v", "<f4"), ("float64_v", "<f8")])
    data = np.array([(-1, 255, -300, 60000, -7, 4_000_000_000, 1.5, -2.25)] * 3, dtype=dtype)
    path = tmp_path / "ok.ply"
    header = f"ply\nformat binary_little_endian 1.0\ncomment hi\nelement vertex 3\n{fields}" \
             "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    path.write_bytes(header.encode() + data.tobytes() + bytes([3]) + np.arange(3, dtype="<i4").tobytes())
    out = read_ply(path)
    assert list(out) == list(dtype.names)
    for name in dtype.names:
        np.testing.assert_array_equal(out[name], data[name])
    assert os.path.getsize(path) > len(header) + data.nbytes
