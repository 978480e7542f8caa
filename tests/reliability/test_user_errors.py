"""Every user mistake is one line and exit code 2, before any output folder is created or any work is done; runs that
fail say so; a full disk stops a run cleanly and it resumes. Inputs never change (checksums)."""
from __future__ import annotations

import errno
import json
import subprocess
import sys

import numpy as np
import pytest

from hqov3d.data import DatasetSpec
from hqov3d.data.label_files import MAX_BOXES_PER_SAMPLE, nuscenes_result_boxes
from hqov3d.data.records import FrameRecord, Proposal
from hqov3d.errors import DataError
from hqov3d.pipeline.evaluate import EvaluateConfig, run_evaluate
from tests.support.files import checksums
from tests.support.shared import DATA, KITTI_ROOT, need

CLI = [sys.executable, "-m", "hqov3d.cli"]

def evaluate(dataset, pred, classes, out, split=None, pictures=True, **options):
    """``run_evaluate`` with the classes and a few settings as arguments (as these tests call it)."""
    return run_evaluate(dataset, pred, out, EvaluateConfig(classes=tuple(classes), pictures=pictures, **options),
                        split=split)



def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=300)


def _one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = [line for line in proc.stderr.splitlines() if " ERROR " in line]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.mark.slow
def test_bad_option_values_and_files_stop_before_any_work(tmp_path):
    kitti = need(KITTI_ROOT)
    before = checksums(kitti)
    out = tmp_path / "out"
    base = ["propose", str(kitti), "--classes", "Car", "--out", str(out)]
    cases = [
        (base + ["--method", "magic"], "method must be one of"),
        (base + ["--seeker", "eyes"], "seeker must be one of"),
        (base + ["--masks", "paint"], "masks must be one of"),
        (base + ["--backend", "slurm"], "run.backend must be one of"),
        (base + ["--format", "las"], "data.format must be one of"),
        (base + ["--nonfinite", "ignore"], "data.nonfinite must be one of"),
        (base + ["--set", "nms_iou=high"], "nms_iou must be a number"),
        (base + ["--set", "nope=1"], "unknown config keys ['nope']"),
        (base + ["--config", str(tmp_path / "missing.toml")], "missing.toml"),
        (base + ["--seeker", "file", "--detections", str(tmp_path / "dets.json")], "dets.json"),
        (base + ["--seeker", "owlv2", "--model-dir", str(tmp_path / "owl")], "owl"),
        (base + ["--masks", "sam", "--sam-dir", str(tmp_path / "sam")], "sam"),
        (["propose", str(kitti), "--classes", "", "--out", str(out)], "no classes given"),
        (["propose", str(kitti), "--classes", "Zeppelin", "--out", str(out)], "unknown class 'Zeppelin'"),
        (["propose", str(kitti), "--classes", "car", "--split", "nothing", "--out", str(out)], "nothing"),
        (["export", str(tmp_path), "--data", str(kitti), "--to", "parquet", "--out", str(out)], "to must be one of"),
        (["train-denoiser", str(kitti), "--out", str(out), "--epochs", "0"], "epochs"),
    ]
    for args, needle in cases:
        _one_line_error(_run(*args), needle)
        assert not out.exists(), args
    assert checksums(kitti) == before


@pytest.mark.slow
def test_a_split_matching_nothing_on_info_files_and_the_synthetic_world(synth_world, tmp_path):
    for data in (synth_world, need(DATA / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl")):
        _one_line_error(_run("info", str(data), "--split", "no_such_split"), "no_such_split")


@pytest.mark.slow
def test_a_run_where_every_frame_failed_exits_non_zero(tmp_path):
    lidar_only = need(DATA / "kitti_lidar_only")
    proc = _run("propose", str(lidar_only), "--classes", "Car", "--out", str(tmp_path / "p"))
    assert proc.returncode == 1 and "every one of the 6 frames failed" in proc.stderr, proc.stderr[-1500:]


def test_evaluate_says_which_frames_failed_and_scores_a_partial_run(tmp_path):
    from hqov3d.pipeline.propose import ProposeConfig, run_propose
    from hqov3d.pipeline.runner import RunOptions

    kitti = need(KITTI_ROOT)
    spec = DatasetSpec(str(kitti))
    run = tmp_path / "p"
    run_propose(spec, ProposeConfig(classes=("Car",)), run, RunOptions(limit=3), progress=False)
    rec = FrameRecord.from_json(json.loads((run / "frames" / "000001.json").read_text()))
    rec.fail("broken on purpose")
    rec.write(run)
    report = evaluate(spec.open(), run, ["Car"], tmp_path / "e", pictures=False)
    assert report["failed_frames"] == {"000001": "broken on purpose"} and report["frames"] == 2
    assert report["frames_of_dataset"] == 6
    assert "1 frames failed in the run and are left out: `000001`" in (tmp_path / "e" / "report.md").read_text()


def test_more_than_500_boxes_keep_the_best_500():
    rng = np.random.default_rng(0)
    n = MAX_BOXES_PER_SAMPLE + 100
    boxes = np.c_[rng.uniform(-40, 40, (n, 2)), np.zeros(n), np.full((n, 3), 2.0), np.zeros(n)]
    scores = rng.random(n)
    entries = nuscenes_result_boxes("t", boxes, ["car"] * n, scores, np.eye(4))
    assert len(entries) == MAX_BOXES_PER_SAMPLE
    kept = sorted(e["detection_score"] for e in entries)
    assert kept[0] >= np.sort(scores)[-MAX_BOXES_PER_SAMPLE] - 1e-12


def test_a_full_disk_stops_the_run_cleanly_and_it_resumes(tmp_path, monkeypatch):
    from hqov3d.pipeline.propose import ProposeConfig, run_propose

    kitti = need(KITTI_ROOT)
    spec, cfg, run = DatasetSpec(str(kitti)), ProposeConfig(classes=("Car",)), tmp_path / "p"
    real_write = FrameRecord.write
    calls = {"n": 0}

    def write(self, out):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(self, out)

    monkeypatch.setattr(FrameRecord, "write", write)
    with pytest.raises(DataError, match="No space left on device.*resumes"):
        run_propose(spec, cfg, run, progress=False)
    assert len(list((run / "frames").glob("*.json"))) == 2 and not list(run.rglob(".hqov3d-*.tmp"))
    monkeypatch.setattr(FrameRecord, "write", real_write)
    summary = run_propose(spec, cfg, run, progress=False)
    assert summary.processed == 4 and not summary.failed


def test_an_internal_error_in_a_frame_is_recorded_readably(tmp_path, monkeypatch):
    import hqov3d.pipeline.propose as propose

    kitti = need(KITTI_ROOT)

    def broken(*args, **kwargs):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(propose, "propose_frame", broken)
    from hqov3d.pipeline.runner import RunOptions

    summary = propose.run_propose(DatasetSpec(str(kitti)), propose.ProposeConfig(classes=("Car",)), tmp_path / "p",
                                  RunOptions(limit=1), progress=False)
    error = summary.failed["000000"]
    assert error.startswith("internal error of hqov3d on this frame (ZeroDivisionError: division by zero)")
    rec = json.loads((tmp_path / "p" / "frames" / "000000.json").read_text())
    assert "Traceback" in rec["traceback"]


def test_a_corrupt_record_is_named(tmp_path):

    kitti = need(KITTI_ROOT)
    run = tmp_path / "p"
    FrameRecord("000000", "fp", "imcv", proposals=[Proposal(np.ones(7), "Car", 0.5)]).write(run)
    (run / "summary.json").write_text("{}")
    (run / "frames" / "000001.json").write_text('{"frame_id": "000001", "proposals": [{"box": [1]')
    with pytest.raises(DataError, match="000001.json: not a frame record"):
        evaluate(DatasetSpec(str(kitti)).open(), run, ["Car"], tmp_path / "e")
