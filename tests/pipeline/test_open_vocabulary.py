"""A class nobody annotated, as a user runs it: free text from a detections file on the shared KITTI frames through
propose, export (mmdet3d and KITTI) and review; and a KITTI-format dataset with its own class names, proposed with no
size prior and evaluated under those names."""
from __future__ import annotations

import json
import pickle

import pytest
from typer.testing import CliRunner

from hqov3d.cli import app
from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.data.run_summary import read_run_summary
from tests.support.kitti_layout import ARGOVERSE_RENAMED, write_kitti_layout
from tests.support.shared import DATA, need

runner = CliRunner()


def _ok(args: list[str]):
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output + repr(res.exception)
    return res


@pytest.fixture(scope="module")
def trash_can_run(tmp_path_factory, kitti_root):
    """The shared FPN 2D detections with every ``Car`` relabelled ``trash can``, proposed on the six KITTI frames."""
    tmp = tmp_path_factory.mktemp("trash_can")
    source = need(DATA / "detections" / "kitti_object_fpn2d.jsonl")
    rows = [json.loads(line) for line in source.read_text().splitlines() if line.strip()]
    for r in rows:
        r["label"] = "trash can" if r["label"] == "Car" else r["label"]
    detections = tmp / "d.jsonl"
    detections.write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp / "run"
    _ok(["propose", str(kitti_root), "--seeker", "file", "--detections", str(detections), "--classes", "trash can",
         "--out", str(out)])
    return tmp, out


def test_free_text_class_is_proposed_with_its_size_from_the_data(trash_can_run):
    _, out = trash_can_run
    summary = read_run_summary(out)
    assert summary.classes == ["trash can"]
    size = summary.class_sizes["trash can"]
    assert size.source == "data" and size.instances >= 1  # no table has a trash can: measured
    names = {p.name for r in read_records(out).values() for p in r.proposals}
    assert names == {"trash can"}
    assert (out / "sizes.json").is_file()


def test_free_text_class_is_carried_through_exports_and_review(trash_can_run, kitti_root):
    tmp, out = trash_can_run
    pseudo = sum(p.score >= 0.3 for r in read_records(out).values() for p in r.proposals)
    assert pseudo >= 1
    _ok(["export", str(out), "--data", str(kitti_root), "--to", "mmdet3d", "--out", str(tmp / "infos.pkl")])
    infos = pickle.loads((tmp / "infos.pkl").read_bytes())
    meta = infos["metainfo"]
    assert meta["dataset"] == "kitti" and meta["categories"]["trash can"] == 8  # after mmdet3d's eight KITTI classes
    inst = [i for e in infos["data_list"] for i in e["instances"] if i["is_pseudo"]]
    assert len(inst) == pseudo and {i["bbox_label_3d"] for i in inst} == {8}
    assert all(len(i["bbox_3d"]) == 7 and i["depth"] > 0 for i in inst)  # camera-frame [x, y, z, l, h, w, ry]
    entry = infos["data_list"][0]
    assert entry["lidar_points"]["lidar_path"].endswith(".bin") and "CAM2" in entry["images"]

    _ok(["export", str(out), "--data", str(kitti_root), "--to", "kitti", "--out", str(tmp / "kitti")])
    lines = [line.split() for p in sorted((tmp / "kitti" / "label_2").glob("*.txt"))
             for line in p.read_text().splitlines()]
    written = [f for f in lines if f[0] == "trash_can"]  # KITTI types are one word
    assert len(written) == pseudo and all(len(f) == 16 for f in written)

    _ok(["review", str(out), "--data", str(kitti_root), "--out", str(tmp / "page"), "--set", "image_width=320"])
    frames = sorted((tmp / "page").rglob("*.js"))
    assert any('"name": "trash can"' in p.read_text() or '"trash can"' in p.read_text() for p in frames)


def test_gt2d_still_needs_the_class_in_the_labels(kitti_root, tmp_path):
    res = runner.invoke(app, ["propose", str(kitti_root), "--classes", "trash can", "--out", str(tmp_path / "o")])
    assert res.exit_code != 0
    said = res.output + str(res.exception)
    assert "unknown class 'trash can'" in said and "--seeker file" in said


@pytest.fixture(scope="module")
def own_names(tmp_path_factory):
    """The shared Argoverse log written as a KITTI object folder whose label files use names of their own."""
    root = tmp_path_factory.mktemp("own_names") / "training"
    frames = write_kitti_layout(DatasetSpec(str(need(DATA / "argoverse1" / "sample_log"))).open(), root,
                                ARGOVERSE_RENAMED)
    return root, frames


def test_kitti_layout_with_its_own_names_proposes_and_evaluates_without_a_prior(own_names, tmp_path):
    root, frames = own_names
    ds = DatasetSpec(str(root)).open()
    assert {"large_vehicle", "moped_scooter", "obstacle", "car", "pedestrian"} <= set(ds.vocabulary)
    assert "Car" not in ds.vocabulary  # its own names, not KITTI's eight
    classes = ("large_vehicle", "moped_scooter", "obstacle")
    out = tmp_path / "run"
    _ok(["propose", str(root), "--classes", ",".join(classes), "--set", "sizes.table=false", "--out", str(out)])
    summary = read_run_summary(out)
    assert summary.frames == frames and tuple(summary.classes) == classes
    assert {summary.class_sizes[c].source for c in classes} <= {"data", "2D boxes"}  # no table, no user prior
    assert {p.name for r in read_records(out).values() for p in r.proposals} == set(classes)
    _ok(["evaluate", str(out), "--data", str(root), "--out", str(tmp_path / "eval")])
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert set(metrics["class_sizes"]) == set(classes)  # the size each class used and where it came from
    assert "## Class sizes the run used" in (tmp_path / "eval" / "report.md").read_text()
    quality = metrics["quality"]["classes"]
    assert set(quality) == set(classes)
    assert all(quality[c]["gt"] > 0 for c in classes)
    assert quality["obstacle"]["mean_gt_bev_iou"] > 0.1 and quality["moped_scooter"]["matched"] > 0


def test_nuscenes_results_say_where_a_free_text_class_went(synth_world, tmp_path, caplog):
    """The devkit's results JSON names its ten classes only: a class outside them is left out of it, said once."""
    import logging

    ds = DatasetSpec(str(synth_world)).open()
    rows = []
    for fid in ds.frame_ids():
        frame = ds.load_frame(fid)
        cars = frame.gt_boxes[[n == "car" for n in frame.gt_names]]
        for name, cam in frame.cameras.items():
            boxes, visible = cam.project_boxes(cars)
            rows += [{"frame": fid, "camera": name, "box": [float(v) for v in b], "score": 0.9, "label": "trash can"}
                     for b, v in zip(boxes, visible) if v and (b[2] - b[0]) > 8 and (b[3] - b[1]) > 8]
    detections = tmp_path / "d.jsonl"
    detections.write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "run"
    with caplog.at_level(logging.WARNING):
        _ok(["propose", str(synth_world), "--seeker", "file", "--detections", str(detections), "--classes",
             "trash can,car", "--out", str(out)])
    assert caplog.text.count("results_nusc.json holds nuScenes' ten classes only: the boxes of trash can") == 1
    summary = read_run_summary(out)
    assert summary.results_left_out == ["trash can"]
    results = json.loads((out / "results_nusc.json").read_text())["results"]
    assert {b["detection_name"] for boxes in results.values() for b in boxes} <= {"car"}
    assert {p.name for r in read_records(out).values() for p in r.proposals} >= {"trash can"}
