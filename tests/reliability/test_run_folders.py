"""Run folders between runs and commands: every command's resume removes a killed run's temporaries (and only its
own), one command's ``--overwrite`` never turns another command's folder into a mix, and a folder is claimed by
one run at a time (a lock the kernel drops when its run dies). Inputs never change (checksums)."""
from __future__ import annotations

import fcntl
import json
import multiprocessing
import os
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hqov3d.cli import app
from hqov3d.data.manifest import RUN_FILES, RunFolder
from hqov3d.errors import DataError
from hqov3d.files import LOCK_NAME
from hqov3d.pipeline.evaluate import EVALUATION_FILES
from hqov3d.pipeline.export import KITTI_EXPORT_FILES
from hqov3d.pipeline.review import REVIEW_FILES
from tests.support.files import checksums
from tests.support.shared import KITTI_ROOT, need

runner = CliRunner()
LAYOUTS = {"propose": RUN_FILES, "track": RUN_FILES, "review": REVIEW_FILES, "export": KITTI_EXPORT_FILES,
           "evaluate": EVALUATION_FILES}


def _propose(out: Path, *extra: str):
    return runner.invoke(app, ["propose", str(need(KITTI_ROOT)), "--classes", "Car", "--out", str(out), *extra])


@pytest.fixture(scope="module")
def kitti_run(tmp_path_factory) -> Path:
    """A finished propose run on the shared KITTI frames (copied by the tests that change it)."""
    out = tmp_path_factory.mktemp("kitti_run") / "run"
    res = _propose(out)
    assert res.exit_code == 0, res.output
    return out


def _temporary(folder: Path, name: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f".hqov3d-{name}.3f9a.tmp"  # what a kill inside write_atomic leaves
    path.write_text('{"half": ')
    return path


@pytest.mark.parametrize("command", sorted(LAYOUTS))
def test_every_commands_resume_removes_its_killed_runs_temporaries_only(tmp_path, command):
    files, out = LAYOUTS[command], tmp_path / "out"
    killed = RunFolder(out, command, {}, files)
    killed.claim("fp", ["a", "b"])  # killed: never released, no summary (this process takes its lock over)
    own = [_temporary(out, "summary.json")] + [_temporary(out / Path(p).parent, "x") for p in files if "/" in p
                                               and "*" not in str(Path(p).parent)]
    others = [_temporary(out / "notes", "y"), out / ".user.tmp"]
    others[1].write_text("the user's")
    assert RunFolder(out, command, {}, files).claim("fp", ["a", "b"]) is True  # the same run: resumes
    assert not any(p.exists() for p in own) and all(p.exists() for p in others)
    # killed between its lock and its manifest: the folder holds only the tool's files, and is a fresh one
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / LOCK_NAME).write_text("pid 999999999\n")  # the kernel dropped the dead run's lock; its file stays
    _temporary(fresh, "manifest.json")
    assert RunFolder(fresh, command, {}, files).claim("fp2") is False
    assert [p.name for p in fresh.iterdir()] == ["manifest.json"]  # that RunFolder is gone, its lock with it


def test_a_resumed_kitti_export_leaves_no_temporaries(kitti_run, tmp_path):
    export = tmp_path / "export"
    args = ["export", str(kitti_run), "--data", str(need(KITTI_ROOT)), "--to", "kitti", "--out", str(export)]
    assert runner.invoke(app, args).exit_code == 0
    left = [_temporary(export, "summary.json"), _temporary(export / "label_2", "000001.txt")]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert not any(p.exists() for p in left) and not list(export.rglob(".hqov3d-*"))


def test_overwrite_never_mixes_two_commands_runs(kitti_run, tmp_path):
    kitti = need(KITTI_ROOT)
    target = tmp_path / "target"
    shutil.copytree(kitti_run, target)
    before = checksums(kitti, kitti_run, target)
    cases = [
        ["export", str(kitti_run), "--data", str(kitti), "--to", "kitti", "--out", str(target), "--overwrite"],
        ["track", str(kitti_run), "--data", str(kitti), "--out", str(target), "--overwrite"],
        ["evaluate", str(kitti_run), "--data", str(kitti), "--out", str(target), "--overwrite"],
        ["review", str(kitti_run), "--data", str(kitti), "--out", str(target), "--overwrite"],
    ]
    for args in cases:
        res = runner.invoke(app, args)
        assert res.exit_code != 0 and "holds a propose run" in str(res.exception), (args, res.output)
        assert "choose another --out" in str(res.exception) and "\n" not in str(res.exception)
    assert checksums(kitti, kitti_run, target) == before and not (target / LOCK_NAME).exists()
    res = _propose(target, "--method", "baseline", "--overwrite")  # the same command replaces its run as before
    assert res.exit_code == 0, res.output
    assert json.loads((target / "manifest.json").read_text())["command"] == "propose"


def test_an_earlier_versions_frame_run_is_replaced_only_by_a_frame_run(tmp_path):
    legacy = tmp_path / "legacy"
    (legacy / "frames").mkdir(parents=True)
    (legacy / "frames" / "a.json").write_text(json.dumps({"frame_id": "a", "fingerprint": "old", "method": "imcv"}))
    (legacy / "summary.json").write_text(json.dumps({"method": "imcv", "fingerprint": "old", "classes": {},
                                                     "config": {}}))
    before = checksums(legacy)
    for command in ("review", "export", "evaluate"):
        with pytest.raises(DataError, match="holds a frame run of an earlier hqov3d version"):
            RunFolder(legacy, command, {}, LAYOUTS[command]).claim("new", ["a"], overwrite=True)
    assert checksums(legacy) == before
    assert RunFolder(legacy, "track", {}).claim("new", ["a"], overwrite=True) is False
    assert not (legacy / "frames" / "a.json").exists() and not (legacy / "summary.json").exists()


def test_a_folder_in_use_is_refused_and_left_alone(kitti_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(kitti_run, out)
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT)  # another run holds the folder
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.write(fd, b"pid 4242\n")
        before = checksums(out)
        for extra in ([], ["--overwrite"], ["--method", "baseline", "--overwrite"]):
            res = _propose(out, *extra)
            assert res.exit_code != 0 and "in use by another hqov3d run (pid 4242)" in str(res.exception), res.output
        assert checksums(out) == before
    finally:
        os.close(fd)  # that run ends (or is killed): its lock file stays, its lock is gone
    res = _propose(out)
    assert res.exit_code == 0, res.output
    assert not (out / LOCK_NAME).exists()  # released at the end of the run


def _claim_at_once(out: str, fingerprint: str, start, hold, results) -> None:
    """One of several runs started at once into ``out``: claim it, report, and hold it until told."""
    folder = RunFolder(Path(out), "propose", {})  # kept until the end: a run holds its folder while it lives
    start.wait()
    try:
        folder.claim(fingerprint, ["a"])
        results.put((fingerprint, "claimed"))
    except DataError as exc:
        results.put((fingerprint, str(exc)))
    hold.wait()
    folder.release()


@pytest.mark.slow
def test_runs_started_at_once_into_one_folder_claim_it_once(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    start, hold, results = ctx.Barrier(4), ctx.Event(), ctx.Queue()
    runs = [ctx.Process(target=_claim_at_once, args=(str(tmp_path / "out"), f"fp{i}", start, hold, results))
            for i in range(4)]
    for run in runs:
        run.start()
    try:
        outcome = dict(results.get(timeout=120) for _ in runs)
    finally:
        hold.set()
        for run in runs:
            run.join(timeout=30)
    winners = [fp for fp, what in outcome.items() if what == "claimed"]
    assert len(winners) == 1, outcome
    losers = [what for fp, what in outcome.items() if fp != winners[0]]
    assert all("in use by another hqov3d run (pid " in what for what in losers), outcome
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["fingerprint"] == winners[0]
