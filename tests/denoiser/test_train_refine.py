"""Training on base classes only, checkpoints (safetensors + JSON), resumption, refinement outputs."""
from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hqov3d.classes import NOVEL_CLASSES
from hqov3d.data import DatasetSpec, open_dataset
from hqov3d.denoiser.checkpoint import load_model
from hqov3d.denoiser.config import BevConfig, DenoiserConfig, ModelConfig
from hqov3d.denoiser.frames import base_native_names, training_targets
from hqov3d.denoiser.train import train_denoiser
from hqov3d.errors import DataError
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.refine import RefineConfig, run_refine
from hqov3d.seeker import SeekerConfig
from tests.support.denoiser import small_denoiser_config, small_denoiser_toml
from tests.support.torchrun import train_with_ddp_and_alone


@pytest.fixture(scope="module")
def trained(synth_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt")
    summary = train_denoiser(DatasetSpec(str(synth_world), split="synth_train"), small_denoiser_config(), out,
                             progress=False)
    return out, summary


def test_novel_ground_truth_never_reaches_training(synth_world):
    ds = open_dataset(synth_world)
    cfg = DenoiserConfig()
    base, novel = base_native_names(ds, cfg)
    assert base == set(cfg.base_classes) and novel == set(NOVEL_CLASSES)
    seen, present = set(), set()
    for fid in ds.frame_ids():
        frame = ds.load_frame(fid)
        present |= set(frame.gt_names)
        boxes, names = training_targets(frame, cfg, base, novel)
        assert len(boxes) == len(names)
        seen |= set(names)
    assert present & set(NOVEL_CLASSES), "the world has novel objects to leave out"
    assert seen and not seen & set(NOVEL_CLASSES) and seen <= set(cfg.base_classes)


def test_checkpoint_files_and_trained_classes(synth_world, trained):
    out, summary = trained
    assert {p.name for p in out.iterdir()} == {"model.safetensors", "optimizer.safetensors", "checkpoint.json"}
    meta = json.loads((out / "checkpoint.json").read_text())
    assert meta["epoch"] == 2 and [h["epoch"] for h in meta["history"]] == [1, 2]
    assert meta["history"] == summary.history
    # 4 training frames, 2 per step: 2 steps an epoch, each with a finite loss
    assert all(h["steps"] == 2 and np.isfinite(h["loss"]) for h in meta["history"]), meta["history"]
    # the boxes trained on, per class: exactly the base-class targets of the training split, every frame once
    ds = DatasetSpec(str(synth_world), split="synth_train").open()
    trained_cfg = load_model(out)[1]
    base, novel = base_native_names(ds, trained_cfg)
    expected = Counter(n for fid in ds.frame_ids() for n in training_targets(ds.load_frame(fid), trained_cfg, base,
                                                                             novel)[1])
    assert expected and meta["trained_on"]["box_counts"] == dict(expected)
    assert set(expected) <= set(DenoiserConfig().base_classes) and meta["trained_on"]["frames"] == 4
    assert load_file(str(out / "model.safetensors"))  # plain tensors, no pickle
    model, cfg, _ = load_model(out)
    assert cfg.model.d_model == 32 and not model.training


def test_resume_continues_the_loss_curve_and_is_deterministic(synth_world, trained, tmp_path):
    out, first = trained
    spec = DatasetSpec(str(synth_world), split="synth_train")
    copy = tmp_path / "resume"
    train_denoiser(spec, small_denoiser_config(epochs=1), copy, progress=False)
    with pytest.raises(DataError, match="another configuration"):
        train_denoiser(spec, small_denoiser_config(epochs=2, lr=5e-4), copy, progress=False)  # another lr
    longer = train_denoiser(spec, small_denoiser_config(epochs=2), copy, progress=False)  # 1 more epoch
    straight = train_denoiser(spec, small_denoiser_config(epochs=2), tmp_path / "straight", progress=False)
    assert [h["loss"] for h in straight.history] == pytest.approx([h["loss"] for h in first.history], rel=1e-6)
    assert [h["loss"] for h in longer.history] == pytest.approx([h["loss"] for h in first.history], rel=1e-6)
    w1 = load_file(str(out / "model.safetensors"))
    w2 = load_file(str(tmp_path / "straight" / "model.safetensors"))
    assert all(torch.equal(w1[k], w2[k]) for k in w1), "same seed, same weights"
    w3 = load_file(str(copy / "model.safetensors"))
    assert all(torch.equal(w1[k], w3[k]) for k in w1), "resumed for one more epoch = trained straight"
    cfg3 = small_denoiser_config(epochs=3)
    restarted = train_denoiser(spec, cfg3, copy, progress=False, restart=True)
    assert len(restarted.history) == 3


def test_wrong_architecture_and_corrupt_weights(trained, tmp_path):
    out, _ = trained
    with pytest.raises(DataError, match=r"another architecture: model.channels: 32 != 16"):
        load_model(out, expect=DenoiserConfig(bev=BevConfig(extent=40.0, cell=0.5), model=ModelConfig(d_model=32)))
    bad = tmp_path / "bad"
    bad.mkdir()
    meta = json.loads((out / "checkpoint.json").read_text())
    meta["config"]["model"]["d_model"] = 48
    (bad / "checkpoint.json").write_text(json.dumps(meta))
    (bad / "model.safetensors").write_bytes((out / "model.safetensors").read_bytes())
    with pytest.raises(DataError, match="weights do not fit the checkpoint's config"):
        load_model(bad)
    with pytest.raises(DataError, match="not a denoiser checkpoint"):
        load_model(tmp_path)


def test_refine_writes_the_propose_formats(synth_world, trained, tmp_path):
    out, _ = trained
    spec = DatasetSpec(str(synth_world), split="synth_val")
    props = tmp_path / "props"
    run_propose(spec, ProposeConfig(classes=("truck", "car", "pedestrian", "traffic_cone")), props, progress=False)
    refined = tmp_path / "refined"
    summary = run_refine(props, spec, out, refined, progress=False)
    assert summary.failed == {} and summary.proposals > 0
    checked = {"proposals": 0, "gate_kept": 0}
    for rec_path in (refined / "frames").glob("*.json"):
        rec = json.loads(rec_path.read_text())
        for p in rec["proposals"]:
            prov = p["provenance"]
            assert {"box_before", "iou_pred", "score_before"} <= set(prov)
            # fused with the proposal's own confidence by default
            assert p["score"] == pytest.approx(0.6 * prov["iou_pred"] + 0.4 * prov["score_before"], abs=1e-5)
            assert 0.0 <= prov["iou_pred"] <= 1.0
            checked["proposals"] += 1
            if not prov["refined"]:  # the gate kept the proposal as it was
                assert p["box"] == pytest.approx(prov["box_before"], abs=1e-4)
                checked["gate_kept"] += 1
    assert checked["proposals"] == summary.proposals and checked["gate_kept"] > 0, checked
    results = json.loads((refined / "results_nusc.json").read_text())["results"]
    assert set(results) == {json.loads(p.read_text())["frame_id"] for p in (props / "frames").glob("*.json")}
    again = run_refine(props, spec, out, refined, progress=False)
    assert again.processed == 0  # resumable
    paper = run_refine(props, spec, out, tmp_path / "paper", RefineConfig(gate=False, fuse_with="2d"), progress=False)
    assert paper.failed == {}
    checked = 0
    for rec_path in (tmp_path / "paper" / "frames").glob("*.json"):
        for p in json.loads(rec_path.read_text())["proposals"]:
            prov = p["provenance"]
            assert prov["refined"] and p["score"] == pytest.approx(0.6 * prov["iou_pred"] + 0.4 * prov["score_2d"],
                                                                   abs=1e-5)
            checked += 1
    assert checked == paper.proposals == summary.proposals


def test_refine_bad_input(synth_world, trained, tmp_path):
    out, _ = trained
    val = DatasetSpec(str(synth_world), split="synth_val")
    props = tmp_path / "props"
    run_propose(DatasetSpec(str(synth_world), split="synth_train"), ProposeConfig(classes=("car",)), props,
                progress=False)
    summary = run_refine(props, val, out, tmp_path / "r", progress=False)  # frames of another split
    assert len(summary.failed) == 4 and all("the frame is not in" in e for e in summary.failed.values())
    none = tmp_path / "none"
    run_propose(val, ProposeConfig(classes=("bus",), seeker=SeekerConfig(gt2d_min_points=10**6)), none,
                progress=False)
    empty = run_refine(none, val, out, tmp_path / "r2", progress=False)
    assert empty.proposals == 0 and empty.failed == {}
    (tmp_path / "not_a_run").mkdir()
    with pytest.raises(DataError, match="not a propose or track output folder"):
        run_refine(tmp_path / "not_a_run", val, out, tmp_path / "r3", progress=False)
    with pytest.raises(DataError, match="write over or inside its input PROPOSALS"):
        run_refine(props, val, out, props / "refined", progress=False)


def test_ablation_modes_train_and_refine(synth_world, tmp_path):
    spec = DatasetSpec(str(synth_world), split="synth_train")
    for name, kw in (("direct", {"mode": "direct"}), ("nosuper", {"super_category": False})):
        cfg = small_denoiser_config(epochs=1, **kw)
        train_denoiser(spec, cfg, tmp_path / name, progress=False)
        from hqov3d.denoiser.refiner import Refiner

        refiner = Refiner(tmp_path / name, gate=False)
        frame = open_dataset(synth_world).load_frame(open_dataset(synth_world).frame_ids()[0])
        boxes = frame.gt_boxes[:3]
        refined, iou, fused, changed = refiner.refine(frame, boxes, list(frame.gt_names[:3]), np.ones(3))
        assert changed.all()  # no gate: every box is the refined one
        assert refined.shape == (3, 7) and np.all(np.isfinite(refined))
        assert refiner.steps == (1 if name == "direct" else 2)
        gated = Refiner(tmp_path / name, gate=True)
        noisy = boxes + np.array([0.6, -0.4, 0.0, 0.0, 0.0, 0.0, 0.3])
        out, iou_g, _, kept_refined = gated.refine(frame, noisy, list(frame.gt_names[:3]), np.ones(3))
        np.testing.assert_array_equal(out[~kept_refined], noisy[~kept_refined])  # the gate keeps proposals as they are
        np.testing.assert_allclose(out[kept_refined], refiner.refine(frame, noisy, list(frame.gt_names[:3]),
                                                                     np.ones(3))[0][kept_refined], atol=1e-6)
        assert np.all((iou_g >= 0) & (iou_g <= 1))


@pytest.mark.slow
def test_torchrun_ddp_on_cpu_matches_one_process(synth_world, tmp_path):
    """Two gloo processes under torchrun train without code changes (proposal pairs included: rank 0 proposes),
    write one checkpoint, and follow the loss curve, weights and box counts of one process with the same seed and
    global batch."""
    metas = train_with_ddp_and_alone(synth_world, small_denoiser_toml(proposal_pairs=2), tmp_path)
    assert [m["epoch"] for m in metas] == [2, 2]
    assert metas[0]["history"][0]["steps"] == metas[1]["history"][0]["steps"] == 2  # 4 frames, 2 per global step
    for a, b in zip(metas[0]["history"], metas[1]["history"]):
        for key in ("loss", "l1", "vfl", "quality"):
            assert a[key] == pytest.approx(b[key], rel=1e-4, abs=1e-6), (key, a, b)
    counts = [m["trained_on"]["box_counts"] for m in metas]
    assert counts[0] == counts[1] and sum(counts[0].values()) > 0
    w_ddp, w_one = (load_file(str(tmp_path / d / "model.safetensors")) for d in ("ddp", "one"))
    for name in w_one:
        torch.testing.assert_close(w_ddp[name], w_one[name], rtol=1e-3, atol=1e-4, msg=name)


def test_resume_refuses_other_data_and_untrained_checkpoints(synth_world, trained, tmp_path):
    """A checkpoint resumes only on the data it was trained on; a run that learns nothing writes no checkpoint."""
    import shutil

    out = tmp_path / "ck"
    shutil.copytree(trained[0], out)
    cfg = small_denoiser_config()
    with pytest.raises(DataError, match="trained on other data"):
        train_denoiser(DatasetSpec(str(synth_world), split="synth_val"), cfg, out, progress=False)
    nothing = tmp_path / "nothing"
    with pytest.raises(DataError, match="no box of the base classes"):
        train_denoiser(DatasetSpec(str(synth_world), split="synth_train"),
                       small_denoiser_config(base_classes=("barrier",), novel_classes=("truck",), min_points=10**6),
                       nothing, progress=False)
    assert not (nothing / "checkpoint.json").exists() and not (nothing / "model.safetensors").exists()
