"""Exports for downstream training round-trip through this project's own loaders and match the demo's structure."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from hqov3d.classes import BASE_CLASSES, NOVEL_CLASSES
from hqov3d.data import DatasetSpec, open_dataset
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.records import record_path
from hqov3d.errors import DataError
from hqov3d.pipeline.export import ExportConfig, run_export
from hqov3d.pipeline.propose import ProposeConfig, run_propose

MMDET3D_ORDER = ("car", "truck", "trailer", "bus", "construction_vehicle", "bicycle", "motorcycle", "pedestrian",
                 "traffic_cone", "barrier")  # mmdet3d 1.x NuScenesDataset.METAINFO['classes']


def _pseudo(folder, fid, threshold):
    rec = json.loads(record_path(folder, fid).read_text())
    kept = [p for p in rec["proposals"] if p["score"] >= threshold and p["name"] not in BASE_CLASSES]
    return np.array([p["box"] for p in kept]).reshape(-1, 7), [p["name"] for p in kept]


@pytest.fixture(scope="module")
def demo_run(nuscenes_demo_info, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo_run")
    run_propose(DatasetSpec(str(nuscenes_demo_info)), ProposeConfig(classes=NOVEL_CLASSES), out, progress=False)
    return out


@pytest.mark.parametrize("fmt", ["mmdet3d", "openpcdet"])
def test_info_exports_round_trip_on_the_real_frame(nuscenes_demo_info, demo_run, tmp_path, fmt):
    spec = DatasetSpec(str(nuscenes_demo_info))
    out = tmp_path / f"{fmt}.pkl"
    summary = run_export(demo_run, spec, out, ExportConfig(to=fmt, base_classes=BASE_CLASSES, score_threshold=0.3),
                         progress=False)
    source = spec.open()
    fid = source.frame_ids()[0]
    ann = source.annotations(fid)
    base = np.isin(np.array(ann.names, dtype=object), BASE_CLASSES)
    pseudo_boxes, pseudo_names = _pseudo(demo_run, fid, 0.3)
    assert len(pseudo_boxes) > 0 and summary.labels == {"base": int(base.sum()), "pseudo": len(pseudo_boxes)}
    assert summary.not_written["novel_ground_truth_withheld"] == int((~base).sum()) > 0

    again = open_dataset(out, data_root=nuscenes_demo_info.parent)
    got = again.annotations(fid)
    np.testing.assert_allclose(got.boxes, np.concatenate([ann.boxes[base], pseudo_boxes]), atol=1e-9)
    assert list(got.names) == list(np.array(ann.names, dtype=object)[base]) + pseudo_names
    frame, original = again.load_frame(fid), source.load_frame(fid)
    assert frame.points.shape == original.points.shape
    np.testing.assert_allclose(frame.lidar2global, original.lidar2global, atol=1e-9)
    assert frame.timestamp == pytest.approx(original.timestamp, abs=1e-6)  # seconds in both formats
    if fmt == "openpcdet":  # the demo has no sweep files: padded with the keyframe, as OpenPCDet's converter does
        info = load_pickle_safely(out)[0]
        assert len(info["sweeps"]) == 9 and summary.openpcdet_padded_frames == 1
        assert all(s["lidar_path"] == info["lidar_path"] and s["transform_matrix"] is None and s["time_lag"] == 0
                   for s in info["sweeps"])
        assert info["gt_boxes"].shape == (len(got.boxes), 9)
        assert info["is_pseudo"].sum() == len(pseudo_boxes) and list(info["gt_names"]) == list(got.names)
    if fmt == "mmdet3d":
        assert len(original.cameras) == 6
        for name, cam in original.cameras.items():
            np.testing.assert_allclose(frame.cameras[name].lidar2cam, cam.lidar2cam)


def test_mmdet3d_export_matches_the_demo_structure(nuscenes_demo_info, demo_run, tmp_path):
    out = tmp_path / "infos.pkl"
    cfg = ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES, score_threshold=0.3)
    run_export(demo_run, DatasetSpec(str(nuscenes_demo_info)), out, cfg, progress=False)
    demo, mine = load_pickle_safely(nuscenes_demo_info), load_pickle_safely(out)  # the restricted unpickler
    assert set(mine) == set(demo) and mine["metainfo"]["categories"] == demo["metainfo"]["categories"]
    d, m = demo["data_list"][0], mine["data_list"][0]
    assert set(m) == set(d) and set(m["images"]) == set(d["images"])
    keys = {frozenset(i) for i in m["instances"]}
    assert keys == {frozenset(d["instances"][0]) | {"is_pseudo", "score"}}  # mmdet3d reads keys of instance 0
    labels = {v: k for k, v in demo["metainfo"]["categories"].items()}
    pseudo = [i for i in m["instances"] if i["is_pseudo"]]
    assert pseudo and all(labels[i["bbox_label_3d"]] in NOVEL_CLASSES for i in pseudo)
    assert all(labels.get(i["bbox_label_3d"]) in BASE_CLASSES for i in m["instances"] if not i["is_pseudo"])
    for items in m["cam_instances"].values():  # per-camera GT of novel classes must not leak either
        assert all(labels.get(c["bbox_label_3d"]) in (NOVEL_CLASSES if c["is_pseudo"] else BASE_CLASSES)
                   for c in items)
        assert {frozenset(c) for c in items} <= {frozenset(d["cam_instances"]["CAM_FRONT"][0]) | {"is_pseudo", "score"}}
    assert any(c["is_pseudo"] for items in m["cam_instances"].values() for c in items)
    assert all(i["bbox_3d_isvalid"] == (i["num_lidar_pts"] > 0) for i in pseudo)
    assert mine["metainfo"]["pseudo_labels"]["score_threshold"] == 0.3


def test_synthetic_world_exports_new_entries_that_load(synth_world, tmp_path):
    spec = DatasetSpec(str(synth_world))
    run = tmp_path / "run"
    run_propose(spec, ProposeConfig(classes=NOVEL_CLASSES), run, progress=False)
    victim = spec.open().frame_ids()[1]
    record_path(run, victim).unlink()  # a frame without a record is left out, not exported half labelled
    out = tmp_path / "infos.pkl"
    summary = run_export(run, spec, out, ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES, score_threshold=0.3),
                         progress=False)
    assert summary.frames_left_out == 1
    source, again = spec.open(), open_dataset(out, data_root=synth_world)
    assert victim not in again.frame_ids() and len(again.frame_ids()) == len(source.frame_ids()) - 1
    infos = load_pickle_safely(out)
    # mmdetection3d indexes NuScenesDataset.METAINFO['classes'], whatever the file's metainfo says
    assert list(infos["metainfo"]["categories"]) == list(MMDET3D_ORDER)
    for entry in infos["data_list"]:
        names = [MMDET3D_ORDER[i["bbox_label_3d"]] for i in entry["instances"]]
        assert names == list(again.annotations(entry["token"]).names)
        assert "/" not in entry["lidar_points"]["lidar_path"]  # a file name, completed by data_prefix
    for fid in again.frame_ids():
        orig, got = source.load_frame(fid), again.load_frame(fid)
        base = np.isin(np.array(orig.gt_names, dtype=object), BASE_CLASSES)
        boxes, names = _pseudo(run, fid, 0.3)
        np.testing.assert_allclose(got.gt_boxes, np.concatenate([orig.gt_boxes[base], boxes]), atol=1e-9)
        assert list(got.gt_names) == list(np.array(orig.gt_names, dtype=object)[base]) + names
        np.testing.assert_array_equal(got.points, orig.points)
        np.testing.assert_allclose(got.lidar2global, orig.lidar2global, atol=1e-9)
        for name, cam in orig.cameras.items():
            np.testing.assert_allclose(got.cameras[name].lidar2cam, cam.lidar2cam, atol=1e-9)
            np.testing.assert_allclose(got.cameras[name].intrinsics, cam.intrinsics)


def test_kitti_label_export_round_trips(kitti_root, tmp_path):
    spec = DatasetSpec(str(kitti_root))
    run = tmp_path / "run"
    run_propose(spec, ProposeConfig(classes=("Cyclist", "Truck")), run, progress=False)
    out = tmp_path / "export"
    summary = run_export(run, spec, out, ExportConfig(to="kitti", base_classes=("Car", "Pedestrian"),
                                                      score_threshold=0.3), progress=False)
    assert summary.labels["base"] == 7 and summary.labels["pseudo"] >= 1
    root = tmp_path / "kitti_again"
    root.mkdir()
    for sub in ("calib", "velodyne", "image_2"):
        os.symlink(kitti_root / sub, root / sub)
    os.symlink(out / "label_2", root / "label_2")
    source, again = spec.open(), open_dataset(root)
    assert (out / "ImageSets" / "train.txt").read_text().split() == source.frame_ids()
    for path in (out / "label_2").glob("*.txt"):  # KITTI converters expect DontCare last
        kinds = [line.split()[0] == "DontCare" for line in path.read_text().splitlines()]
        assert kinds == sorted(kinds), path.read_text()
    assert any("DontCare" in p.read_text() for p in (out / "label_2").glob("*.txt"))
    for fid in source.frame_ids():
        orig, got = source.annotations(fid), again.annotations(fid)
        base = np.isin(np.array(orig.names, dtype=object), ("Car", "Pedestrian"))
        boxes, names = _pseudo(run, fid, 0.3)
        assert list(got.names) == list(np.array(orig.names, dtype=object)[base]) + names
        np.testing.assert_allclose(got.boxes[: base.sum()], orig.boxes[base], atol=1e-9)  # copied verbatim
        np.testing.assert_allclose(got.boxes[base.sum():], boxes, atol=0.02)  # KITTI's two decimals


def test_export_bad_input(nuscenes_demo_info, demo_run, kitti_root, tmp_path):
    with pytest.raises(DataError, match="does not fit"):
        run_export(demo_run, DatasetSpec(str(nuscenes_demo_info)), tmp_path / "x",
                   ExportConfig(to="kitti", base_classes=BASE_CLASSES), progress=False)
    with pytest.raises(DataError, match="does not fit"):
        run_export(demo_run, DatasetSpec(str(kitti_root)), tmp_path / "x.pkl",
                   ExportConfig(to="openpcdet", base_classes=BASE_CLASSES), progress=False)
    (tmp_path / "not_a_run").mkdir()
    with pytest.raises(DataError, match="no summary.json"):
        run_export(tmp_path / "not_a_run", DatasetSpec(str(nuscenes_demo_info)), tmp_path / "x.pkl",
                   ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES))
    assert not (tmp_path / "x").exists()  # nothing written before the inputs were checked
    with pytest.raises(ValueError, match="to must be one of mmdet3d"):
        run_export(demo_run, DatasetSpec(str(nuscenes_demo_info)), tmp_path / "x.pkl", ExportConfig(to="coco",
                                                                                                    base_classes=BASE_CLASSES))
