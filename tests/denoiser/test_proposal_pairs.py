"""Proposal pairs: the denoiser also learns from IMCV's own base-class proposals, matched to their boxes."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hqov3d.data import DatasetSpec, open_dataset
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.diffusion import cosine_alpha_bar
from hqov3d.denoiser.frames import FrameSet, base_native_names, match_proposals
from hqov3d.denoiser.train import train_denoiser
from hqov3d.denoiser.train_step import frame_targets
from hqov3d.geometry.iou import bev_iou_paired
from hqov3d.pipeline.train import run_train_denoiser
from tests.support.denoiser import small_denoiser_config


def pairs_cfg(copies=3, epochs=1) -> DenoiserConfig:
    return small_denoiser_config(epochs=epochs, proposal_pairs=copies)


def test_match_proposals_needs_the_same_class_and_overlap():
    gt = np.array([[10.0, 0, 0, 4, 2, 1.5, 0], [10.0, 0.2, 0, 0.8, 0.8, 1.8, 0], [30.0, 5, 0, 4, 2, 1.5, 0]])
    names = ["Car", "Pedestrian", "Car"]
    props = np.array([[10.3, 0.1, 0, 4, 2, 1.5, 0.1],   # the first car
                      [10.0, 0.2, 0, 0.6, 0.6, 1.8, 0],  # on the pedestrian, called a car: no car there
                      [50.0, 0, 0, 4, 2, 1.5, 0],        # nothing there
                      [30.0, 7.5, 0, 4, 2, 1.5, 0]])     # beside the second car, not on it
    got = match_proposals(props, ["Car", "Car", "Car", "Car"], gt, names, min_iou=0.1)
    assert got.tolist() == [0, -1, -1, -1]
    assert match_proposals(props[1:2], ["Pedestrian"], gt, names, 0.1).tolist() == [1]
    assert match_proposals(props[:1], ["Pedestrian"], gt, names, 0.1).tolist() == [-1]
    assert match_proposals(np.zeros((0, 7)), [], gt, names, 0.1).shape == (0,)


def _synthetic_pairs(ds, cfg):
    """Proposals made from each frame's base boxes: one shifted 0.4 m (matched), one 40 m away (false)."""
    base, _ = base_native_names(ds, cfg)
    found = {}
    for fid in ds.frame_ids():
        frame = ds.load_frame(fid)
        keep = np.isin(np.array(frame.gt_names, dtype=object), list(base))
        boxes = frame.gt_boxes[keep][:2].copy()
        names = list(np.array(frame.gt_names, dtype=object)[keep][:2])
        shifted = boxes + np.array([0.4, 0, 0, 0, 0, 0, 0])
        far = boxes[:1] + np.array([0, 40.0, 0, 0, 0, 0, 0])
        found[fid] = (np.concatenate([shifted, far]), names + names[:1])
    return found


@pytest.mark.slow
def test_pairs_follow_the_augmentation_and_false_ones_target_nothing(synth_world):
    spec = DatasetSpec(str(synth_world), split="synth_train")
    cfg = pairs_cfg()
    found = _synthetic_pairs(spec.open(), cfg)
    frames = FrameSet(spec, cfg, augment=True, proposals=[found])
    plain = FrameSet(spec, cfg, augment=False, proposals=[found])
    alpha_bar = cosine_alpha_bar(cfg.diffusion.steps)
    checked = 0
    for i in range(len(frames)):
        item = frames[i]
        pb, _, _, match = item[6]
        raw_pb, _, _, raw_match = plain[i][6]
        assert torch.equal(match, raw_match)
        if not (match >= 0).any():
            continue
        ok = match >= 0
        # rotation, mirror and shift move a proposal and its box together: their overlap is the same
        before = bev_iou_paired(raw_pb[ok].double().numpy(), plain[i][1][raw_match[ok]].double().numpy())
        after = bev_iou_paired(pb[ok].double().numpy(), item[1][match[ok]].double().numpy())
        np.testing.assert_allclose(after, before, atol=1e-4)
        assert (match == -1).sum() >= 1  # the far one
        noisy, t, target, goal, priors, supers, valid = frame_targets(item, cfg, alpha_bar, epoch=0)
        n_gauss = len(item[1]) * cfg.train.noisy_copies
        assert valid[:n_gauss].all() and not valid[n_gauss:].all() and valid[n_gauss:].any()
        assert (t[n_gauss:] == cfg.diffusion.t_start).all()
        first = slice(n_gauss, n_gauss + len(pb))  # the first copy is the proposal itself
        torch.testing.assert_close(noisy[first], pb, atol=1e-5, rtol=0)
        checked += 1
    assert checked


def test_proposal_pairs_need_proposals(synth_world, tmp_path):
    with pytest.raises(ValueError, match="proposal"):
        train_denoiser(DatasetSpec(str(synth_world), split="synth_train"), pairs_cfg(), tmp_path / "ck",
                       progress=False)


@pytest.mark.slow
def test_train_denoiser_makes_base_proposals_and_trains_on_them(synth_world, tmp_path):
    spec = DatasetSpec(str(synth_world), split="synth_train")
    out = tmp_path / "ck"
    summary = run_train_denoiser([spec], pairs_cfg(), out, progress=False)
    assert summary.history and np.isfinite(summary.history[-1]["loss"])
    base = set(DenoiserConfig().base_classes)
    names = set()
    for path in (out / "proposals" / "0" / "frames").glob("*.json"):
        names |= {p["name"] for p in json.loads(path.read_text()).get("proposals", [])}
    assert names and names <= base, "proposals are made for base classes only"
    ds = open_dataset(synth_world)
    assert len(list((out / "proposals" / "0" / "frames").glob("*.json"))) == len(spec.open().frame_ids())
    assert ds.frame_ids()


def test_a_reversed_proposal_is_taught_its_axis_not_a_flip():
    cfg = pairs_cfg(copies=1)
    gt = torch.tensor([[10.0, 2.0, -0.8, 4.0, 1.8, 1.5, 0.2]])
    reversed_ = gt.clone()
    reversed_[0, 6] = 0.2 + np.pi - 0.1  # pointing backwards, 0.1 rad off the axis
    prior = gt[:, 3:6].clone()
    item = (None, gt, prior, torch.zeros(1, dtype=torch.long), ["Car"], 0,
            (reversed_, prior, torch.zeros(1, dtype=torch.long), torch.zeros(1, dtype=torch.long)), None)
    noisy, t, target, goal, *_ , valid = frame_targets(item, cfg, cosine_alpha_bar(cfg.diffusion.steps), 0)
    pair = len(noisy) - 1
    assert valid[pair] and t[pair] == cfg.diffusion.t_start
    turn = torch.atan2(target[pair, 6], target[pair, 7])
    assert abs(float(turn) - 0.1) < 1e-4, "turn 0.1 rad onto the axis, not 180 degrees onto the front"


def test_pair_index_counts_only_the_boxes_trained_on():
    """The matched index points into the training boxes (those with enough points); a proposal of a sparse box is
    left out, and one in a frame without base boxes is a false proposal."""
    from types import SimpleNamespace

    pairs = FrameSet.__new__(FrameSet)
    pairs.cfg, pairs.names = pairs_cfg(), [(frozenset({"car"}), frozenset())]
    box = np.array([[10.0, 0, 0, 4, 2, 1.5, 0]])
    pairs.proposals = [{"f": (box, ["car"])}]
    two = SimpleNamespace(frame_id="f", gt_names=["car", "car"], gt_boxes=np.r_[box + [30, 0, 0, 0, 0, 0, 0], box])
    assert pairs.proposal_pairs(0, two, np.array([True, True]))[3].tolist() == [1]
    assert pairs.proposal_pairs(0, two, np.array([False, True]))[3].tolist() == [0]
    assert pairs.proposal_pairs(0, two, np.array([True, False]))[3].tolist() == []
    none = SimpleNamespace(frame_id="f", gt_names=["truck"], gt_boxes=box)
    assert pairs.proposal_pairs(0, none, np.array([False]))[3].tolist() == [-1]
