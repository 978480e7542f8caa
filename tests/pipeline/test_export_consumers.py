"""The info exports replayed through their consumers' own loading code, re-implemented here from its sources:

* OpenPCDet ``pcdet/datasets/nuscenes/nuscenes_dataset.py``: ``get_lidar_with_sweeps`` / ``get_sweep``;
* mmdetection3d 1.x ``Det3DDataset.parse_data_info`` (sweep paths through ``data_prefix``) and
  ``mmdet3d/datasets/transforms/loading.py``: ``LoadPointsFromFile`` + ``LoadPointsFromMultiSweeps``.

The points they stack must be the points this project's loader merges for the same frame and number of sweeps,
with the same transforms; ``cam_instances`` must be the boxes' projections (and, on the real demo frame, what
mmdetection3d's converter wrote).
"""
from __future__ import annotations

import copy
import os

import numpy as np
import pytest

from hqov3d.classes import BASE_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.training_sensors import OPENPCDET_MAX_SWEEPS, mmdet3d_cam_instances
from hqov3d.geometry.iou import iou_2d_paired
from hqov3d.geometry.transforms import invert_rigid
from hqov3d.pipeline.export import ExportConfig, run_export
from hqov3d.pipeline.propose import ProposeConfig, run_propose

#: mmdetection3d's NuScenesDataset ``data_prefix`` for points (its configs' values; BaseDataset joins data_root).
MMDET3D_PREFIX = {"pts": "samples/LIDAR_TOP", "sweeps": "sweeps/LIDAR_TOP"}
TOL = {"rtol": 2.5e-7, "atol": 1e-6}  # float32 rounding of the same float64 values


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A synthetic world (two keyframes, two non-key sweeps before each), a propose run, and both info exports."""
    from hqov3d.pipeline.synth import SynthConfig, generate_world

    tmp = tmp_path_factory.mktemp("consumers")
    world = tmp / "world"
    generate_world(world, SynthConfig(scenes=1, samples_per_scene=2, sweeps_per_sample=2, seed=3), progress=False)
    run_propose(DatasetSpec(str(world)), ProposeConfig(), tmp / "run", progress=False)
    out = {}
    for fmt in ("mmdet3d", "openpcdet"):
        cfg = ExportConfig(to=fmt, base_classes=BASE_CLASSES, score_threshold=0.3)
        summary = run_export(tmp / "run", DatasetSpec(str(world)), tmp / f"{fmt}.pkl", cfg, progress=False)
        out[fmt] = (load_pickle_safely(tmp / f"{fmt}.pkl"), summary)
    loaders = {}

    def load(fid: str, sweeps: int = 1):
        if sweeps not in loaders:
            loaders[sweeps] = DatasetSpec(str(world), sweeps=sweeps).open()
        return loaders[sweeps].load_frame(fid)

    return world, out, load


def _close(points: np.ndarray) -> np.ndarray:
    """Both consumers' ``remove_close`` / ``remove_ego_points`` test (radius 1 m, in the sweep's own frame)."""
    return (np.abs(points[:, 0]) < 1.0) & (np.abs(points[:, 1]) < 1.0)


def openpcdet_points(root, info: dict, max_sweeps: int, rng) -> np.ndarray:
    """OpenPCDet's ``get_lidar_with_sweeps(index, max_sweeps)``: (N, 5) x y z intensity time_lag."""
    def read(path):
        return np.fromfile(str(root / path), dtype=np.float32, count=-1).reshape([-1, 5])[:, :4]

    points = read(info["lidar_path"])
    stacked, times = [points], [np.zeros((points.shape[0], 1))]
    for k in rng.choice(len(info["sweeps"]), max_sweeps - 1, replace=False):
        sweep = info["sweeps"][k]
        pts = read(sweep["lidar_path"])
        pts = pts[~_close(pts)].T
        if sweep["transform_matrix"] is not None:
            pts[:3, :] = sweep["transform_matrix"].dot(np.vstack((pts[:3, :], np.ones(pts.shape[1]))))[:3, :]
        stacked.append(pts.T)
        times.append(sweep["time_lag"] * np.ones((pts.shape[1], 1)))
    points = np.concatenate(stacked, axis=0)
    return np.concatenate((points, np.concatenate(times, axis=0).astype(points.dtype)), axis=1)


def mmdet3d_points(root, entry: dict, sweeps_num: int, remove_close: bool = False) -> np.ndarray:
    """mmdetection3d's ``parse_data_info`` paths, ``LoadPointsFromFile(load_dim=5, use_dim=5)`` and
    ``LoadPointsFromMultiSweeps(sweeps_num, use_dim=[0, 1, 2, 3, 4], pad_empty_sweeps=True, test_mode=True)``."""
    info = copy.deepcopy(entry)
    info["lidar_points"]["lidar_path"] = os.path.join(root, MMDET3D_PREFIX["pts"], info["lidar_points"]["lidar_path"])
    for sweep in info.get("lidar_sweeps", []):
        name = sweep["lidar_points"]["lidar_path"].split(os.sep)[-1]
        prefix = MMDET3D_PREFIX["pts"] if "samples" in sweep["lidar_points"]["lidar_path"] else MMDET3D_PREFIX["sweeps"]
        sweep["lidar_points"]["lidar_path"] = os.path.join(root, prefix, name)
    points = np.fromfile(info["lidar_points"]["lidar_path"], dtype=np.float32).reshape(-1, 5).copy()
    points[:, 4] = 0
    stacked, ts = [points], info["timestamp"]
    if "lidar_sweeps" not in info:
        stacked += [points[~_close(points)] if remove_close else points] * sweeps_num
    else:
        sweeps = info["lidar_sweeps"]
        choices = np.arange(len(sweeps)) if len(sweeps) <= sweeps_num else np.arange(sweeps_num)  # test_mode
        for idx in choices:
            sweep = sweeps[idx]
            pts = np.copy(np.fromfile(sweep["lidar_points"]["lidar_path"], dtype=np.float32)).reshape(-1, 5)
            if remove_close:
                pts = pts[~_close(pts)]
            lidar2sensor = np.array(sweep["lidar_points"]["lidar2sensor"])
            # mmdetection3d applies it as p @ R - t (open-mmlab/mmdetection3d#3054): the inverse of lidar2sensor
            # only while its rotation is the identity, which the tests below check of the synthetic world
            pts[:, :3] = pts[:, :3] @ lidar2sensor[:3, :3]
            pts[:, :3] -= lidar2sensor[:3, 3]
            pts[:, 4] = ts - sweep["timestamp"]
            stacked.append(pts)
    return np.concatenate(stacked)[:, [0, 1, 2, 3, 4]]


def _by_sweep(points: np.ndarray) -> dict[float, np.ndarray]:
    """(N, 5) x y z intensity time_lag rows grouped by sweep (time lag to 0.1 ms; sweeps are 50 ms apart)."""
    keys = np.round(points[:, 4].astype(np.float64), 4)
    return {float(k): points[keys == k] for k in np.unique(keys)}


def assert_same_points(consumer: np.ndarray, frame, drop: dict[float, np.ndarray] | None = None) -> None:
    """The consumer's (N, 5) stack equals the loader's frame (x y z intensity ring time_lag) sweep by sweep, less
    ``drop``: per time lag the mask of sweep points the consumer removes."""
    got, want = _by_sweep(consumer), _by_sweep(frame.points[:, [0, 1, 2, 3, 5]])
    assert sorted(got) == sorted(want)
    for lag, rows in want.items():
        rows = rows[~drop[lag]] if drop and lag in drop else rows
        np.testing.assert_allclose(got[lag], rows, **TOL, err_msg=f"sweep {lag} s before the keyframe")


def test_openpcdet_sweeps_stack_the_loaders_points(exported):
    world, out, load = exported
    infos, summary = out["openpcdet"]
    rng = np.random.default_rng(0)
    assert len(infos) == 2  # the world's two keyframes
    for info in infos:
        frame = load(info["token"])
        listed = frame.meta["lidar_sweeps"]
        n = min(len(listed), OPENPCDET_MAX_SWEEPS - 1)
        assert len(info["sweeps"]) == OPENPCDET_MAX_SWEEPS - 1 and n > 0  # padded as OpenPCDet's converter pads
        assert all(s["sample_data_token"] == info["sweeps"][n - 1]["sample_data_token"] for s in info["sweeps"][n:])
        padding = info["sweeps"][n:]
        info = {**info, "sweeps": info["sweeps"][:n]}  # the real sweeps, in order
        for sweep, real in zip(info["sweeps"], listed):  # the loader's transforms and lags
            assert sweep["sample_data_token"] == real.record.token and world / sweep["lidar_path"] == real.record.path
            np.testing.assert_allclose(sweep["transform_matrix"], real.sweep2lidar, atol=1e-12)
            assert sweep["time_lag"] == pytest.approx(real.time_lag, abs=1e-9) and sweep["time_lag"] > 0
        np.testing.assert_allclose(invert_rigid(info["ref_from_car"] @ info["car_from_global"]), frame.lidar2global,
                                   atol=1e-9)
        drop = {}
        for sweep in info["sweeps"]:
            raw = np.fromfile(str(world / sweep["lidar_path"]), dtype=np.float32).reshape(-1, 5)
            drop[float(np.round(np.float32(sweep["time_lag"]), 4))] = _close(raw)
        assert_same_points(openpcdet_points(world, info, n + 1, rng), load(info["token"], n + 1), drop)
        with pytest.raises(ValueError):  # it cannot draw more sweeps than are listed
            openpcdet_points(world, info, n + 2, rng)
        assert all(np.array_equal(p["transform_matrix"], info["sweeps"][-1]["transform_matrix"]) for p in padding)
    assert summary.openpcdet_padded_frames == len(infos)  # two sweeps per keyframe here: every frame is padded


def test_openpcdet_pads_a_frame_without_sweeps_with_its_keyframe():
    from hqov3d.data.training_sensors import openpcdet_sweeps

    sweeps = openpcdet_sweeps([], [], "samples/LIDAR_TOP/k.bin", "tok")
    assert len(sweeps) == OPENPCDET_MAX_SWEEPS - 1
    assert all(s == {"lidar_path": "samples/LIDAR_TOP/k.bin", "sample_data_token": "tok", "transform_matrix": None,
                     "time_lag": 0.0} for s in sweeps)


def test_mmdet3d_sweeps_stack_the_loaders_points(exported):
    world, out, load = exported
    infos, _ = out["mmdet3d"]
    assert len(infos["data_list"]) == 2  # the world's two keyframes
    for entry in infos["data_list"]:
        frame = load(entry["token"])
        listed = frame.meta["lidar_sweeps"]
        sweeps = entry["lidar_sweeps"]
        assert len(sweeps) == len(listed) > 0
        for sweep, real in zip(sweeps, listed):
            lidar2sensor = np.array(sweep["lidar_points"]["lidar2sensor"])
            np.testing.assert_allclose(invert_rigid(lidar2sensor), real.sweep2lidar, atol=1e-12)
            np.testing.assert_allclose(lidar2sensor[:3, :3], np.eye(3), atol=1e-12)  # see mmdet3d_points
            np.testing.assert_allclose(sweep["ego2global"], real.record.ego2global, atol=1e-12)
            np.testing.assert_allclose(sweep["lidar_points"]["lidar2ego"], real.record.sensor2ego, atol=1e-12)
            assert sweep["sample_data_token"] == real.record.token
            assert entry["timestamp"] - sweep["timestamp"] == pytest.approx(real.time_lag, abs=1e-6)
        lidar2ego, ego2global = np.array(entry["lidar_points"]["lidar2ego"]), np.array(entry["ego2global"])
        np.testing.assert_allclose(ego2global @ lidar2ego, frame.lidar2global, atol=1e-9)
        assert not np.allclose(lidar2ego, np.eye(4))  # the real calibration, not the LiDAR as ego frame
        for k in sorted({2, 3, len(sweeps) + 1, len(sweeps) + 3}):  # sweeps in all, keyframe included
            assert_same_points(mmdet3d_points(world, entry, k - 1), load(entry["token"], k))
        assert set(entry["images"]) == set(frame.cameras) and len(frame.cameras) == 6
        for name, image in entry["images"].items():
            rec, cam = frame.meta["sensors"][name], frame.cameras[name]
            assert image["sample_data_token"] == rec.token and image["timestamp"] == rec.timestamp
            assert image["timestamp"] != entry["timestamp"]  # the camera fires before the LiDAR
            assert os.path.join(world, f"samples/{name}", image["img_path"]) == str(cam.image_path)
            np.testing.assert_allclose(image["cam2ego"], rec.sensor2ego, atol=1e-12)
            np.testing.assert_allclose(image["cam2img"], cam.intrinsics)
            # lidar2cam goes through the global frame at each sensor's timestamp
            chain = invert_rigid(rec.ego2global @ np.array(image["cam2ego"])) @ ego2global @ lidar2ego
            np.testing.assert_allclose(image["lidar2cam"], chain, atol=1e-9)
            np.testing.assert_allclose(image["lidar2cam"], cam.lidar2cam, atol=1e-9)


def _camera_box_corners(bbox_3d: np.ndarray) -> np.ndarray:
    """(M, 8, 3) corners of mmdetection3d camera boxes ``[x, y, z, l, h, w, yaw]`` with the centre at mid-height
    (NuScenesDataset's origin (0.5, 0.5, 0.5)); yaw about the camera's y axis, rotating x towards -z."""
    signs = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
    local = signs[None] * bbox_3d[:, None, 3:6]
    c, s = np.cos(bbox_3d[:, 6]), np.sin(bbox_3d[:, 6])
    zeros, ones = np.zeros_like(c), np.ones_like(c)
    rot_t = np.stack([np.stack([c, zeros, -s], -1), np.stack([zeros, ones, zeros], -1), np.stack([s, zeros, c], -1)], 1)
    return np.einsum("mij,mjk->mik", local, rot_t) + bbox_3d[:, None, :3]


def _lidar_box_corners(boxes: np.ndarray) -> np.ndarray:
    """(M, 8, 3) corners of LiDAR boxes ``[x, y, z_center, l, w, h, yaw]`` (yaw about z, from x towards y)."""
    signs = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
    local = signs[None] * boxes[:, None, 3:6]
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    x, y = c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1) + boxes[:, None, :3]


def test_mmdet3d_cam_instances_project_to_the_boxes_pixels(exported):
    _, out, load = exported
    infos, _ = out["mmdet3d"]
    seen = {"pseudo": 0, "base": 0, "extent": 0, "clipped": 0}
    for entry in infos["data_list"]:
        frame = load(entry["token"])
        boxes = np.array([i["bbox_3d"] for i in entry["instances"]]).reshape(-1, 7)
        labelled = np.array([i["bbox_label_3d"] >= 0 for i in entry["instances"]], dtype=bool)
        for name, items in entry["cam_instances"].items():
            cam = frame.cameras[name]
            # the image record's own calibration, projected here by hand: K (R p + t), no project_boxes/points
            intr, lidar2cam = np.array(entry["images"][name]["cam2img"]), np.array(entry["images"][name]["lidar2cam"])
            corners = _lidar_box_corners(boxes) @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]
            centres = boxes[:, :3] @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]
            front = (corners[..., 2] > 0).all(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                uvw = corners @ intr.T
                uv = uvw[..., :2] / uvw[..., 2:]
            inside = front & ((uv >= 0) & (uv <= np.array(cam.image_size))).all(axis=(1, 2))
            extent = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
            rows = [int(np.argmin(np.linalg.norm(centres - item["bbox_3d"][:3], axis=1))) for item in items]
            assert rows == sorted(set(rows))  # each instance once, in the instances' order
            assert set(np.flatnonzero(inside & labelled).tolist()) <= set(rows)  # every box wholly in the image
            for j, item in zip(rows, items):
                inst = entry["instances"][j]
                assert labelled[j] and centres[j, 2] > 0
                assert item["bbox_label"] == item["bbox_label_3d"] == inst["bbox_label_3d"]
                assert item["is_pseudo"] == inst["is_pseudo"]
                seen["pseudo" if item["is_pseudo"] else "base"] += 1
                np.testing.assert_allclose(item["bbox_3d"][:3], centres[j], atol=1e-9)
                if inside[j]:  # the corners' extent
                    np.testing.assert_allclose(item["bbox"], extent[j], atol=1e-6)
                    seen["extent"] += 1
                elif front[j]:  # cut by the image border: inside the corners' extent clipped to the image
                    clipped = np.clip(extent[j], 0, np.tile(cam.image_size, 2))
                    bbox = np.array(item["bbox"])
                    assert (bbox[:2] >= clipped[:2] - 1e-6).all() and (bbox[2:] <= clipped[2:] + 1e-6).all()
                    seen["clipped"] += 1
                centre_uv = intr @ centres[j]
                np.testing.assert_allclose(item["center_2d"], centre_uv[:2] / centre_uv[2], atol=1e-6)
                assert item["depth"] == pytest.approx(centres[j, 2]) and 0 <= item["attr_label"] <= 8
            if not items:
                continue
            cam3d = np.array([i["bbox_3d"] for i in items])
            uvw = cam3d[:, :3] @ np.array(entry["images"][name]["cam2img"]).T  # what a mono3d head regresses
            np.testing.assert_allclose(uvw[:, :2] / uvw[:, 2:], [i["center_2d"] for i in items], atol=1e-6)
            corners = _camera_box_corners(cam3d)
            ok = (corners[..., 2] > 0).all(axis=1)
            uv = corners[ok] @ cam.intrinsics.T
            uv = uv[..., :2] / uv[..., 2:]
            inside = ((uv >= 0) & (uv <= cam.image_size)).all(axis=(1, 2))
            extent = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)[inside]
            # a camera box has a yaw only: the cameras' 0.3 degree tilt moves a near box's corners by a few pixels
            assert (iou_2d_paired(extent, np.array([i["bbox"] for i in items])[ok][inside]) > 0.9).all()
    assert seen["base"] > 0 and seen["pseudo"] > 0 and seen["extent"] > 0 and seen["clipped"] > 0, seen


def test_cam_instances_match_mmdet3d_converter_on_the_real_frame(nuscenes_demo_info):
    """The demo's cam_instances were written by mmdetection3d's converter from the devkit's tilted boxes; ours
    come from the file's own 7-DoF LiDAR instances."""
    entry = load_pickle_safely(nuscenes_demo_info)["data_list"][0]
    frame = DatasetSpec(str(nuscenes_demo_info)).open().load_frame(entry["token"])
    ours = mmdet3d_cam_instances(entry["instances"], frame.cameras)
    assert len(entry["cam_instances"]) == 6
    for name, theirs in entry["cam_instances"].items():
        assert len(ours[name]) == len(theirs) > 0, name
        centres = np.array([o["bbox_3d"][:3] for o in ours[name]])
        for rec in theirs:
            mine = ours[name][int(np.argmin(np.linalg.norm(centres - rec["bbox_3d"][:3], axis=1)))]
            assert mine["bbox_label"] == rec["bbox_label"] and mine["bbox_label_3d"] == rec["bbox_label_3d"]
            np.testing.assert_allclose(mine["bbox_3d"][:6], rec["bbox_3d"][:6], atol=1e-4)
            assert np.cos(mine["bbox_3d"][6] - rec["bbox_3d"][6]) > np.cos(1e-3)
            np.testing.assert_allclose(mine["center_2d"], rec["center_2d"], atol=0.01)
            assert mine["depth"] == pytest.approx(rec["depth"], abs=1e-4)
            np.testing.assert_allclose(mine["velocity"], rec["velocity"], atol=0.02)
            assert iou_2d_paired(np.array([mine["bbox"]]), np.array([rec["bbox"]]))[0] > 0.85
