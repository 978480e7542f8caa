"""One optimisation step of ``hqov3d train-denoiser``: each frame's noisy training pairs, drawn from a generator of
its own (seed, epoch, frame index), and the step's losses normalised by the global box count."""
from __future__ import annotations

import numpy as np
import torch

from hqov3d.denoiser.boxcodec import apply_tangent, residual_to_tangent, tangent_between, tangent_to_residual
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.diffusion import noise_level
from hqov3d.denoiser.losses import residual_l1, varifocal
from hqov3d.denoiser.points import FramePoints, box_point_features
from hqov3d.geometry.iou import iou_3d_paired


def frame_generator(seed: int, epoch: int, index: int) -> torch.Generator:
    """The generator of one frame's draws in one epoch: independent of batching, rank and resumption."""
    state = np.random.SeedSequence([seed, epoch, index]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def noisy_batch(boxes: torch.Tensor, priors: torch.Tensor, cfg: DenoiserConfig, alpha_bar: torch.Tensor,
                generator: torch.Generator, t_max: int | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Perturb (B, 7) boxes at random steps in [1, t_max]: returns noisy boxes, steps (B,) and target residuals
    (B, 8)."""
    t_max = cfg.diffusion.steps if t_max is None else t_max
    t = torch.randint(1, t_max + 1, (len(boxes),), generator=generator)
    eps = torch.randn((len(boxes), 7), generator=generator)
    scale = torch.tensor(cfg.diffusion.noise_scale, dtype=torch.float32)
    noisy = apply_tangent(boxes, eps * scale * noise_level(alpha_bar, t)[:, None], priors)
    target = tangent_to_residual(tangent_between(noisy, boxes, priors))
    return noisy, t, target


def _all_sum(values: torch.Tensor, world: int) -> torch.Tensor:
    if world > 1:
        import torch.distributed as dist

        values = values.clone()
        dist.all_reduce(values)
    return values


def frame_targets(item, cfg: DenoiserConfig, alpha_bar: torch.Tensor, epoch: int):
    """One frame's training pairs: inputs, steps, target residuals, GT (for the IoU target), priors, super
    categories and which pairs have a box to reach (false proposals only teach the IoU head)."""
    tc = cfg.train
    _, b_all, p, s, _, index, (pb, pp, ps, match), _ = item
    gen = frame_generator(tc.seed, epoch, index)
    b = b_all
    if len(b) > tc.max_boxes_per_frame:
        pick = torch.randperm(len(b), generator=gen)[: tc.max_boxes_per_frame]
        b, p, s = b[pick], p[pick], s[pick]
    b, p, s = b.repeat(tc.noisy_copies, 1), p.repeat(tc.noisy_copies, 1), s.repeat(tc.noisy_copies)
    if tc.prior_jitter > 0:
        p = p * torch.exp(torch.randn(p.shape, generator=gen) * tc.prior_jitter)
    noisy, t, target = noisy_batch(b, p, cfg, alpha_bar, gen, tc.t_max)
    valid = torch.ones(len(b), dtype=torch.bool)
    if tc.proposal_pairs > 0 and len(pb):
        k, t_start = tc.proposal_pairs, cfg.diffusion.t_start
        pb, pp, ps, match = pb.repeat(k, 1), pp.repeat(k, 1), ps.repeat(k), match.repeat(k)
        if tc.prior_jitter > 0:
            pp = pp * torch.exp(torch.randn(pp.shape, generator=gen) * tc.prior_jitter)
        jitter_t = torch.randint(1, t_start + 1, (len(pb),), generator=gen)
        eps = torch.randn((len(pb), 7), generator=gen) * torch.tensor(cfg.diffusion.noise_scale)
        eps[: len(pb) // k] = 0.0  # the first copy is the proposal itself
        start = apply_tangent(pb, eps * noise_level(alpha_bar, jitter_t)[:, None], pp)
        has = match >= 0
        goal = torch.where(has[:, None], b_all[match.clamp(min=0)] if len(b_all) else start, start).clone()
        # a heading the returns cannot tell from its reverse: reach the box's axis, not its front (taught to
        # flip, the network flips boxes it is unsure of, and ground truth refined lost 0.3-0.8 rad on average)
        turn = torch.atan2(torch.sin(goal[:, 6] - start[:, 6]), torch.cos(goal[:, 6] - start[:, 6]))
        goal[turn.abs() > torch.pi / 2, 6] += torch.pi  # tangent_between wraps the yaw change
        target_p = tangent_to_residual(tangent_between(start, goal, pp))
        noisy, t = torch.cat([noisy, start]), torch.cat([t, torch.full((len(pb),), t_start, dtype=torch.long)])
        target, b, p, s = torch.cat([target, target_p]), torch.cat([b, goal]), torch.cat([p, pp]), torch.cat([s, ps])
        valid = torch.cat([valid, has])
    return noisy, t, target, b, p, s, valid


def train_step(net, items: list, cfg: DenoiserConfig, alpha_bar: torch.Tensor, epoch: int, device: torch.device,
          world: int = 1):
    """One optimisation step's loss on this rank's FrameSet items (None when the global batch holds no boxes).

    The losses are sums over this rank's boxes divided by the global counts, times ``world`` because DDP averages
    gradients over ranks: the gradient is that of the global batch's mean loss.
    """
    tc, m = cfg.train, cfg.model
    parts = [frame_targets(it, cfg, alpha_bar, epoch) for it in items]
    frame_idx = torch.cat([torch.full((len(x[0]),), f, dtype=torch.long) for f, x in enumerate(parts)]
                          or [torch.zeros(0, dtype=torch.long)])
    noisy, t, target, gt, priors, supers, valid = (torch.cat([x[k] for x in parts]) if parts else None
                                                   for k in range(7))
    n_local = len(frame_idx)
    if n_local == 0:
        # no boxes (or no frames) on this rank: it still runs a forward/backward, of weight zero, so that DDP's
        # gradient all-reduce stays in step with the other ranks
        noisy = gt = torch.tensor([[5.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]])
        priors, target = gt[:, 3:6].clone(), torch.zeros((1, 8))
        t, supers, frame_idx = (torch.zeros(1, dtype=torch.long) + k for k in (1, 0, 0))
        valid = torch.ones(1, dtype=torch.bool)
    if items:
        bev = torch.stack([it[0] for it in items]).to(device)
    else:  # an empty frame for the weight-zero step
        bev = torch.zeros((1, cfg.bev.channels, cfg.bev.size, cfg.bev.size), device=device)
    points = None
    if m.box_points > 0:
        clouds = [FramePoints(it[7].numpy()) for it in items] or [FramePoints(np.zeros((0, 3)))]
        rngs = [np.random.default_rng((tc.seed, epoch, it[5], 2)) for it in items] or [np.random.default_rng(0)]
        points = box_point_features(clouds, frame_idx, noisy.to(device), m.window_scale, m.window_margin,
                                    m.box_points, rngs)
    # the whole forward, backbone included, goes through ``net`` so DDP synchronises every gradient
    pred, iou_logit, quality_logit = net(bev, frame_idx.to(device), noisy.to(device), priors.to(device),
                                         t.to(device), supers.to(device), points=points)
    refined = apply_tangent(noisy.to(device), residual_to_tangent(pred.detach()), priors.to(device))
    iou = torch.from_numpy(iou_3d_paired(refined.cpu().double().numpy(), gt.double().numpy())).float()
    quality = torch.from_numpy(iou_3d_paired(noisy.double().numpy(), gt.double().numpy())).float()
    iou = torch.where(valid, iou, torch.zeros_like(iou)).to(device)  # a false proposal has nothing to reach
    quality = torch.where(valid, quality, torch.zeros_like(quality)).to(device)
    valid = valid.to(device)
    weight = 1.0 if n_local else 0.0
    counts = _all_sum(torch.tensor([float(valid.sum()) * weight, float((iou > 0).sum()) * weight,
                                    float(n_local) * weight, float((quality > 0).sum()) * weight],
                                   dtype=torch.float64, device=device), world)
    if counts[2] == 0:
        return None, None
    l1 = residual_l1(pred[valid], target.to(device)[valid], reduction="sum") * weight / (8 * counts[0].clamp(min=1.0)) \
        * world
    vfl = varifocal(iou_logit, iou, reduction="sum") * weight / counts[1].clamp(min=1.0) * world
    vfl_quality = varifocal(quality_logit, quality, reduction="sum") * weight / counts[3].clamp(min=1.0) * world
    loss = l1 + tc.iou_loss_weight * (vfl + vfl_quality)
    logged = _all_sum(torch.stack([l1.detach(), vfl.detach(), vfl_quality.detach()]).double(), world) / world
    return loss, {"loss": float(logged[0] + tc.iou_loss_weight * (logged[1] + logged[2])), "l1": float(logged[0]),
                  "vfl": float(logged[1]), "quality": float(logged[2])}
