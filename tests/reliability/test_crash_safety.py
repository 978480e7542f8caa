"""Runs killed with SIGKILL resume to exactly the uninterrupted result; same seed, same bytes."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import pytest
import torch
from safetensors.torch import load_file

from hqov3d.classes import NUSCENES_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.run_summary import read_run_summary
from hqov3d.denoiser.train import train_denoiser
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.refine import run_refine
from tests.support.denoiser import small_denoiser_config, small_denoiser_toml

CLI = [sys.executable, "-m", "hqov3d.cli"]


def _kill_when(cmd: list[str], ready: Callable[[], bool], timeout: float = 300) -> None:
    """Start ``cmd`` and SIGKILL it as soon as ``ready()``; fail if it ends first."""
    with tempfile.TemporaryFile("w+") as log:  # a file, not a pipe nobody reads: a full pipe would block the run
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log, text=True)
        start = time.monotonic()
        while proc.poll() is None and time.monotonic() - start < timeout:
            if ready():
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                return
            time.sleep(0.005)
        proc.kill()
        proc.wait()
        log.seek(0)
        pytest.fail(f"the run ended (rc {proc.returncode}) before it could be killed: {log.read()[-2000:]}")


def _proposals(folder: Path) -> dict:
    out = {}
    for path in sorted((folder / "frames").glob("*.json")):
        rec = json.loads(path.read_text())
        out[rec["frame_id"]] = (rec["status"], rec.get("proposals"), rec.get("skipped"))
    return out


def _temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name.endswith((".tmp", ".next"))]


@pytest.mark.slow
def test_killed_propose_resumes_to_the_uninterrupted_output(synth_world, tmp_path):
    args = [str(synth_world), "--classes", ",".join(NUSCENES_CLASSES), "--sweeps", "2"]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert subprocess.run(CLI + ["propose", *args, "--out", str(whole)], capture_output=True).returncode == 0
    frames = killed / "frames"
    _kill_when(CLI + ["propose", *args, "--out", str(killed)],
               lambda: frames.is_dir() and len(list(frames.glob("*.json"))) >= 2)
    done = len(list(frames.glob("*.json")))
    assert 2 <= done < 6 and not (killed / "summary.json").exists()
    (frames / ".hqov3d-0123.json.abcd.tmp").write_text('{"half": ')  # what a kill inside a write leaves behind
    proc = subprocess.run(CLI + ["propose", *args, "--out", str(killed)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = read_run_summary(killed)
    assert summary.processed == 6 - done and not summary.failed
    assert _proposals(killed) == _proposals(whole)
    assert (killed / "results_nusc.json").read_bytes() == (whole / "results_nusc.json").read_bytes()
    assert not _temporaries(killed)


@pytest.mark.slow
def test_killed_training_resumes_the_same_loss_curve(synth_world, tmp_path):
    cfg = tmp_path / "small.toml"
    cfg.write_text(small_denoiser_toml(epochs=4))
    args = [str(synth_world), "--split", "synth_train", "--config", str(cfg)]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert subprocess.run(CLI + ["train-denoiser", *args, "--out", str(whole)], capture_output=True).returncode == 0

    def one_epoch_done() -> bool:
        try:
            return json.loads((killed / "checkpoint.json").read_text())["epoch"] >= 1
        except (OSError, ValueError, KeyError):
            return False

    _kill_when(CLI + ["train-denoiser", *args, "--out", str(killed)], one_epoch_done)
    epoch_at_kill = json.loads((killed / "checkpoint.json").read_text())["epoch"]
    assert 1 <= epoch_at_kill < 4
    proc = subprocess.run(CLI + ["train-denoiser", *args, "--out", str(killed)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    a, b = (json.loads((d / "checkpoint.json").read_text()) for d in (whole, killed))
    assert [h["loss"] for h in a["history"]] == [h["loss"] for h in b["history"]] and len(a["history"]) == 4
    wa, wb = (load_file(str(d / "model.safetensors")) for d in (whole, killed))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not _temporaries(killed)


def test_checkpoint_write_interrupted_at_every_stage_stays_consistent(synth_world, tmp_path):
    """A kill between the checkpoint's three moves: before the commit the old checkpoint stands, after it the new."""
    from hqov3d.denoiser.checkpoint import load_model, read_checkpoint_json, save_checkpoint, sha256_of

    spec = DatasetSpec(str(synth_world), split="synth_train")
    cfg = small_denoiser_config(epochs=1)
    out = tmp_path / "ck"
    train_denoiser(spec, cfg, out, progress=False)
    old = (out / "model.safetensors").read_bytes()
    (out / "model.safetensors.next").write_bytes(b"uncommitted new weights")  # killed before the commit
    assert read_checkpoint_json(out)["epoch"] == 1  # a reader sees the old checkpoint and leaves the write alone
    assert (out / "model.safetensors").read_bytes() == old and (out / "model.safetensors.next").exists()
    (out / "model.safetensors.next").unlink()
    (out / "model.safetensors").rename(out / "model.safetensors.next")  # killed after the commit, before rename
    (out / "optimizer.safetensors").rename(out / "optimizer.safetensors.next")
    meta = read_checkpoint_json(out)  # any reader rolls a committed write forward
    for name in ("model.safetensors", "optimizer.safetensors"):
        assert meta["sha256"][name] == sha256_of(out / name) and not (out / f"{name}.next").exists()
    (out / "model.safetensors.next").write_bytes(b"uncommitted again")
    (out / ".hqov3d-checkpoint.json.x.tmp").write_text("{")
    model, _, meta = load_model(out)
    save_checkpoint(out, model, None, cfg, {"epoch": 2, "history": meta["history"]})  # the next writer clears them
    assert read_checkpoint_json(out)["epoch"] == 2 and not _temporaries(out)
    assert read_checkpoint_json(out)["sha256"]["model.safetensors"] == sha256_of(out / "model.safetensors")


@pytest.mark.slow
def test_same_seed_same_bytes(synth_world, kitti_root, tmp_path):
    spec = DatasetSpec(str(synth_world))
    for run in ("a", "b"):
        run_propose(spec, ProposeConfig(), tmp_path / f"p{run}", progress=False)
        run_propose(DatasetSpec(str(kitti_root)), ProposeConfig(classes=("Car", "Pedestrian", "Cyclist")),
                    tmp_path / f"k{run}", progress=False)
        cfg = small_denoiser_config(epochs=1)
        train_denoiser(DatasetSpec(str(synth_world), split="synth_train"), cfg, tmp_path / f"c{run}", progress=False)
        run_refine(tmp_path / f"p{run}", spec, tmp_path / f"c{run}", tmp_path / f"r{run}", progress=False)
    for name in ("p", "r"):
        assert (tmp_path / f"{name}a" / "results_nusc.json").read_bytes() == \
            (tmp_path / f"{name}b" / "results_nusc.json").read_bytes()
    assert (tmp_path / "ca" / "model.safetensors").read_bytes() == (tmp_path / "cb" / "model.safetensors").read_bytes()
    labels = sorted((tmp_path / "ka" / "kitti").glob("*.txt"))
    assert len(labels) == 6
    assert all(p.read_bytes() == (tmp_path / "kb" / "kitti" / p.name).read_bytes() for p in labels)
    assert _proposals(tmp_path / "ra") == _proposals(tmp_path / "rb")
