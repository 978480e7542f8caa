"""The per-frame record every stage shares: JSON round trip, rounding, the folder reader, frame-id checks."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hqov3d.data.evidence import Evidence, TrackInfo, View
from hqov3d.data.records import FrameRecord, Proposal, SkippedDetection, read_record, read_records, record_path
from hqov3d.errors import DataError


def _record(frame_id: str = "a/b:1") -> FrameRecord:
    props = [Proposal(np.array([1.123456789, 2, 3, 4, 2, 1.5, 0.3]), "truck", 0.87654321,
                      View(camera="CAM_FRONT", box2d=[1.0, 2.0, 3.0, 4.0]), Evidence(s_iou=0.7123456789),
                      diagnostics={"note": "kept"}),
             Proposal(np.zeros(7) + 1, "bus", 0.5)]
    return FrameRecord(frame_id, "fp", "imcv", dataset="nuscenes", detections=3, lidar2global=np.eye(4),
                       proposals=props, skipped=[SkippedDetection(View(camera="CAM_FRONT"),
                                                                  "no LiDAR points in the mask")],
                       timings_ms={"total": 12.34567})


def test_round_trip_keeps_everything_but_digits_past_the_rounding(tmp_path):
    rec = _record()
    rec.write(tmp_path)
    back = read_record(tmp_path, rec.frame_id)
    assert back is not None and back.ok and back.frame_id == rec.frame_id and back.method == "imcv"
    np.testing.assert_allclose(back.boxes, rec.boxes, atol=5e-6)
    assert back.boxes[0, 0] == 1.12346 and back.scores[0] == 0.876543  # 5 decimals for boxes, 6 for scores
    assert back.names == ("truck", "bus") and back.proposals[0].evidence.s_iou == 0.71235
    assert back.proposals[0].view.camera == "CAM_FRONT" and back.proposals[0].diagnostics == {"note": "kept"}
    np.testing.assert_array_equal(back.lidar2global, np.eye(4))
    assert back.skipped == rec.skipped and back.timings_ms == {"total": 12.346}
    assert back.to_json() == FrameRecord.from_json(json.loads(json.dumps(back.to_json()))).to_json()  # idempotent


def test_a_failed_record_keeps_its_error_and_drops_its_boxes(tmp_path):
    rec = _record("f")
    rec.fail("bad input", "Traceback ...")
    rec.write(tmp_path)
    back = read_record(tmp_path, "f")
    assert not back.ok and back.error == "bad input" and back.traceback == "Traceback ..." and back.proposals == []
    assert back.boxes.shape == (0, 7) and back.scores.shape == (0,)


def test_reading_checks_the_frame_id_and_tolerates_unreadable_files(tmp_path):
    _record("x").write(tmp_path)
    record_path(tmp_path, "y").write_text(record_path(tmp_path, "x").read_text())  # a copy under another name
    assert read_record(tmp_path, "y") is None
    record_path(tmp_path, "z").write_text('{"frame_id": "z", "proposals": [{"box": [1, 2]')  # cut short
    assert read_record(tmp_path, "z") is None and read_record(tmp_path, "missing") is None
    with pytest.raises(DataError, match="not a frame record"):
        read_records(tmp_path)


def test_the_folder_reader_returns_records_by_frame_id(tmp_path):
    for fid in ("b", "a", "c/d"):
        _record(fid).write(tmp_path)
    records = read_records(tmp_path)
    assert sorted(records) == ["a", "b", "c/d"] and all(isinstance(r, FrameRecord) for r in records.values())
    assert read_records(tmp_path / "nothing") == {}


def test_a_status_other_than_ok_or_failed_is_refused():
    with pytest.raises(ValueError, match="status"):
        FrameRecord("f", "fp", "imcv", status="done")


def test_the_typed_parts_write_the_flat_provenance_of_every_earlier_version():
    flat = {"camera": "CAM_FRONT", "box2d": [1.0, 2.0, 3.0, 4.0], "score_2d": 1.0, "label": "truck", "s_geo": 0.5,
            "seed": 1, "s_pts": 0.9, "s_iou": 0.8, "s_total": 0.85, "views": 2, "points_in_box": 40,
            "track_id": "scene:3", "track_frames": 5, "reselected": True, "box_frame": [0.0] * 7, "velocity": [1.0,
                                                                                                               0.0],
            "iou_pred": 0.7, "refined": False, "review": {"action": "accept"}}
    prop = Proposal.from_json({"box": [0.0] * 7, "name": "truck", "score": 0.5, "provenance": flat})
    assert prop.view.camera == "CAM_FRONT" and prop.evidence.cluster.seed == 1 and prop.evidence.points_in_box == 40
    assert prop.track.track_id == "scene:3" and prop.track.reselection() == {"s_pts": 0.9, "s_iou": 0.8,
                                                                          "s_total": 0.85, "views": 2}
    assert prop.refinement.iou_pred == 0.7 and prop.diagnostics == {"review": {"action": "accept"}}
    assert prop.to_json()["provenance"] == flat  # nothing lost, nothing renamed
    untracked = Proposal(np.zeros(7), "car", 0.5, evidence=Evidence(s_iou=0.4),
                         track=TrackInfo(track_frames=1, reselected=False, s_iou=0.9))
    assert untracked.provenance()["s_iou"] == 0.4  # only a reselection's scores stand in for the evidence's


def test_a_run_summary_keeps_its_class_sizes_typed(tmp_path):
    from hqov3d.data.class_size import ClassSize
    from hqov3d.data.run_summary import RunSummary, read_run_summary

    sizes = {"trash can": ClassSize((0.61234, 0.5, 1.0), "data", 7), "car": ClassSize((3.9, 1.62, 1.5), "table", 0,
                                                                                       (3.9, 1.62, 1.5))}
    RunSummary("propose", "imcv", "fp", ["trash can", "car"], class_sizes=sizes).write(tmp_path)
    back = read_run_summary(tmp_path)
    assert back.class_sizes == sizes and back.class_sizes["trash can"].size == (0.6123, 0.5, 1.0)
    data = json.loads((tmp_path / "summary.json").read_text())
    data["class_sizes"]["car"] = {"source": "table"}  # no size: not a summary this version wrote
    with pytest.raises(DataError, match="not a run summary"):
        RunSummary.from_json(data)
