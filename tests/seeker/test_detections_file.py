"""The detections-file seeker: schema, validation, masks, and what happens to odd records."""
from __future__ import annotations

import dataclasses
import json
import logging

import numpy as np
import pytest

from hqov3d.data import open_dataset
from hqov3d.errors import DataError
from hqov3d.seeker.detections_file import FileSeeker, load_detections

TOKEN = "ca9a282c9e77460f8360f564131a8af5"
CLASSES = {c: c for c in ("truck", "bus", "motorcycle", "traffic_cone")}


@pytest.fixture(scope="module")
def demo_frame(nuscenes_demo_info):
    return open_dataset(nuscenes_demo_info).load_frame(TOKEN)


def _write(path, records, jsonl=True):
    path.write_text("\n".join(json.dumps(r) for r in records) + "\n" if jsonl else json.dumps(records))
    return path


def test_records_masks_and_label_mapping(demo_frame, tmp_path):
    from pycocotools import mask as mask_utils

    full = np.zeros((900, 1600), dtype=np.uint8, order="F")
    full[420:480, 900:1000] = 1
    rle = mask_utils.encode(full)
    rle["counts"] = rle["counts"].decode()
    recs = [
        {"frame": TOKEN, "camera": "CAM_FRONT", "box": [880, 400, 1020, 500], "score": 0.9, "label": "traffic cone",
         "mask": rle},
        {"sample_token": TOKEN, "camera": "CAM_BACK", "bbox": [-20, 10, 100, 90], "score": 0.5, "label": "Truck"},
        {"frame": TOKEN, "camera": "CAM_BACK", "box": [1700, 10, 1800, 90], "score": 0.5, "label": "bus"},
        {"frame": TOKEN, "camera": "CAM_FRONT", "box": [0, 0, 50, 50], "score": 0.8, "label": "giraffe"},
    ]
    seeker = FileSeeker(_write(tmp_path / "d.jsonl", recs))
    dets = seeker.detect(demo_frame, CLASSES)
    assert [(d.camera, d.class_name) for d in dets] == [("CAM_FRONT", "traffic_cone"), ("CAM_BACK", "truck")]
    cone, truck = dets
    assert cone.mask.shape == (100, 140) and cone.mask.sum() == 60 * 100
    np.testing.assert_allclose(truck.box, [0, 10, 100, 90])  # clipped to the image; the bus wholly outside dropped
    inside = cone.contains(np.array([[950.0, 450.0], [885.0, 405.0]]))
    assert inside.tolist() == [True, False]  # in the box, but only the first is in the mask
    as_list = FileSeeker(_write(tmp_path / "d.json", recs, jsonl=False)).detect(demo_frame, CLASSES)
    assert len(as_list) == 2
    (tmp_path / "o.json").write_text(json.dumps({"detections": recs}))
    assert len(FileSeeker(tmp_path / "o.json").detect(demo_frame, CLASSES)) == 2


def test_invalid_records_are_listed(tmp_path, caplog):
    recs = [{"frame": TOKEN, "camera": "CAM_FRONT", "box": [10, 10, 5, 50], "score": 0.5, "label": "bus"},
            {"frame": TOKEN, "camera": "CAM_FRONT", "box": [10, 10, 50, 50], "score": 1.5, "label": "bus"},
            {"frame": TOKEN, "box": [10, 10, 50, 50], "score": 0.5, "label": "bus"},
            {"frame": TOKEN, "camera": "CAM_FRONT", "box": [10, 10, 50, "x"], "score": 0.5, "label": "bus"},
            {"frame": TOKEN, "camera": "CAM_FRONT", "box": [10, 10, 50, 50], "score": 0.5, "label": "bus"}]
    path = _write(tmp_path / "bad.jsonl", recs)
    with pytest.raises(DataError) as err:
        load_detections(path)
    msg = str(err.value)
    assert "4 invalid detection records" in msg and "bad.jsonl" in msg
    assert "record 1: box has no area" in msg and "record 2: score must lie in [0, 1]" in msg
    assert "record 3: missing camera" in msg and "record 4: box must be 4 numbers" in msg
    with caplog.at_level(logging.WARNING):
        kept = load_detections(path, skip_invalid=True)
    assert len(kept[TOKEN]) == 1 and "skipped 4 invalid" in caplog.text
    (tmp_path / "broken.jsonl").write_text('{"frame": 1,\n')
    with pytest.raises(DataError, match="line 1: not valid JSON"):
        load_detections(tmp_path / "broken.jsonl")


def test_empty_file_and_unknown_camera(demo_frame, tmp_path, caplog):
    (tmp_path / "empty.jsonl").write_text("")
    with caplog.at_level(logging.WARNING):
        seeker = FileSeeker(tmp_path / "empty.jsonl")
    assert seeker.detect(demo_frame, CLASSES) == [] and "no detections" in caplog.text
    path = _write(tmp_path / "cam.jsonl", [{"frame": TOKEN, "camera": "CAM_TOP", "box": [0, 0, 9, 9], "score": 1,
                                            "label": "bus"}])
    with caplog.at_level(logging.WARNING):
        assert FileSeeker(path).detect(demo_frame, CLASSES) == []
    assert "has no camera 'CAM_TOP'" in caplog.text
    with pytest.raises(DataError, match="detections file does not exist"):
        FileSeeker(tmp_path / "missing.jsonl")


def test_kitti_format_folder(kitti_root, demo_frame, tmp_path, caplog):
    """What a 2D detector run on KITTI writes: <frame>.txt in the label format with a score column."""
    folder = tmp_path / "dets"
    folder.mkdir()
    (folder / "000001.txt").write_text(
        "Car -1 -1 -10 389.00 181.00 424.00 202.00 -1 -1 -1 -1000 -1000 -1000 -10 0.9985\n"
        "Cyclist -1 -1 -10 677.00 165.00 689.00 191.00 -1 -1 -1 -1000 -1000 -1000 -10 0.2\n"
        "DontCare -1 -1 -10 10.00 10.00 20.00 20.00 -1 -1 -1 -1000 -1000 -1000 -10\n"
        "trash_can -1 -1 -10 500.00 170.00 540.00 200.00 -1 -1 -1 -1000 -1000 -1000 -10\n")
    (folder / "000002.txt").write_text("")
    frame = open_dataset(kitti_root).load_frame("000001")
    with caplog.at_level(logging.INFO):
        seeker = FileSeeker(folder, score_threshold=0.3)
        dets = seeker.detect(frame, {"Car": "Car", "Cyclist": "Cyclist", "trash can": "trash can"})
    assert [(d.camera, d.class_name, d.score) for d in dets] == [("image_2", "Car", 0.9985),
                                                                 ("image_2", "trash can", 1.0)]
    assert "below seeker.score_threshold = 0.30 are left out (1 in frame 000001)" in caplog.text  # not silent
    np.testing.assert_allclose(dets[0].box, [389, 181, 424, 202])
    assert FileSeeker(folder).detect(open_dataset(kitti_root).load_frame("000002"), {"Car": "Car"}) == []
    with caplog.at_level(logging.WARNING):  # records without a camera need a one-camera frame
        assert FileSeeker(folder).detect(dataclasses.replace(demo_frame, frame_id="000001"), {"Car": "Car"}) == []
    assert "records without a camera need frames with one camera" in caplog.text
    (folder / "000003.txt").write_text("Car 0 0 0 1 2 3\n")
    with pytest.raises(DataError, match=r"000003.txt.*line 1: 7 fields, expected 15 or 16"):
        FileSeeker(folder)
    empty = tmp_path / "none"
    empty.mkdir()
    with pytest.raises(DataError, match="holds <frame>.txt files"):
        FileSeeker(empty)
