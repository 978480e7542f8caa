"""``hqov3d train-denoiser``: learn to pull noisy boxes onto objects from base-class ground truth only.

Each step takes ``batch_frames`` frames; every base-class box with at least ``min_points`` LiDAR points (at most
``max_boxes_per_frame``) gets ``noisy_copies`` perturbations at random diffusion steps; the network predicts the
residual back to the box (L1) and the IoU its correction will reach (varifocal loss). Novel classes never enter:
:func:`training_targets` keeps base classes only and asserts it.

Training is seeded, shows a progress bar with the loss, writes a checkpoint after every epoch and resumes from the
last one when run again with the same configuration. Every random draw of a frame (its augmentation, which boxes,
their noise, steps and prior jitter) comes from a generator seeded by (seed, epoch, frame index), never from a
stream shared across frames, so neither resuming nor the number of processes changes what a frame sees.

Under ``torchrun`` (``WORLD_SIZE > 1``) it runs as torch DistributedDataParallel (NCCL on CUDA, gloo on CPU).
``batch_frames`` stays the global batch: rank r takes frames r, r + W, ... of each step's batch, and the losses are
normalised by the step's global box count (one all-reduce), so W processes compute the same step as one process
with the same seed, up to float summation order. A final batch with fewer frames than ranks is dropped (logged).
Rank 0 writes checkpoints.
"""
from __future__ import annotations

import dataclasses
import logging
import os
import time
from pathlib import Path

import numpy as np
import torch

from hqov3d.data import DatasetSpec
from hqov3d.data.errors import DataError
from hqov3d.denoiser.boxcodec import apply_tangent, residual_to_tangent, tangent_between, tangent_to_residual
from hqov3d.denoiser.checkpoint import (
    architecture_differences, config_of, fingerprint, load_optimizer_state, read_checkpoint_json, save_checkpoint,
)
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.frames import FrameSet
from hqov3d.denoiser.diffusion import cosine_alpha_bar, noise_level
from hqov3d.denoiser.losses import residual_l1, varifocal
from hqov3d.denoiser.model import AcaDenoiser
from hqov3d.denoiser.points import FramePoints, box_point_features
from hqov3d.geometry.iou import iou_3d_paired

log = logging.getLogger(__name__)


def distributed(device: str) -> tuple[int, int, int]:
    """(rank, world size, local rank) of this process, joining the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0
    import torch.distributed as dist

    if not dist.is_initialized():
        # NCCL only moves CUDA tensors: a CPU run uses gloo even where a GPU exists
        cuda = device.startswith("cuda") and torch.cuda.is_available()
        dist.init_process_group(backend=os.environ.get("HQOV3D_DDP_BACKEND") or ("nccl" if cuda else "gloo"))
    return dist.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0"))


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


def train_denoiser(spec: DatasetSpec | list[DatasetSpec], cfg: DenoiserConfig, out: str | Path, progress: bool = True,
                   restart: bool = False, proposals: list[dict] | None = None) -> dict:
    """Train (or resume) on one dataset or several mixed (:class:`~hqov3d.denoiser.frames.FrameSet`) and return the
    training summary (also in ``out/checkpoint.json``). ``proposals``: per dataset, frame id -> ((P, 7) boxes, P
    names) of base-class proposals, the pairs ``train.proposal_pairs`` trains on (see
    :func:`hqov3d.pipeline.train.run_train_denoiser`, which makes them)."""
    specs = [spec] if isinstance(spec, DatasetSpec) else list(spec)
    from tqdm import tqdm

    out = Path(out)
    tc = cfg.train
    rank, world, local_rank = distributed(tc.device)
    device = torch.device(f"cuda:{local_rank}" if tc.device == "cuda" and world > 1 else tc.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("train.device is cuda but no CUDA device is available")
    torch.manual_seed(tc.seed)
    model = AcaDenoiser(cfg).to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    history: list[dict] = []
    start_epoch = 0
    if (out / "checkpoint.json").is_file() and not restart:
        meta = read_checkpoint_json(out)
        if meta["fingerprint"] != fingerprint(cfg):
            diff = architecture_differences(cfg, config_of(meta)) or ["training settings differ"]
            raise DataError("holds a checkpoint of another configuration (" + "; ".join(diff) +
                            "); use another --out or --restart", out)
        from safetensors.torch import load_file

        model.load_state_dict(load_file(str(out / "model.safetensors")))
        load_optimizer_state(out, optimizer, meta)
        history, start_epoch = meta["history"], meta["epoch"]
        log.info("resuming %s after epoch %d", out, start_epoch)
    elif tc.init_from:  # fine-tuning: another run's weights (same architecture), a fresh optimiser
        init = Path(tc.init_from)
        if not (init / "model.safetensors").is_file():
            raise DataError("train.init_from holds no model.safetensors", init)
        differ = architecture_differences(cfg, config_of(read_checkpoint_json(init)))
        if differ:
            raise DataError("train.init_from has another architecture (" + "; ".join(differ) + ")", init)
        from safetensors.torch import load_file

        model.load_state_dict(load_file(str(init / "model.safetensors")))
        log.info("starting from the weights of %s", init)
    net = model
    if world > 1:
        ids = [local_rank] if device.type == "cuda" else None
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)
    if tc.proposal_pairs > 0 and proposals is None:
        raise ValueError("train.proposal_pairs needs the base-class proposals: run it through "
                         "hqov3d.pipeline.train.run_train_denoiser (the train-denoiser command)")
    frames = FrameSet(specs, cfg, augment=tc.augment, proposals=proposals if tc.proposal_pairs > 0 else None)
    if len(frames) == 0:
        raise DataError("no frames to train on", ", ".join(s.path for s in specs))
    alpha_bar = cosine_alpha_bar(cfg.diffusion.steps)
    order_rng = np.random.default_rng(tc.seed)
    for _ in range(start_epoch):
        order_rng.permutation(len(frames))  # replay the epochs already done, so resuming gives the same order
    if world > 1 and tc.batch_frames < world:
        raise ValueError(f"train.batch_frames ({tc.batch_frames}) is the global batch and must be at least the "
                         f"number of processes ({world})")
    seen: dict[int, list[str]] = {}  # frame index -> its training boxes' classes, as this process saw them
    for epoch in range(start_epoch, tc.epochs):
        frames.epoch = epoch
        steps = rank_steps(order_rng.permutation(len(frames)), tc.batch_frames, rank, world)
        # The loader only prefetches frames (rasterising in ``num_workers`` processes), in order.
        loader = torch.utils.data.DataLoader(frames, batch_size=1, sampler=[i for st in steps for i in st],
                                             collate_fn=list, num_workers=tc.num_workers)
        bar = tqdm(_regroup(loader, steps), total=len(steps), desc=f"epoch {epoch + 1}/{tc.epochs}", unit="step",
                   disable=not progress or rank > 0)
        losses, start = [], time.perf_counter()
        net.train()
        for items in bar:
            seen.update((it[5], it[4]) for it in items)
            loss, parts = _step(net, items, cfg, alpha_bar, epoch, device, world)
            if loss is None:
                continue
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            optimizer.step()
            losses.append(parts)
            bar.set_postfix(loss=f"{parts['loss']:.4f}", l1=f"{parts['l1']:.4f}", vfl=f"{parts['vfl']:.4f}",
                            quality=f"{parts['quality']:.4f}")
        seconds = time.perf_counter() - start
        entry = {"epoch": epoch + 1, "steps": len(losses), "seconds": seconds,
                 "steps_per_second": len(losses) / seconds if seconds > 0 else None,
                 **{k: float(np.mean([p[k] for p in losses])) if losses else None
                    for k in ("loss", "l1", "vfl", "quality")}}
        history.append(entry)
        counts = box_counts(seen, len(frames), sorted({n for base, _ in frames.names for n in base}), world, device)
        if rank == 0:
            save_checkpoint(out, model, optimizer, cfg, {
                "epoch": epoch + 1, "history": history,
                "trained_on": {"dataset": dataclasses.asdict(specs[0]),
                               "datasets": [dataclasses.asdict(s) for s in specs], "frames": len(frames),
                               "box_counts": counts}})
            log.info("epoch %d: loss %.4f (%d steps, %.1f steps/s)", epoch + 1, entry["loss"] or float("nan"),
                     entry["steps"], entry["steps_per_second"] or 0.0)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    return {"out": str(out), "epochs": tc.epochs, "history": history, "frames": len(frames), "world_size": world}


def box_counts(seen: dict[int, list[str]], frames: int, classes: list[str], world: int,
               device: torch.device) -> dict[str, int]:
    """Training boxes per class over the frames any process has seen (each frame counted once)."""
    table = torch.zeros((frames, max(len(classes), 1)), dtype=torch.float64, device=device)
    col = {c: k for k, c in enumerate(classes)}
    for i, names in seen.items():
        for n in names:
            table[i, col[n]] += 1
    if world > 1:
        import torch.distributed as dist

        dist.all_reduce(table, op=dist.ReduceOp.MAX)
    total = table.sum(0)
    return {c: int(total[k]) for c, k in col.items() if total[k] > 0}


def rank_steps(order: np.ndarray, batch: int, rank: int, world: int) -> list[list[int]]:
    """This rank's frames of each step of an epoch: frames r, r + W, ... of every global batch of ``batch`` frames
    of ``order``. A final batch with fewer frames than ranks is dropped so that every rank takes part in every
    step."""
    steps = [order[k:k + batch] for k in range(0, len(order), batch)]
    if world > 1 and steps and len(steps[-1]) < world:
        log.warning("dropping the last %d frames of the epoch: fewer than the %d processes", len(steps[-1]), world)
        steps = steps[:-1]
    return [[int(i) for i in step[rank::world]] for step in steps]


def _regroup(loader, steps: list[list[int]]):
    """The loader's frames (one per item, in order) grouped into ``steps``."""
    items = (chunk[0] for chunk in loader)
    for step in steps:
        yield [next(items) for _ in step]


def _all_sum(values: torch.Tensor, world: int) -> torch.Tensor:
    if world > 1:
        import torch.distributed as dist

        values = values.clone()
        dist.all_reduce(values)
    return values


def _frame_targets(item, cfg: DenoiserConfig, alpha_bar: torch.Tensor, epoch: int):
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


def _step(net, items: list, cfg: DenoiserConfig, alpha_bar: torch.Tensor, epoch: int, device: torch.device,
          world: int = 1):
    """One optimisation step's loss on this rank's FrameSet items (None when the global batch holds no boxes).

    The losses are sums over this rank's boxes divided by the global counts, times ``world`` because DDP averages
    gradients over ranks: the gradient is that of the global batch's mean loss.
    """
    tc = cfg.train
    parts = [_frame_targets(it, cfg, alpha_bar, epoch) for it in items]
    frame_idx = torch.cat([torch.full((len(x[0]),), f, dtype=torch.long) for f, x in enumerate(parts)])
    noisy, t, target, gt, priors, supers, valid = (torch.cat([x[k] for x in parts]) for k in range(7))
    n_local = len(noisy)
    if n_local == 0:
        # no boxes on this rank: it still runs a forward/backward, of weight zero, so that DDP's gradient
        # all-reduce stays in step with the other ranks
        noisy = gt = torch.tensor([[5.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]])
        priors, target = gt[:, 3:6].clone(), torch.zeros((1, 8))
        t, supers, frame_idx = (torch.zeros(1, dtype=torch.long) + k for k in (1, 0, 0))
        valid = torch.ones(1, dtype=torch.bool)
    bev = torch.stack([it[0] for it in items]).to(device)
    m = cfg.model
    points = None
    if m.box_points > 0:
        rngs = [np.random.default_rng((tc.seed, epoch, it[5], 2)) for it in items]
        points = box_point_features([FramePoints(it[7].numpy()) for it in items], frame_idx, noisy.to(device),
                                    m.window_scale, m.window_margin, m.box_points, rngs)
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
