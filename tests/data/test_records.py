"""The per-frame record every stage shares: JSON round trip, rounding, the folder reader, frame-id checks."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hqov3d.data.records import FrameRecord, Proposal, read_record, read_records, record_path
from hqov3d.errors import DataError


def _record(frame_id: str = "a/b:1") -> FrameRecord:
    props = [Proposal(np.array([1.123456789, 2, 3, 4, 2, 1.5, 0.3]), "truck", 0.87654321,
                      {"camera": "CAM_FRONT", "s_iou": 0.7123456789, "box2d": [1.0, 2.0, 3.0, 4.0]}),
             Proposal(np.zeros(7) + 1, "bus", 0.5)]
    return FrameRecord(frame_id, "fp", "imcv", dataset="nuscenes", detections=3, lidar2global=np.eye(4),
                       proposals=props, skipped=[{"reason": "no LiDAR points in the mask"}],
                       timings_ms={"total": 12.34567})


def test_round_trip_keeps_everything_but_digits_past_the_rounding(tmp_path):
    rec = _record()
    rec.write(tmp_path)
    back = read_record(tmp_path, rec.frame_id)
    assert back is not None and back.ok and back.frame_id == rec.frame_id and back.method == "imcv"
    np.testing.assert_allclose(back.boxes, rec.boxes, atol=5e-6)
    assert back.boxes[0, 0] == 1.12346 and back.scores[0] == 0.876543  # 5 decimals for boxes, 6 for scores
    assert back.names == ("truck", "bus") and back.proposals[0].provenance["s_iou"] == 0.71235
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
