"""Detections files (issue 26, class 9): one set of rules in the strict and the lenient mode, one detection per
distinct record, nested JSON lines, and a run that reads the file once and hands each frame only its records."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from hqov3d.data import DatasetSpec
from hqov3d.errors import DataError
from hqov3d.seeker import SeekerConfig
from hqov3d.seeker import detections_file as detections_module
from hqov3d.seeker.detections_file import load_detections


def _rec(**change) -> dict:
    return {"frame": "a", "camera": "CAM_FRONT", "box": [10.0, 20.0, 60.0, 90.0], "score": 0.7, "label": "cone",
            **change}


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


BAD = [  # (record line, the reason its lenient count names)
    (json.dumps(_rec(score=float("nan"))), "score outside [0, 1] 1"),
    (json.dumps(_rec(score=-0.01)), "score outside [0, 1]"),
    (json.dumps(_rec(box=[10, 20, float("inf"), 90])), "box not 4 finite numbers 1"),
    (json.dumps(_rec(box=[10, 20, 10, 90])), "box without area 1"),
    (json.dumps(_rec(box=[10, 20, 3e5, 90])), "box beyond any image 1"),
    (json.dumps(_rec(score=True)), "box or score not numbers 1"),
    ('{"frame": "a", "camera": ' + "[" * 100_000, "not JSON 1"),
]


@pytest.mark.parametrize("line, reason", BAD)
def test_strict_and_lenient_apply_the_same_rules(tmp_path, caplog, line, reason):
    path = _write(tmp_path / "d.jsonl", [json.dumps(_rec()), line, json.dumps(_rec(frame="b"))])
    with pytest.raises(DataError, match=r"1 invalid detection records: record 2: ") as err:
        load_detections(path)
    assert err.value.path == str(path)
    with caplog.at_level(logging.WARNING):
        kept = load_detections(path, skip_invalid=True)
    assert {f: len(r) for f, r in kept.items()} == {"a": 1, "b": 1}
    assert "skipped 1 invalid detection records (first: record 2" in caplog.text and reason in caplog.text


def test_a_kitti_folder_line_of_the_wrong_length_is_skipped_in_lenient_mode(tmp_path, caplog):
    folder = tmp_path / "dets"
    folder.mkdir()
    _write(folder / "000001.txt", ["Car 0 0 0 1 2 3", "Car -1 -1 -10 389 181 424 202 -1 -1 -1 -1 -1 -1 -10 0.9",
                                   "Car -1 -1 -10 389 181 nan 202 -1 -1 -1 -1 -1 -1 -10 0.9"])
    with pytest.raises(DataError, match=r"000001.txt record 1: line 1: 7 fields.*000001.txt record 3: box must"):
        load_detections(folder)
    with caplog.at_level(logging.WARNING):
        assert len(load_detections(folder, skip_invalid=True)["000001"]) == 1
    assert "wrong field count 1, box not 4 finite numbers 1" in caplog.text


def test_repeated_records_are_one_detection(tmp_path, caplog):
    lines = [json.dumps(_rec())] * 3 + [json.dumps(_rec(score=0.71)), json.dumps(_rec(camera="CAM_BACK"))] * 2
    with caplog.at_level(logging.WARNING):
        kept = load_detections(_write(tmp_path / "d.jsonl", lines))
    assert [(r["camera"], r["score"]) for r in kept["a"]] == [("CAM_FRONT", 0.7), ("CAM_FRONT", 0.71),
                                                             ("CAM_BACK", 0.7)]
    assert "4 duplicated detection records" in caplog.text


def test_frames_outside_the_run_are_checked_then_dropped(tmp_path, caplog):
    lines = [json.dumps(_rec(frame=f"x{i}")) for i in range(50)] + [json.dumps(_rec())]
    path = _write(tmp_path / "d.jsonl", lines + [json.dumps(_rec(frame="x3", score=2.0))])
    with pytest.raises(DataError, match="record 52: score must lie in"):  # a bad record elsewhere is still bad
        load_detections(path, frames={"a"})
    with caplog.at_level(logging.WARNING):
        kept = load_detections(_write(path, lines), frames={"a", "b"}, where="the run")
    assert list(kept) == ["a"] and "50 frames of the detections file are not in the run" in caplog.text


def test_each_frame_item_carries_only_its_records_and_workers_never_read_the_file(synth_world, tmp_path,
                                                                                   monkeypatch):
    from hqov3d.pipeline.propose import FrameDetections, ProposeConfig, ProposeJob, detection_items

    by_frame = {"a": [{"frame": "a"}], "b": [{"frame": "b"}, {"frame": "b"}]}
    items = detection_items(["a", "b", "c"], by_frame)
    assert [(i.name, len(i.detections)) for i in items] == [("a", 1), ("b", 2), ("c", 0)]
    assert all(isinstance(i, FrameDetections) for i in items)

    def read_again(*args, **kwargs):
        raise AssertionError("a worker read the detections file")

    monkeypatch.setattr(detections_module, "load_detections", read_again)
    path = _write(tmp_path / "d.jsonl", [json.dumps(_rec())])
    cfg = ProposeConfig(classes=("cone",), seeker=SeekerConfig(seeker="file", detections=str(path)))
    worker = ProposeJob(DatasetSpec(str(synth_world)), cfg, "fp", str(tmp_path / "out")).build()
    assert worker.seeker.by_frame == {}


@pytest.mark.slow
def test_two_workers_propose_once_per_distinct_detection(tmp_path):
    """Each record twice and 2000 records of frames the run lacks, over two workers: the proposals of the plain
    file in one process, record for record."""
    from hqov3d.pipeline.propose import ProposeConfig, run_propose
    from hqov3d.pipeline.runner import RunOptions
    from tests.support.shared import DATA, need

    data, plain = need(DATA / "kitti" / "training"), need(DATA / "detections" / "kitti_object_fpn2d.jsonl")
    lines = plain.read_text().splitlines()
    noisy = _write(tmp_path / "noisy.jsonl", [ln for ln in lines for _ in (0, 1)]
                   + [json.dumps(_rec(frame=f"9{i:05d}", camera="image_2")) for i in range(2000)])
    proposals = {}
    for name, path, workers in (("plain", plain, 1), ("noisy", noisy, 2)):
        cfg = ProposeConfig(classes=("Car", "Pedestrian", "Cyclist"),
                            seeker=SeekerConfig(seeker="file", detections=str(path)))
        summary = run_propose(DatasetSpec(str(data)), cfg, tmp_path / name, RunOptions(workers=workers),
                              progress=False)
        records = [json.loads(p.read_text()) for p in sorted((tmp_path / name / "frames").glob("*.json"))]
        assert summary.processed == len(records) > 0 and all(r["status"] == "ok" for r in records)
        proposals[name] = [(r["frame_id"], r["detections"], [p["box"] for p in r["proposals"]]) for r in records]
    assert proposals["noisy"] == proposals["plain"]
