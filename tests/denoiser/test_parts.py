"""Denoiser building blocks: box codec, BEV raster, schedule, losses, config."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings

from hqov3d.denoiser.bev import bev_input
from hqov3d.denoiser.boxcodec import apply_tangent, residual_to_tangent, tangent_between, tangent_to_residual
from hqov3d.denoiser.config import BevConfig, DenoiserConfig, ModelConfig
from hqov3d.denoiser.diffusion import cosine_alpha_bar, ddim_timesteps, noise_level
from hqov3d.denoiser.losses import varifocal
from tests.support.strategies import boxes


@settings(max_examples=60, deadline=None)
@given(boxes(), boxes())
def test_tangent_round_trip(a, b):
    n = min(len(a), len(b))
    a, b = torch.tensor(a[:n], dtype=torch.float64), torch.tensor(b[:n], dtype=torch.float64)
    priors = torch.tensor([[4.6, 1.9, 1.7]], dtype=torch.float64).expand(n, 3)
    t = tangent_between(a, b, priors)
    back = apply_tangent(a, t, priors)
    np.testing.assert_allclose(back[:, :6].numpy(), b[:, :6].numpy(), atol=1e-9)
    np.testing.assert_allclose(np.cos(back[:, 6] - b[:, 6]), 1.0, atol=1e-9)
    np.testing.assert_allclose(residual_to_tangent(tangent_to_residual(t)).numpy(), t.numpy(), atol=1e-9)


def test_bottom_moves_not_the_centre():
    box = torch.tensor([[10.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]])
    taller = apply_tangent(box, torch.tensor([[0, 0, 0, 0, 0, np.log(1.5), 0.0]]), torch.ones(1, 3))
    assert float(taller[0, 2] - taller[0, 5] / 2) == pytest.approx(0.0)  # still standing on z = 0
    lifted = apply_tangent(box, torch.tensor([[0, 0, 0.3, 0, 0, 0, 0.0]]), torch.full((1, 3), 5.0))
    assert float(lifted[0, 2]) == pytest.approx(1.3)  # the bottom moves in metres, whatever the prior


def test_bev_raster_and_sampling_agree():
    cfg = BevConfig(extent=10.0, cell=0.5)
    pts = np.array([[3.1, -2.2, 0.0], [3.2, -2.1, 1.5], [-9.9, 9.9, -1.0], [50.0, 0.0, 0.0]])
    bev = bev_input(pts, np.array([100.0, 200.0, 0.0, 0.0]), cfg)
    assert bev.shape == (cfg.channels, 40, 40)
    row, col = int((-2.2 + 10) / 0.5), int((3.1 + 10) / 0.5)
    assert bev[cfg.z_bins, row, col] == pytest.approx(np.log1p(2))
    assert bev[cfg.z_bins + 1, row, col] == pytest.approx(150.0 / 255.0)
    assert bev[: cfg.z_bins, row, col].sum() == 2  # two height slices occupied
    grid = torch.tensor([[[[3.15 / 10.0, -2.15 / 10.0]]]], dtype=torch.float32)
    sampled = torch.nn.functional.grid_sample(torch.from_numpy(bev)[None], grid, align_corners=False)
    assert float(sampled[0, cfg.z_bins, 0, 0]) > 0.5  # grid_sample reads the cell the point was drawn in
    assert bev[cfg.z_bins].sum() == pytest.approx(np.log1p(1) + np.log1p(2))  # the point at x = 50 m is outside


def test_batched_sampling_is_the_per_frame_sampling():
    """One grid_sample over all frames gives the samples and the map gradients of a call per frame, bit for bit,
    whatever the frames' order, with a frame without boxes and positions off the map."""
    from hqov3d.denoiser.model import AcaDenoiser

    cfg = DenoiserConfig(bev=BevConfig(extent=20.0, cell=0.5), model=ModelConfig(channels=8, d_model=16))
    model = AcaDenoiser(cfg)
    gen = torch.Generator().manual_seed(0)
    maps = torch.randn((3, 5, 40, 40), generator=gen, requires_grad=True)
    frame = torch.tensor([2, 0, 2, 0, 0, 2, 2])  # frame 1 has no boxes
    xy = torch.rand((len(frame), 9, 2), generator=gen) * 50 - 25  # some beyond the 20 m extent
    upstream = torch.randn((len(frame), 9, 5), generator=gen)
    out = model._sample(maps, frame, xy)
    (grad,) = torch.autograd.grad((out * upstream).sum(), maps)
    want = torch.zeros_like(out)
    want_grad = torch.zeros_like(maps)
    for f in range(3):
        sel = frame == f
        if sel.any():
            one = maps.detach()[f:f + 1].clone().requires_grad_(True)
            got = torch.nn.functional.grid_sample(one, (xy[sel] / 20.0)[None], align_corners=False)[0]
            want[sel] = got.permute(1, 2, 0).detach()
            (want_grad[f:f + 1],) = torch.autograd.grad((got.permute(1, 2, 0) * upstream[sel]).sum(), one)
    assert torch.equal(out, want) and torch.equal(grad, want_grad)
    single = model._sample(maps[:1], torch.zeros(4, dtype=torch.long), xy[:4])  # one frame: refine's case
    direct = torch.nn.functional.grid_sample(maps[:1], (xy[:4] / 20.0)[None], align_corners=False)
    assert torch.equal(single, direct[0].permute(1, 2, 0))
    assert model._sample(maps, frame[:0], xy[:0]).shape == (0, 9, 5)


def test_schedule_and_ddim_steps():
    ab = cosine_alpha_bar(1000)
    assert ab[0] == 1.0 and torch.all(ab[1:] < ab[:-1]) and float(ab[-1]) < 1e-3
    assert 0 < float(noise_level(ab, torch.tensor([150]))) < float(noise_level(ab, torch.tensor([600])))
    assert ddim_timesteps(150, 2) == [150, 75, 0] and ddim_timesteps(300, 1) == [300, 0]
    with pytest.raises(ValueError):
        ddim_timesteps(0, 2)


def test_varifocal_prefers_the_right_iou():
    target = torch.tensor([0.8, 0.0])
    good = varifocal(torch.tensor([1.386, -4.0]), target)  # sigmoid(1.386) = 0.8
    bad = varifocal(torch.tensor([-2.0, 3.0]), target)
    assert float(good) < float(bad)


def test_config_checks_and_super_categories():
    with pytest.raises(ValueError, match="both base and novel"):
        DenoiserConfig(base_classes=("car", "truck"))
    cfg = DenoiserConfig(priors={"van": (5.0, 2.0, 2.1)})
    assert cfg.super_category("truck") == 0 and cfg.super_category("traffic_cone") == 4
    assert cfg.super_category("van") == 0  # nearest size prior: car
    assert cfg.super_category("Pedestrian") == 4  # KITTI name via its nuScenes name
    # a class nobody annotated has no prior: the size its run measured picks the nearest class
    assert cfg.super_category("trash can", (0.6, 0.6, 1.0)) == cfg.super_category("traffic_cone")
    assert cfg.super_category("bicycle rack", (2.0, 0.6, 0.9)) == cfg.super_category("bicycle")


def test_step_with_frames_without_boxes():
    """A batch without boxes is skipped; a frame without boxes beside one with boxes adds nothing."""
    from hqov3d.denoiser.model import AcaDenoiser
    from hqov3d.denoiser.train_step import train_step

    cfg = DenoiserConfig(bev=BevConfig(extent=20.0, cell=0.5), model=ModelConfig(channels=8, d_model=16))
    model = AcaDenoiser(cfg)
    xyz = np.random.default_rng(0).uniform(-15, 15, (500, 3))
    bev = torch.from_numpy(bev_input(xyz, None, cfg.bev))
    no_pairs = (torch.zeros((0, 7)), torch.zeros((0, 3)), torch.zeros(0, dtype=torch.long),
                torch.zeros(0, dtype=torch.long))
    points = torch.from_numpy(xyz).float()
    empty = (bev, torch.zeros((0, 7)), torch.zeros((0, 3)), torch.zeros(0, dtype=torch.long), [], 0, no_pairs, points)
    car = torch.tensor([[5.0, 1.0, -1.0, 4.6, 1.9, 1.7, 0.3]])
    full = (bev, car, car[:, 3:6].clone(), torch.zeros(1, dtype=torch.long), ["car"], 1, no_pairs, points)
    alpha_bar = cosine_alpha_bar(cfg.diffusion.steps)
    assert train_step(model, [empty, empty], cfg, alpha_bar, 0, torch.device("cpu")) == (None, None)
    loss, parts = train_step(model, [empty, full], cfg, alpha_bar, 0, torch.device("cpu"))
    alone, parts_alone = train_step(model, [full], cfg, alpha_bar, 0, torch.device("cpu"))
    assert torch.isfinite(loss) and parts["l1"] == pytest.approx(parts_alone["l1"], rel=1e-5)
    loss.backward()


def test_rank_intensity_means_the_same_on_any_sensor_scale():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-20, 20, (5000, 3))
    reflect = rng.uniform(0, 1, 5000) ** 2  # a KITTI-like 0-1 reflectance
    rank = BevConfig(extent=25.0, cell=0.5, intensity="rank")
    a = bev_input(pts, reflect, rank)
    b = bev_input(pts, 255 * reflect, rank)  # the same returns on a 0-255 sensor
    c = bev_input(pts, np.sqrt(reflect), rank)  # another monotone calibration
    ch = rank.z_bins + 1
    np.testing.assert_allclose(a[ch], b[ch], atol=1e-6)
    np.testing.assert_allclose(a[ch], c[ch], atol=1e-6)
    assert 0.4 < a[ch][a[rank.z_bins] > 0].mean() < 0.6
    assert not bev_input(pts, reflect, BevConfig(extent=25.0, cell=0.5, intensity="none"))[ch].any()
    with pytest.raises(ValueError, match="intensity must be one of"):
        BevConfig(intensity="loud")


def test_thinning_augmentations():
    from hqov3d.denoiser.config import TrainConfig
    from hqov3d.denoiser.frames import thin_points

    rng = np.random.default_rng(1)
    xyz = np.c_[rng.uniform(0, 80, 20000), np.zeros(20000), np.zeros(20000)]
    ring = rng.integers(0, 32, 20000).astype(np.float32)
    assert thin_points(xyz, ring, TrainConfig(), rng).all()  # off by default
    keep = thin_points(xyz, ring, TrainConfig(range_thinning=1.0), np.random.default_rng(2))
    near, far = xyz[:, 0] < 20, xyz[:, 0] > 60
    assert keep[near].mean() > keep[far].mean() + 0.3
    keep = thin_points(xyz, ring, TrainConfig(beam_dropout=0.5), np.random.default_rng(3))
    gone = set(np.unique(ring[~keep]).tolist())
    assert gone and not gone & set(np.unique(ring[keep]).tolist())  # whole beams go, no beam goes in part
    keep = thin_points(xyz, None, TrainConfig(point_dropout=0.25), np.random.default_rng(4))
    assert 0.72 < keep.mean() < 0.78


def test_box_counts_count_each_frame_once():
    from hqov3d.denoiser.train import box_counts

    seen = {0: ["Car", "Car", "Pedestrian"], 3: ["Car"], 1: []}
    counts = box_counts(seen, 5, ["Car", "Cyclist", "Pedestrian"], 1, torch.device("cpu"))
    assert counts == {"Car": 3, "Pedestrian": 1}
    seen[0] = ["Car", "Car", "Pedestrian"]  # seen again in a later epoch: the same frame, counted once
    assert box_counts(seen, 5, ["Car", "Cyclist", "Pedestrian"], 1, torch.device("cpu")) == counts
