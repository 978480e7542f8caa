"""``train-denoiser --out`` is guarded like every command's output: apart from its inputs, one run per folder, never
another command's or tool's folder, ``--overwrite`` deleting only its own files, no resuming onto data that changed;
a full disk during a checkpoint write is one line and leaves the previous checkpoint; a dataset named twice counts
once. Every case trains the small denoiser for an epoch or two on the synthetic world (well under a second each)."""
from __future__ import annotations

import errno
import json
import logging
import shutil
import sys
from pathlib import Path

import pytest

from hqov3d.data import DatasetSpec
from hqov3d.denoiser.checkpoint import read_checkpoint_json, sha256_of
from hqov3d.denoiser.train import train_denoiser
from hqov3d.errors import DataError
from hqov3d.pipeline.train import run_train_denoiser
from tests.support.denoiser import small_denoiser_config, small_denoiser_toml
from tests.support.files import checksums

SPLIT = "synth_train"


@pytest.fixture()
def world(synth_world, tmp_path) -> Path:
    """A copy of the synthetic world (a test may change it, or look for files written into it)."""
    return Path(shutil.copytree(synth_world, tmp_path / "world"))


def _train(data: Path | list[Path], out: Path, epochs: int = 1, **options):
    specs = [DatasetSpec(str(d), split=SPLIT) for d in (data if isinstance(data, list) else [data])]
    lr = options.pop("lr", 1e-3)
    return run_train_denoiser(specs, small_denoiser_config(epochs=epochs, lr=lr), out, progress=False, **options)


def test_out_is_kept_apart_from_the_training_data_and_the_weights_it_starts_from(world, tmp_path):
    before = checksums(world)
    with pytest.raises(DataError, match="inside its input DATA "):
        _train(world, world / "v1.0-synth" / "ck")
    second = Path(shutil.copytree(world, tmp_path / "more" / "world"))
    with pytest.raises(DataError, match="holds its input DATA 2"):  # the second of two datasets
        _train([world, second], tmp_path / "more", overwrite=True)
    ck = tmp_path / "ck"
    _train(world, ck)
    weights = (ck / "model.safetensors").read_bytes()
    tuned = DatasetSpec(str(world), split=SPLIT)
    with pytest.raises(DataError, match="train.init_from"):  # fine-tuning into the folder it starts from
        run_train_denoiser([tuned], small_denoiser_config(epochs=2, init_from=str(ck)), ck, progress=False,
                           overwrite=True)
    assert checksums(world) == before and checksums(second) == {
        k.replace(str(world), str(second)): v for k, v in before.items()}
    assert (ck / "model.safetensors").read_bytes() == weights


def test_another_commands_or_tools_folder_is_refused_even_with_overwrite(world, tmp_path):
    run = tmp_path / "propose_run"  # a propose run's folder, as propose leaves it
    (run / "frames").mkdir(parents=True)
    (run / "frames" / "a.json").write_text("{}")
    (run / "summary.json").write_text("{}")
    (run / "manifest.json").write_text(json.dumps({"command": "propose", "fingerprint": "f", "inputs": {},
                                                   "frames": ["a"], "tool": "hqov3d"}))
    model = tmp_path / "their_model"  # another tool's model folder, with a checkpoint.json of its own
    model.mkdir()
    (model / "model.safetensors").write_bytes(b"their weights")
    (model / "checkpoint.json").write_text(json.dumps({"step": 1200, "config": {"hidden": 64}}))
    theirs = tmp_path / "their_manifest"  # another tool's folder that happens to name its index manifest.json
    theirs.mkdir()
    (theirs / "manifest.json").write_text(json.dumps({"files": ["model.safetensors"]}))
    before = checksums(run, model, theirs)
    for folder, reason in ((run, "a propose run"), (model, "not written by hqov3d"),
                           (theirs, "manifest.json hqov3d did not write")):
        for overwrite in (False, True):
            with pytest.raises(DataError, match=reason):
                _train(world, folder, overwrite=overwrite)
    assert checksums(run, model, theirs) == before


def test_one_run_per_folder_and_overwrite_deletes_only_its_own_files(world, tmp_path):
    ck = tmp_path / "ck"
    train_denoiser(DatasetSpec(str(world), split=SPLIT), small_denoiser_config(epochs=1), ck, progress=False)
    assert not (ck / "manifest.json").exists()  # a checkpoint folder of an earlier version: no manifest
    assert _train(world, ck, epochs=2).history[0]["epoch"] == 1  # resumed, and now guarded
    assert json.loads((ck / "manifest.json").read_text())["command"] == "train-denoiser"
    assert json.loads((ck / "summary.json").read_text())["epochs"] == 2
    (ck / "notes.txt").write_text("the user's own notes")
    with pytest.raises(DataError, match="another configuration"):
        _train(world, ck, epochs=2, lr=5e-4)
    assert read_checkpoint_json(ck)["epoch"] == 2
    _train(world, ck, epochs=1, lr=5e-4, overwrite=True)
    meta = read_checkpoint_json(ck)
    assert meta["epoch"] == 1 and meta["config"]["train"]["lr"] == 5e-4
    assert (ck / "notes.txt").read_text() == "the user's own notes"


def test_resuming_after_the_training_data_changed_is_refused(world, tmp_path):
    ck = tmp_path / "ck"
    _train(world, ck, epochs=1)
    table = world / "v1.0-synth" / "sample_annotation.json"
    rows = json.loads(table.read_text())
    rows[0]["translation"][0] += 0.75  # one box moved: the same frames, other annotations
    table.write_text(json.dumps(rows))
    weights = (ck / "model.safetensors").read_bytes()
    with pytest.raises(DataError, match="training data changed since"):
        _train(world, ck, epochs=2)
    assert read_checkpoint_json(ck)["epoch"] == 1 and (ck / "model.safetensors").read_bytes() == weights
    assert _train(world, ck, epochs=2, restart=True).history[-1]["epoch"] == 2  # starting over is allowed


def test_the_same_dataset_twice_is_trained_on_once(world, tmp_path, caplog):
    link = tmp_path / "link_to_world"
    link.symlink_to(world, target_is_directory=True)
    spelled = Path(str(world.parent / "." / world.name))
    once = _train(world, tmp_path / "once")
    with caplog.at_level(logging.WARNING):
        thrice = _train([world, link, spelled], tmp_path / "thrice")
    assert thrice.frames == once.frames
    warned = [r.getMessage() for r in caplog.records if "more than once" in r.getMessage()]
    assert len(warned) == 2 and str(link) in warned[0] and str(spelled) in warned[1], warned
    assert len(read_checkpoint_json(tmp_path / "thrice")["trained_on"]["datasets"]) == 1


@pytest.mark.parametrize("failing", ["tensors", "commit"])
def test_a_full_disk_during_a_checkpoint_write_is_one_line_and_keeps_the_previous_one(
        world, tmp_path, monkeypatch, caplog, failing):
    import hqov3d.denoiser.checkpoint as checkpoint
    from hqov3d.cli.app import main

    ck = tmp_path / "ck"
    (tmp_path / "small.toml").write_text(small_denoiser_toml())
    argv = ["hqov3d", "train-denoiser", str(world), "--split", SPLIT, "--out", str(ck),
            "--config", str(tmp_path / "small.toml")]
    monkeypatch.setattr(sys, "argv", argv + ["--epochs", "1"])
    with pytest.raises(SystemExit) as done:
        main()
    assert done.value.code in (0, None)
    old = read_checkpoint_json(ck)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    if failing == "tensors":  # the weights' own write
        real_open = open
        monkeypatch.setattr(checkpoint, "open", lambda path, mode="r", *a, **k: full() if "w" in mode
                            else real_open(path, mode, *a, **k), raising=False)
    else:  # checkpoint.json, the commit point, after the new tensors are written
        monkeypatch.setattr(checkpoint, "write_atomic", full)
    monkeypatch.setattr(sys, "argv", argv + ["--epochs", "2"])
    caplog.clear()
    with pytest.raises(SystemExit) as done:
        main()
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert done.value.code == 2 and len(errors) == 1, errors
    assert "No space left on device" in errors[0] and "previous checkpoint stays" in errors[0], errors
    assert read_checkpoint_json(ck) == old  # the epoch-1 checkpoint stands, its files whole
    assert sha256_of(ck / "model.safetensors") == old["sha256"]["model.safetensors"]
    assert not list(ck.glob("*.next")) and not list(ck.glob(".hqov3d-*.tmp"))
    monkeypatch.undo()
    monkeypatch.setattr(sys, "argv", argv + ["--epochs", "2"])
    with pytest.raises(SystemExit) as done:
        main()  # the same command resumes once there is room
    assert done.value.code in (0, None) and read_checkpoint_json(ck)["epoch"] == 2
