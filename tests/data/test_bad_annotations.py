"""One bad annotation (a size of zero, negative or NaN, any class, any loader) drops only that box, with a warning
naming the file it came from and the frame; the frame and its other boxes stay. No input file is written to.
(KITTI tracking and Argoverse: tests/data/test_kitti_tracking.py and tests/data/test_argoverse.py.)"""
from __future__ import annotations

import json
import logging
import pickle

import numpy as np
import pytest

from hqov3d.data import open_dataset
from hqov3d.data.argoverse import ArgoverseDataset
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.kitti import KittiDataset
from hqov3d.errors import DataError
from tests.support.files import FRAME, LOG, TOKEN, digest, kitti_copy, log_copy
from tests.support.shared import MINI_INFOS, NUSCENES_DEMO_INFO, need


def _dropped(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if "dropping annotation" in r.getMessage()]


@pytest.mark.parametrize("field, value", [(8, "0"), (9, "-1.2"), (10, "nan"), (13, "inf")])
def test_kitti_bad_label_line_drops_only_that_box(tmp_path, caplog, field, value):
    root = kitti_copy(tmp_path)
    label = root / "label_2" / f"{FRAME}.txt"
    good = KittiDataset(root).load_frame(FRAME)
    lines = label.read_text().splitlines()
    fields = lines[1].split()  # the Car
    fields[field] = value  # h, w, l or z
    lines[1] = " ".join(fields)
    label.write_text("\n".join(lines) + "\n")
    before = digest(root)
    with caplog.at_level(logging.WARNING):
        frame = KittiDataset(root).load_frame(FRAME)
    assert frame.gt_names == tuple(n for i, n in enumerate(good.gt_names) if i != 1)
    np.testing.assert_array_equal(frame.gt_boxes, np.delete(good.gt_boxes, 1, axis=0))
    [msg] = _dropped(caplog)
    assert str(label) in msg and f"frame {FRAME}" in msg and "line 2" in msg and "Car" in msg
    assert digest(root) == before


def test_mmdet3d_v2_bad_instances_drop_only_those_boxes(tmp_path, caplog):
    info = load_pickle_safely(need(NUSCENES_DEMO_INFO))
    entry = info["data_list"][0]
    entry["lidar_points"]["lidar_path"] = str(NUSCENES_DEMO_INFO.parent / "samples" / "LIDAR_TOP"
                                              / entry["lidar_points"]["lidar_path"])
    for name, cam in entry["images"].items():  # sensor files stay in the shared folder
        cam["img_path"] = str(NUSCENES_DEMO_INFO.parent / "samples" / name / cam["img_path"])
    inst = entry["instances"]
    n = len(inst)
    inst[3]["bbox_3d"][3] = 0.0  # zero length
    inst[7]["bbox_3d"][5] = -1.0  # negative height
    inst[11]["bbox_3d"][4] = float("nan")
    (tmp_path / "infos.pkl").write_bytes(pickle.dumps(info))
    before = digest(tmp_path)
    with caplog.at_level(logging.WARNING):
        frame = open_dataset(tmp_path / "infos.pkl").load_frame(TOKEN)
    assert len(frame.gt_boxes) == n - 3 and len(frame.gt_num_points) == n - 3 and frame.cameras
    msgs = [m for m in _dropped(caplog) if TOKEN in m]
    assert len(msgs) == 3 and all(str(tmp_path / "infos.pkl") in m for m in msgs)
    assert any("box 3" in m for m in msgs) and any("box 11" in m for m in msgs)
    assert digest(tmp_path) == before


def test_legacy_infos_bad_gt_box_drops_only_that_box(tmp_path, caplog):
    info = load_pickle_safely(need(MINI_INFOS / "nuscenes_infos_val.pkl"))
    entry = info["infos"][0]
    n = len(entry["gt_boxes"])
    entry["gt_boxes"] = np.array(entry["gt_boxes"], dtype=np.float64)
    entry["gt_boxes"][2, 3] = -0.5
    path = tmp_path / "infos.pkl"
    path.write_bytes(pickle.dumps(info))
    before = digest(path)
    with caplog.at_level(logging.WARNING):
        ann = open_dataset(path, box_convention="mmdet3d-v0").annotations(entry["token"])
    assert len(ann.boxes) == n - 1 and len(ann.names) == n - 1 and len(ann.num_points) == n - 1
    assert ann.names == tuple(str(x) for i, x in enumerate(entry["gt_names"]) if i != 2)
    [msg] = _dropped(caplog)
    assert str(path) in msg and f"frame {entry['token']}" in msg and "box 2" in msg
    assert digest(path) == before


def _argo_label_copy(tmp_path, index: int, edit) -> tuple[ArgoverseDataset, str, list]:
    ids = ArgoverseDataset(need(LOG)).frame_ids()
    name = f"per_sweep_annotations_amodal/tracked_object_labels_{ids[index]}.json"
    boxes = json.loads((LOG / name).read_text())
    edit(boxes[5])
    return ArgoverseDataset(log_copy(tmp_path, replace={name: json.dumps(boxes).encode()})), ids[index], boxes


@pytest.mark.parametrize("field, value", [("length", float("nan")), ("width", 0.0), ("height", -1.0)])
def test_argoverse_bad_box_drops_only_that_box(tmp_path, caplog, field, value):
    ds, fid, boxes = _argo_label_copy(tmp_path, 3, lambda box: box.__setitem__(field, value))
    before = digest(tmp_path)
    with caplog.at_level(logging.WARNING):
        frame = ds.load_frame(fid)
    assert len(frame.gt_boxes) == len(boxes) - 1 and boxes[5]["track_label_uuid"] not in frame.gt_track_ids
    [msg] = _dropped(caplog)
    assert f"tracked_object_labels_{fid}.json" in msg and f"frame {fid}" in msg and "box 5" in msg
    assert digest(tmp_path) == before


def test_argoverse_box_with_a_missing_field_is_an_error(tmp_path):
    ds, fid, _ = _argo_label_copy(tmp_path, 3, lambda box: box.__setitem__("center", None))
    with pytest.raises(DataError, match="missing or bad field") as err:
        ds.load_frame(fid)
    msg = str(err.value)
    assert f"tracked_object_labels_{fid}.json" in msg and f"frame {fid}" in msg and "box 5" in msg
    assert len(ds.load_frame(ds.frame_ids()[4]).gt_boxes) > 0


def test_nuscenes_bad_sample_annotation_drops_only_that_box(tmp_path, caplog):
    from hqov3d.pipeline.synth import SynthConfig, generate_world

    root = tmp_path / "synth"
    generate_world(root, SynthConfig(scenes=1, samples_per_scene=1, sweeps_per_sample=0, seed=3), progress=False)
    ds = open_dataset(root)
    fid = ds.frame_ids()[0]
    good = ds.load_frame(fid)
    table = root / "v1.0-synth" / "sample_annotation.json"
    anns = json.loads(table.read_text())
    mine = [i for i, a in enumerate(anns) if a["sample_token"] == fid]
    assert len(mine) >= 3
    bad_token = anns[mine[1]]["token"]
    anns[mine[1]]["size"][0] = 0.0
    table.write_text(json.dumps(anns))
    before = digest(root)
    with caplog.at_level(logging.WARNING):
        frame = open_dataset(root).load_frame(fid)
    assert len(frame.gt_boxes) == len(good.gt_boxes) - 1
    assert bad_token not in frame.meta["ann_tokens"] and len(frame.meta["ann_tokens"]) == len(frame.gt_boxes)
    [msg] = _dropped(caplog)
    assert str(table) in msg and f"frame {fid}" in msg and bad_token in msg
    assert digest(root) == before
