"""Decisions of version 2: per track (``"tracks"``) and boxes edited by hand (``"box"``), validated on read and
applied by ``export --decisions`` to every frame of a track (a tracked synthetic run)."""
from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest

from hqov3d.classes import BASE_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.records import read_records
from hqov3d.errors import DataError
from hqov3d.pipeline.export import ExportConfig, run_export
from hqov3d.review.decisions import SCHEMA, apply_decisions, parse_decisions, proposal_key, run_identity, track_of


def _file(run, frames: dict, tracks: dict | None = None) -> dict:
    out = {"schema": SCHEMA, "version": 2, "run": {"fingerprint": run_identity(run)[0]}, "decisions": frames}
    return out if tracks is None else {**out, "tracks": tracks}


@pytest.fixture(scope="module")
def tracks(tracked_run) -> dict[str, list[tuple[str, int]]]:
    """Track id -> [(frame id, proposal index)] of the tracked run's novel-class boxes in tracks of >= 2 frames."""
    out = defaultdict(list)
    for fid, rec in read_records(tracked_run).items():
        for i, p in enumerate(rec.proposals):
            if track_of(p) is not None and p.name not in BASE_CLASSES:
                out[track_of(p)].append((fid, i))
    multi = {t: m for t, m in out.items() if len({f for f, _ in m}) >= 2}
    assert multi, "the tracked synthetic run has no novel-class track over two frames"
    return dict(sorted(multi.items(), key=lambda kv: (-len(kv[1]), kv[0])))


def _parse(run, data):
    fp, classes = run_identity(run)
    return parse_decisions(data, read_records(run), classes, fp, "d.json")


def test_a_track_decision_applies_to_every_frame_and_a_box_decision_overrides_it(tracked_run, tracks):
    records = read_records(tracked_run)
    tid, members = next(iter(tracks.items()))
    f0, i0 = members[0]
    own = {f0: {proposal_key(i0, records[f0].proposals[i0]): {"action": "accept"}}}
    dec = _parse(tracked_run, _file(tracked_run, own, {tid: {"action": "reject"}}))
    assert dec.counts()["tracks"] == 1 and dec.counts()["tracks_rejected"] == 1
    for fid in {f for f, _ in members}:
        rec, reviewed = apply_decisions(records[fid], dec)
        left = [p for p in rec.proposals if track_of(p) == tid]
        assert len(left) == (fid == f0), "the track's boxes dropped in every frame but the one accepted on its own"
        assert len(rec.proposals) == len(records[fid].proposals) - sum(f == fid for f, _ in members) + (fid == f0)
    rec, reviewed = apply_decisions(records[f0], dec)
    kept = next(p for p in rec.proposals if track_of(p) == tid)
    assert kept.diagnostics["review"]["by"] == "proposal"


def test_a_track_size_and_an_edited_box_are_what_is_exported(synth_world, tracked_run, tracks, tmp_path):
    records = read_records(tracked_run)
    tid, members = next(iter(tracks.items()))
    fe, ie = members[-1]
    edited = records[fe].proposals[ie].box.copy()
    edited[:2] += (1.25, -0.5)
    edited[3:6] = (3.1, 1.7, 1.4)
    size = [2.5, 1.2, 1.1]
    data = _file(tracked_run, {fe: {proposal_key(ie, records[fe].proposals[ie]): {
        "action": "accept", "box": [round(float(v), 4) for v in edited]}}}, {tid: {"action": "accept", "size": size}})
    dfile = tmp_path / "decisions.json"
    dfile.write_text(json.dumps(data))
    spec = DatasetSpec(str(synth_world))
    cfg = ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES, score_threshold=0.0, decisions=str(dfile))
    summary = run_export(tracked_run, spec, tmp_path / "rev.pkl", cfg, progress=False)
    assert summary.review["tracks_resized"] == 1 and summary.review["box_edited"] == 1
    entries = {e["token"]: e for e in load_pickle_safely(tmp_path / "rev.pkl")["data_list"]}
    for fid, i in members:
        box = records[fid].proposals[i].box
        got = np.array([inst["bbox_3d"] for inst in entries[fid]["instances"] if inst["is_pseudo"]])
        if (fid, i) == (fe, ie):
            want = np.round(edited, 4)
        else:  # the track's size, about the same centre, on the same bottom
            want = np.array([*box[:2], box[2] - box[5] / 2 + size[2] / 2, *size, box[6]])
        assert np.any(np.all(np.isclose(got, want, atol=1e-4), axis=1)), (fid, i, want)
        assert not np.any(np.all(np.isclose(got, box, atol=1e-4), axis=1)), "the box as proposed is still there"


@pytest.mark.parametrize("entry, message", [
    ({"action": "accept", "box": [0, 0, 0, 1, 1, float("nan"), 0]}, "must be finite"),
    ({"action": "accept", "box": [0, 0, 0, 1, -1, 1, 0]}, "l, w, h must be"),
    ({"action": "accept", "box": [0, 0, 0, 1e6, 1, 1, 0]}, "l, w, h must be"),
    ({"action": "accept", "box": [5e4, 0, 0, 1, 1, 1, 0]}, "centre must be within"),
    ({"action": "accept", "box": [0, 0, 0, 1, 1, 1]}, "list of 7 numbers"),
    ({"action": "reject", "box": [0, 0, 0, 1, 1, 1, 0]}, "action must be 'accept'"),
    ({"action": "accept", "yaw_offset": 90, "box": [0, 0, 0, 1, 1, 1, 0]}, "not both"),
    ({"action": "accept", "size": [1, 1, 1]}, "unknown keys"),
])
def test_bad_box_edits_are_clear_errors(tracked_run, entry, message):
    records = read_records(tracked_run)
    fid = next(f for f, r in records.items() if r.proposals)
    data = _file(tracked_run, {fid: {proposal_key(0, records[fid].proposals[0]): entry}})
    with pytest.raises(DataError, match=message):
        _parse(tracked_run, json.loads(json.dumps(data)))


@pytest.mark.parametrize("tracks_entry, message", [
    ({"no-such:7": {"action": "reject"}}, "no track 'no-such:7'"),
    ({"@": {"action": "accept", "size": [1, 2]}}, "list of 3 numbers"),
    ({"@": {"action": "accept", "size": [1, 0, 1]}}, "size must be"),
    ({"@": {"action": "reject", "size": [1, 1, 1]}}, "action must be 'accept'"),
    ({"@": {"action": "accept", "box": [0, 0, 0, 1, 1, 1, 0]}}, "unknown keys"),
    ({"@": "reject"}, "must be an object"),
])
def test_bad_track_decisions_are_clear_errors(tracked_run, tracks, tracks_entry, message):
    tid = next(iter(tracks))
    entry = {(tid if k == "@" else k): v for k, v in tracks_entry.items()}
    with pytest.raises(DataError, match=message):
        _parse(tracked_run, _file(tracked_run, {}, entry))


def test_tracks_on_an_untracked_run_say_so(review_run, tracks):
    with pytest.raises(DataError, match="not a tracked run"):
        _parse(review_run, _file(review_run, {}, {next(iter(tracks)): {"action": "reject"}}))


def test_an_unknown_track_is_one_line_exit_2(synth_world, tracked_run, tmp_path, caplog, monkeypatch):
    import logging
    import sys

    from hqov3d.cli import main

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_file(tracked_run, {}, {"scene-9:99": {"action": "reject"}})))
    monkeypatch.setattr(sys, "argv", ["hqov3d", "export", str(tracked_run), "--data", str(synth_world), "--out",
                                      str(tmp_path / "x.pkl"), "--decisions", str(bad)])
    with caplog.at_level(logging.ERROR), pytest.raises(SystemExit) as stop:
        main()
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert stop.value.code == 2 and len(errors) == 1 and "no track 'scene-9:99'" in errors[0]
    assert "bad.json" in errors[0] and "\n" not in errors[0] and not (tmp_path / "x.pkl").exists()
