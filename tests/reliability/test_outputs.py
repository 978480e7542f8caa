"""Never lose, mix or overwrite data: outputs apart from inputs, one run per folder, own files only, injective record
names, the user's umask, workers that die with their parent. Every case checks that no input file changed."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from hqov3d.cli import app
from hqov3d.data.records import FrameRecord, Proposal, read_record
from hqov3d.data.run_summary import read_run_summary
from hqov3d.files import safe_name, write_atomic
from tests.support.files import checksums
from tests.support.shared import KITTI_ROOT, need

runner = CliRunner()


@pytest.fixture()
def kitti(tmp_path) -> Path:
    """A copy of the shared KITTI frames (so a test can look for files written into it)."""
    src = need(KITTI_ROOT / "training")
    dst = tmp_path / "kitti" / "training"
    shutil.copytree(src, dst)
    return dst.parent


def _propose(data: Path, out: Path, *extra: str):
    return runner.invoke(app, ["propose", str(data), "--classes", "Car,Pedestrian", "--out", str(out), *extra])


def test_no_command_writes_over_or_inside_its_inputs(kitti, tmp_path):
    before = checksums(kitti)
    run = tmp_path / "run"
    assert _propose(kitti, run).exit_code == 0
    cases = [
        ["propose", str(kitti), "--out", str(kitti / "training" / "out")],
        ["propose", str(kitti), "--out", str(tmp_path)],  # holds the data
        ["export", str(run), "--data", str(kitti), "--to", "kitti", "--out", str(kitti / "training")],
        ["export", str(run), "--data", str(kitti), "--to", "kitti", "--out", str(run)],
        ["evaluate", str(run), "--data", str(kitti), "--out", str(run / "eval")],
    ]
    for args in cases:
        res = runner.invoke(app, args)
        assert res.exit_code != 0 and "input" in str(res.exception), (args, res.output)
    assert checksums(kitti) == before
    assert not (kitti / "training" / "out").exists()


def test_refine_into_its_own_proposals_is_refused(tmp_path):
    from hqov3d.data import DatasetSpec
    from hqov3d.errors import DataError
    from hqov3d.pipeline.refine import run_refine

    (tmp_path / "p").mkdir()
    with pytest.raises(DataError, match="write over or inside its input PROPOSALS"):
        run_refine(tmp_path / "p", DatasetSpec(str(tmp_path)), tmp_path / "ckpt", tmp_path / "p")


def test_an_info_file_as_export_out_is_refused(nuscenes_demo_info, tmp_path):
    before = checksums(nuscenes_demo_info)
    run = tmp_path / "run"
    assert runner.invoke(app, ["propose", str(nuscenes_demo_info), "--out", str(run)]).exit_code == 0
    res = runner.invoke(app, ["export", str(run), "--data", str(nuscenes_demo_info), "--out", str(nuscenes_demo_info)])
    assert res.exit_code != 0 and "write over or inside its input DATA" in str(res.exception)
    assert checksums(nuscenes_demo_info) == before


def test_one_run_per_folder_overwrite_clears_only_own_files(kitti, tmp_path):
    run = tmp_path / "run"
    assert _propose(kitti, run).exit_code == 0
    assert _propose(kitti, run).exit_code == 0  # the same run again: resumes, nothing to do
    (run / "notes.txt").write_text("mine")
    (run / ".user.tmp").write_text("mine too")
    for extra in (["--method", "baseline"], ["--limit", "2"]):  # another run; fewer frames than the folder holds
        res = _propose(kitti, run, *extra)
        assert res.exit_code != 0 and "--overwrite" in str(res.exception), res.output
        assert len(list((run / "frames").glob("*.json"))) == 6
    res = _propose(kitti, run, "--limit", "2", "--overwrite")
    assert res.exit_code == 0, res.output
    assert sorted(p.stem for p in (run / "frames").glob("*.json")) == ["000000", "000001"]
    assert len(list((run / "kitti").glob("*.txt"))) == 2
    assert (run / "notes.txt").read_text() == "mine" and (run / ".user.tmp").read_text() == "mine too"
    assert _propose(kitti, run).exit_code == 0  # more frames than the folder holds: the run continues
    assert json.loads((run / "manifest.json").read_text())["frames"] == [f"{i:06d}" for i in range(6)]


def test_a_folder_that_is_not_the_tools_is_never_written(kitti, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / ".keep.tmp").write_text("x")
    before = checksums(other)
    for extra in ([], ["--overwrite"]):
        res = _propose(kitti, other, *extra)
        assert res.exit_code != 0 and "not written by hqov3d" in str(res.exception)
    assert checksums(other) == before and sorted(p.name for p in other.iterdir()) == [".keep.tmp"]
    (tmp_path / "a_file").write_text("x")
    res = _propose(kitti, tmp_path / "a_file")
    assert res.exit_code != 0 and "must be a folder" in str(res.exception)


@given(st.lists(st.text(min_size=1, max_size=300), min_size=2, max_size=6, unique=True))
def test_record_names_are_one_to_one_and_portable(ids):
    names = [safe_name(i) for i in ids]
    assert len(set(names)) == len(ids)
    for name in names:
        assert len(name.encode()) <= 200 and not name.startswith(".") and "/" not in name and "\0" not in name


def test_ids_differing_only_in_unsafe_characters_get_their_own_records(tmp_path):
    ids = ["scene/1", "scene:1", "scene_1", "scene%2F1"]
    for i, fid in enumerate(ids):
        FrameRecord(fid, "fp", "imcv", proposals=[Proposal(np.full(7, float(i + 1)), "car", 0.5)]).write(tmp_path)
    assert len(list((tmp_path / "frames").glob("*.json"))) == 4
    for i, fid in enumerate(ids):
        assert read_record(tmp_path, fid).boxes[0, 0] == i + 1


def test_files_follow_the_umask(tmp_path):
    mask = os.umask(0)
    os.umask(mask)
    write_atomic(tmp_path / "x.json", "{}")
    assert (tmp_path / "x.json").stat().st_mode & 0o777 == 0o666 & ~mask


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to find the worker processes")
def test_workers_die_with_their_parent(synth_world, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "hqov3d.cli", "propose", str(synth_world), "--workers", "2",
                             "--sweeps", "2", "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    workers: list[int] = []
    while time.time() < deadline and len(workers) < 2 and proc.poll() is None:
        workers = [c for c in _children(proc.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text(
            errors="replace")] if Path(f"/proc/{proc.pid}").exists() else []
        time.sleep(0.1)
    assert len(workers) == 2, "the run should have started two workers"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()

    def alive() -> list[int]:
        out = []
        for w in workers:
            try:
                if Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                    out.append(w)
            except OSError:
                pass
        return out

    deadline = time.time() + 30  # a worker still importing stops as soon as it starts up
    while alive() and time.time() < deadline:
        time.sleep(0.2)
    assert not alive(), f"workers {alive()} outlived their parent"
    written = sorted((out / "frames").glob("*.json")) if (out / "frames").is_dir() else []
    time.sleep(2)
    assert (sorted((out / "frames").glob("*.json")) if (out / "frames").is_dir() else []) == written  # nobody writes


def test_the_same_data_by_another_path_resumes(kitti, tmp_path, monkeypatch):
    run = tmp_path / "run"
    assert _propose(kitti, run).exit_code == 0
    monkeypatch.chdir(kitti.parent)
    res = _propose(kitti.relative_to(kitti.parent), run)  # ./kitti instead of /abs/kitti
    assert res.exit_code == 0 and read_run_summary(run).processed == 0, res.output
