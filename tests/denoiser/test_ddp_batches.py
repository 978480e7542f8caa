"""Distributed training of the denoiser with any global batch: frames shared out exactly once, ranks without
frames, and weights that match one process."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import hqov3d.denoiser.train_step as train_step_module
from hqov3d.denoiser.diffusion import cosine_alpha_bar
from hqov3d.denoiser.model import AcaDenoiser
from hqov3d.denoiser.train import rank_steps
from hqov3d.denoiser.train_step import train_step
from tests.support.denoiser import small_denoiser_config, small_denoiser_toml
from tests.support.torchrun import train_with_ddp_and_alone


@pytest.mark.parametrize(("world", "batch"),  # train_denoiser refuses a global batch smaller than the process count
                         [(w, b) for w in (1, 2, 3) for b in (1, 2, 3, 4) if b >= w])
def test_rank_steps_take_every_frame_exactly_once(world, batch):
    for n in range(1, 8):
        order = np.random.default_rng(n).permutation(n)
        shards = [rank_steps(order, batch, r, world) for r in range(world)]
        one = rank_steps(order, batch, 0, 1)
        assert len(one) == -(-n // batch)  # the steps of one process, the short last batch included
        assert all(len(s) == len(one) for s in shards)  # every rank takes part in every step
        for k, step in enumerate(one):
            together = [i for s in shards for i in s[k]]
            assert sorted(together) == sorted(step)  # each step: the same frames as one process, each once
        assert sorted(i for s in shards for st in s for i in st) == list(range(n))


def test_a_rank_without_frames_steps_with_weight_zero(monkeypatch):
    """A step with fewer frames than ranks leaves a rank without frames: it still runs forward and backward (DDP
    needs every parameter's gradient from every rank), contributing zero."""
    cfg = small_denoiser_config(box_points=8)
    torch.manual_seed(0)
    model = AcaDenoiser(cfg)
    # the other rank's boxes, as the all-reduce would add them
    monkeypatch.setattr(train_step_module, "_all_sum", lambda values, world: values + 3.0)
    loss, parts = train_step(model, [], cfg, cosine_alpha_bar(cfg.diffusion.steps), 0, torch.device("cpu"), 2)
    loss.backward()
    assert float(loss.detach()) == 0.0 and set(parts) == {"loss", "l1", "vfl", "quality"}
    for name, p in model.named_parameters():
        assert p.grad is not None and not p.grad.any(), name


@pytest.fixture(scope="module")
def odd_world(tmp_path_factory):
    """A synthetic world whose train split holds 7 frames (one scene of 7 keyframes; the other scene is val)."""
    from hqov3d.pipeline.synth import SynthConfig, generate_world

    out = tmp_path_factory.mktemp("odd_world")
    generate_world(out, SynthConfig(scenes=2, samples_per_scene=7, sweeps_per_sample=2, seed=7), progress=False)
    return out


def _step_gradients(frames, cfg, net, params, steps: list[list[int]], world: int) -> list[tuple]:
    """(gradient, logged losses) of each of ``steps`` at the initial weights (no optimiser step)."""
    alpha_bar, out = cosine_alpha_bar(cfg.diffusion.steps), []
    for step in steps:
        for p in params:
            p.grad = None
        loss, parts = train_step(net, [frames[i] for i in step], cfg, alpha_bar, 0, torch.device("cpu"), world)
        loss.backward()
        out.append((torch.cat([p.grad.flatten() for p in params]).clone(), parts))
    return out


def _setup(world_dir: str):
    from hqov3d.data import DatasetSpec
    from hqov3d.denoiser.frames import FrameSet

    cfg = small_denoiser_config(batch_frames=3, box_points=8)
    frames = FrameSet(DatasetSpec(world_dir, split="synth_train"), cfg, augment=cfg.train.augment)
    torch.manual_seed(cfg.train.seed)
    return cfg, frames, AcaDenoiser(cfg), np.random.default_rng(cfg.train.seed).permutation(len(frames))


def _ddp_worker(rank: int, world: int, init: str, world_dir: str, out: str) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init}", rank=rank, world_size=world)
    cfg, frames, model, order = _setup(world_dir)
    net = torch.nn.parallel.DistributedDataParallel(model)
    grads = _step_gradients(frames, cfg, net, list(model.parameters()), rank_steps(order, 3, rank, world), world)
    if rank == 0:
        torch.save(grads, out)
    dist.destroy_process_group()


@pytest.mark.slow
def test_ddp_gradients_equal_one_process_gradients(odd_world, tmp_path):
    """Each all-reduced gradient of 2 gloo ranks (7 frames, batch 3: 2 + 1, 2 + 1 and 1 + 0 frames) is the one
    process gradient of that step, to float32 round-off: 2e-4 of its norm (summing the same terms in another order,
    e.g. the frames of a batch reversed in one process, already moves it by 2-3e-5)."""
    import torch.multiprocessing as mp

    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "init"), str(odd_world), str(tmp_path / "g.pt")), nprocs=2)
    ddp = torch.load(tmp_path / "g.pt")
    cfg, frames, model, order = _setup(str(odd_world))
    one = _step_gradients(frames, cfg, model, list(model.parameters()), rank_steps(order, 3, 0, 1), 1)
    assert len(ddp) == len(one) == 3
    for (g_ddp, p_ddp), (g_one, p_one) in zip(ddp, one):
        assert float((g_ddp - g_one).norm() / g_one.norm()) < 2e-4
        for key in p_one:
            assert p_ddp[key] == pytest.approx(p_one[key], rel=1e-5), key


@pytest.mark.slow
def test_torchrun_batch_of_three_matches_one_process(odd_world, tmp_path):
    """2 gloo processes under torchrun, a global batch of 3 frames and 7 frames: nothing dropped, the steps, losses,
    box counts and weights of one process.

    Weight tolerance: the gradients agree to round-off (test above), but Adam's first update is lr * sign(g) per
    element, so an element whose gradient is within round-off of zero may step the other way, and the difference
    spreads. One process disagrees with itself that much: the frames of each batch reversed, the 4-frame synthetic
    split trains to weights up to 1.1e-3 apart (0.9% of the weights' change from their initial values). So the
    weights are compared as their change from the initial weights: within 3% of one process' change (a dropped or
    misweighted frame: 34-46%)."""
    metas = train_with_ddp_and_alone(odd_world, small_denoiser_toml(box_points=8), tmp_path,
                                     "--set", "train.batch_frames=3")
    assert metas[1]["trained_on"]["frames"] == 7 and len(metas[1]["history"]) == 2  # the small denoiser's 2 epochs
    for a, b in zip(metas[0]["history"], metas[1]["history"], strict=True):
        assert a["steps"] == b["steps"] == 3  # 7 frames, 3 per global step
        for key in ("loss", "l1", "vfl", "quality"):
            assert a[key] == pytest.approx(b[key], rel=1e-4), (key, a, b)
    assert metas[0]["trained_on"]["box_counts"] == metas[1]["trained_on"]["box_counts"]
    w_ddp, w_one = (load_file(str(tmp_path / d / "model.safetensors")) for d in ("ddp", "one"))
    small = small_denoiser_config(box_points=8)
    torch.manual_seed(small.train.seed)
    init = AcaDenoiser(small).state_dict()
    assert w_ddp.keys() == w_one.keys() == init.keys()
    apart = sum(float((w_ddp[k] - w_one[k]).pow(2).sum()) for k in w_one) ** 0.5
    change = sum(float((w_one[k] - init[k]).pow(2).sum()) for k in w_one) ** 0.5
    assert apart < 0.03 * change, (apart, change)
