"""``hqov3d track`` / ``propose --temporal`` on the synthetic world and the real sequences in ../shared."""
from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hqov3d.cli import app
from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.data.run_summary import read_run_summary
from hqov3d.denoiser.train import train_denoiser
from hqov3d.errors import DataError
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.runner import RunOptions
from hqov3d.pipeline.sequences import sequences
from hqov3d.pipeline.track import TrackingConfig, run_track
from tests.support.denoiser import small_denoiser_config
from tests.support.shared import DATA, need

runner = CliRunner()
CLASSES = "car,pedestrian,barrier,truck,traffic_cone"


@pytest.fixture(scope="module")
def proposals(synth_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("per_frame")
    run_propose(DatasetSpec(str(synth_world)), ProposeConfig(classes=tuple(CLASSES.split(","))), out, progress=False)
    return out


def _one_size_per_track(tracked: list) -> tuple[int, int]:
    """(boxes moved to their track's box, boxes kept as the frame's own) of the ``tracked`` proposals, checking one
    size per track (a frame of >= keep_dense points keeps its own box)."""
    by_track: dict[int, list] = {}
    for p in tracked:
        by_track.setdefault(p.track.track_id, []).append(p)
    counts = [0, 0]
    for props in by_track.values():
        moved = [p for p in props if not p.track.kept_frame_box]
        assert all(np.allclose(p.box[3:6], moved[0].box[3:6]) for p in moved)
        assert all(len(p.track.box_frame) == 7 for p in props)
        kept = [p for p in props if p.track.kept_frame_box]
        assert all(np.array_equal(p.box, np.round(p.track.box_frame, 5)) for p in kept)
        counts[0] += len(moved)
        counts[1] += len(kept)
    return counts[0], counts[1]


def test_track_command_writes_tracked_records_and_resumes(synth_world, proposals, tmp_path):
    out = tmp_path / "tracked"
    res = runner.invoke(app, ["track", str(proposals), "--data", str(synth_world), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "tracks over 3 sequences" in res.output
    src, got = read_records(proposals), read_records(out)
    assert set(got) == set(src)
    tracked = [p for r in got.values() for p in r.proposals if p.track is not None and p.track.track_id is not None]
    assert tracked, "two keyframes per scene: the objects seen in both are tracks"
    assert _one_size_per_track(tracked) == (len(tracked), 0)  # keep_dense 0 (the default): no frame keeps its box
    dense = tmp_path / "dense"  # a frame whose box holds >= 50 points keeps it (about a quarter here)
    res = runner.invoke(app, ["track", str(proposals), "--data", str(synth_world), "--out", str(dense),
                              "--set", "track.keep_dense=50"])
    assert res.exit_code == 0, res.output
    moved, kept = _one_size_per_track([p for r in read_records(dense).values() for p in r.proposals
                                       if p.track is not None and p.track.track_id is not None])
    assert moved > 0 and kept > 0, (moved, kept)
    assert sum(len(r.proposals) for r in got.values()) == sum(len(r.proposals) for r in src.values())
    summary = read_run_summary(out)
    assert summary.method == "imcv+track" and (out / "results_nusc.json").is_file()
    before = {f: (out / "frames" / f"{f}.json").read_bytes() for f in got}
    res = runner.invoke(app, ["track", str(proposals), "--data", str(synth_world), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert before == {f: (out / "frames" / f"{f}.json").read_bytes() for f in got}
    # a different setting is another run: refused without --overwrite
    res = runner.invoke(app, ["track", str(proposals), "--data", str(synth_world), "--out", str(out),
                              "--set", "track.min_hits=3"])
    assert res.exit_code != 0 and "another configuration" in str(res.exception)
    # no command writes into its inputs
    res = runner.invoke(app, ["track", str(proposals), "--data", str(synth_world), "--out", str(proposals / "t")])
    assert res.exit_code != 0 and "inside its input PROPOSALS" in str(res.exception)


@pytest.mark.slow
def test_propose_temporal_and_the_denoiser_after_the_consensus(synth_world, proposals, tmp_path):
    out = tmp_path / "temporal"
    res = runner.invoke(app, ["propose", str(synth_world), "--seeker", "gt2d", "--classes", CLASSES, "--out",
                              str(out), "--temporal"])
    assert res.exit_code == 0, res.output
    direct = tmp_path / "direct"
    run_track(proposals, DatasetSpec(str(synth_world)), direct, progress=False)
    a, b = read_records(out / "tracked"), read_records(direct)
    assert {f: [p.to_json() for p in r.proposals] for f, r in a.items()} == \
        {f: [p.to_json() for p in r.proposals] for f, r in b.items()}, "--temporal runs the same code as track"
    ckpt = tmp_path / "ckpt"
    train_denoiser(DatasetSpec(str(synth_world), split="synth_train"), small_denoiser_config(), ckpt, progress=False)
    refined = tmp_path / "refined"
    summary = run_track(proposals, DatasetSpec(str(synth_world)), refined,
                        TrackingConfig(checkpoint=str(ckpt)), progress=False)
    assert summary.method == "imcv+track+aca"
    props = [p for r in read_records(refined).values() for p in r.proposals]
    assert props and all(p.refinement.iou_pred is not None for p in props)
    tracked = [p for p in props if p.track is not None and p.track.track_id is not None]
    assert tracked and all(p.refinement.box_before is not None for p in tracked)


def test_frames_without_poses_are_an_error_naming_the_frame(tmp_path):
    root = need(DATA / "kitti_tracking" / "training")
    per_frame = tmp_path / "p"
    run_propose(DatasetSpec(str(root)), ProposeConfig(classes=("Car",)), per_frame, RunOptions(limit=2), progress=False)
    with pytest.raises(DataError, match=r"0000_000000.*no global pose"):
        run_track(per_frame, DatasetSpec(str(root)), tmp_path / "t", progress=False)
    res = runner.invoke(app, ["track", str(per_frame), "--data", str(root), "--out", str(tmp_path / "t2")])
    assert res.exit_code != 0 and "no global pose" in str(res.exception)


@pytest.mark.slow
def test_argoverse_log_is_one_sequence_with_tracks(tmp_path):
    root = need(DATA / "argoverse1" / "sample_log")
    per_frame = tmp_path / "p"
    run_propose(DatasetSpec(str(root)), ProposeConfig(classes=("VEHICLE",)), per_frame, RunOptions(limit=6),
                progress=False)
    summary = run_track(per_frame, DatasetSpec(str(root)), tmp_path / "t", progress=False)
    assert summary.sequences == 1 and summary.tracks > 0
    lengths = [p.track.track_frames if p.track else 1 for r in read_records(tmp_path / "t").values()
               for p in r.proposals]
    assert max(lengths) >= 4  # parked and moving cars seen in most of the 6 sweeps
    # the Argoverse label files carry one track_label_uuid per track, the same in every sweep
    uuids: dict[str, set] = {}
    for rec in read_records(tmp_path / "t").values():
        labels = json.loads(next((tmp_path / "t" / "argoverse").rglob(f"*_{rec.frame_id}.json")).read_text())
        for p, lab in zip(rec.proposals, labels):
            if p.track is not None and p.track.track_id is not None:
                uuids.setdefault(p.track.track_id, set()).add(lab["track_label_uuid"])
    assert uuids and all(len(u) == 1 for u in uuids.values()) and len({next(iter(u)) for u in uuids.values()}) == \
        len(uuids)


def test_sequences_split_by_key_and_clock_jumps():
    items = [("a", "s1", 0.0), ("b", "s1", 0.5), ("c", "s1", 9.0), ("d", "s2", 0.2), ("e", "s1", 1.0)]
    assert sequences(items, 5.0) == [["a", "b", "e"], ["c"], ["d"]]


@pytest.mark.slow
def test_worker_processes_write_what_one_process_writes(synth_world, proposals, tmp_path):
    one = run_track(proposals, DatasetSpec(str(synth_world)), tmp_path / "one", progress=False)
    two = run_track(proposals, DatasetSpec(str(synth_world)), tmp_path / "two", run=RunOptions(workers=2),
                    progress=False)
    assert one.tracks == two.tracks > 0 and two.workers == 2
    compared = 0
    for path in sorted((tmp_path / "one" / "frames").glob("*.json")):
        assert _untimed(path) == _untimed(tmp_path / "two" / "frames" / path.name)
        compared += 1
    assert compared == len(read_records(tmp_path / "one")) > 0
    ids = {p.track.track_id for r in read_records(tmp_path / "two").values() for p in r.proposals
           if p.track is not None and p.track.track_id is not None}
    assert ids and all(":" in i for i in ids)  # <sequence>:<n>, unique over the run


def _copy_run(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_resume_retracks_only_what_is_missing_or_failed_and_gives_the_same_ids(synth_world, proposals, tmp_path):
    out = tmp_path / "t"
    run_track(proposals, DatasetSpec(str(synth_world)), out, progress=False)
    frames = sorted((out / "frames").glob("*.json"))
    before = {f.name: _untimed(f) for f in frames}
    frames[0].unlink()  # a killed run: one frame never written
    rec = json.loads(frames[1].read_text())
    frames[1].write_text(json.dumps({**rec, "status": "failed", "error": "disk full", "proposals": []}))
    summary = run_track(proposals, DatasetSpec(str(synth_world)), out, progress=False)
    assert 0 < summary.tracked_now < summary.frames  # only the sequences of those two frames again
    assert {f.name: _untimed(f) for f in sorted((out / "frames").glob("*.json"))} == before


def _untimed(path):
    """A record file's content but its timings (a sequence tracked again took another time)."""
    rec = json.loads(path.read_text())
    rec.pop("timings_ms", None)
    return rec


def test_failed_proposals_and_unknown_classes(synth_world, proposals, tmp_path):
    from hqov3d.errors import UnknownClassError

    bad = _copy_run(proposals, tmp_path / "p")
    files = sorted((bad / "frames").glob("*.json"))
    rec = json.loads(files[0].read_text())
    files[0].write_text(json.dumps({"frame_id": rec["frame_id"], "fingerprint": rec["fingerprint"],
                                    "method": rec["method"], "status": "failed", "error": "truncated point file"}))
    summary = run_track(bad, DatasetSpec(str(synth_world)), tmp_path / "t", progress=False)
    assert summary.failed == {rec["frame_id"]: "proposals of this frame failed: truncated point file"}
    assert len(read_records(tmp_path / "t")) == len(files)
    rec = json.loads(files[1].read_text())
    rec["proposals"][0]["name"] = "gizmo"
    files[1].write_text(json.dumps(rec))
    with pytest.raises(UnknownClassError, match="gizmo"):
        run_track(bad, DatasetSpec(str(synth_world)), tmp_path / "t2", progress=False)
    assert not (tmp_path / "t2" / "frames").exists()  # refused before any work
