"""``hqov3d train-denoiser``: learn to pull noisy boxes onto objects from base-class ground truth only.

Each step takes ``batch_frames`` frames; every base-class box with at least ``min_points`` LiDAR points (at most
``max_boxes_per_frame``) gets ``noisy_copies`` perturbations at random diffusion steps; the network predicts the
residual back to the box (L1) and the IoU its correction will reach (varifocal loss). Novel classes never enter:
:func:`training_targets` keeps base classes only and refuses a frame where a novel one would slip through.

Training is seeded, shows a progress bar with the loss, writes a checkpoint after every epoch and resumes from the
last one when run again with the same configuration. Every random draw of a frame (its augmentation, which boxes,
their noise, steps and prior jitter) comes from a generator seeded by (seed, epoch, frame index), never from a
stream shared across frames, so neither resuming nor the number of processes changes what a frame sees.

Under ``torchrun`` (``WORLD_SIZE > 1``) it runs as torch DistributedDataParallel (NCCL on CUDA, gloo on CPU).
``batch_frames`` stays the global batch: rank r takes frames r, r + W, ... of each step's batch (:func:`rank_steps`:
every frame once, no frame dropped, the steps of one process), and the losses are normalised by the step's global
box count (one all-reduce), so W processes compute the same step as one process with the same seed, up to float
summation order. A rank left without frames in a step (fewer frames than ranks) runs a step of weight zero.
Rank 0 writes checkpoints.
"""
from __future__ import annotations

import dataclasses
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hqov3d.data import DatasetSpec
from hqov3d.denoiser.checkpoint import (
    architecture_differences,
    config_of,
    load_optimizer_state,
    read_checkpoint_json,
    save_checkpoint,
)
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.diffusion import cosine_alpha_bar
from hqov3d.denoiser.frames import FrameSet
from hqov3d.denoiser.model import AcaDenoiser
from hqov3d.denoiser.train_step import train_step
from hqov3d.denoiser.training_data import check_resumable, data_fingerprint, data_state, unique_specs
from hqov3d.errors import DataError

log = logging.getLogger(__name__)


@dataclass
class TrainingSummary:
    """What ``train-denoiser`` did: the checkpoint folder, its epochs, the epoch log (``checkpoint.json``'s
    ``history``: per epoch its loss, steps and steps per second), the frames trained on and the processes."""

    out: str
    epochs: int
    history: list[dict]
    frames: int
    world_size: int = 1

    @property
    def last_loss(self) -> float | None:
        return self.history[-1].get("loss") if self.history else None

    @property
    def steps_per_second(self) -> float | None:
        """Of the last epoch."""
        return self.history[-1].get("steps_per_second") if self.history else None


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


def train_denoiser(spec: DatasetSpec | list[DatasetSpec], cfg: DenoiserConfig, out: str | Path, progress: bool = True,
                   restart: bool = False, proposals: list[dict] | None = None,
                   state: list[dict] | None = None) -> TrainingSummary:
    """Train (or resume) on one dataset or several mixed (:class:`~hqov3d.denoiser.frames.FrameSet`; a dataset
    given twice counts once) and return the training summary (also in ``out/checkpoint.json``). ``proposals``: per
    dataset, frame id -> ((P, 7) boxes, P names) of base-class proposals, the pairs ``train.proposal_pairs`` trains
    on (see :func:`hqov3d.pipeline.train.run_train_denoiser`, which makes them). ``state``: the datasets'
    :func:`~hqov3d.denoiser.training_data.data_state` where the caller has it. Resuming needs the configuration, the
    data and its state of the checkpoint (:func:`~hqov3d.denoiser.training_data.check_resumable`)."""
    specs, kept = unique_specs([spec] if isinstance(spec, DatasetSpec) else list(spec))
    if proposals is not None:
        proposals = [proposals[k] for k in kept]
    if state is not None:
        state = [state[k] for k in kept]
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
    data_fp = data_fingerprint(specs)
    state = state if state is not None else data_state(specs)
    if (out / "checkpoint.json").is_file() and not restart:
        meta = read_checkpoint_json(out)
        check_resumable(meta, cfg, data_fp, state, out)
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
            loss, parts = train_step(net, items, cfg, alpha_bar, epoch, device, world)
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
        if not counts:  # nothing was learnt: a checkpoint now would be an untrained network that refine trusts
            raise DataError(f"no box of the base classes {list(cfg.base_classes)} with at least "
                            f"{tc.min_points} LiDAR points to train on; nothing was written",
                            ", ".join(s.path for s in specs))
        if rank == 0:
            save_checkpoint(out, model, optimizer, cfg, {
                "epoch": epoch + 1, "history": history,
                "trained_on": {"dataset": dataclasses.asdict(specs[0]),
                               "datasets": [dataclasses.asdict(s) for s in specs], "frames": len(frames),
                               "box_counts": counts, "data_fingerprint": data_fp, "data_state": state}})
            log.info("epoch %d: loss %.4f (%d steps, %.1f steps/s)", epoch + 1, entry["loss"] or float("nan"),
                     entry["steps"], entry["steps_per_second"] or 0.0)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    return TrainingSummary(str(out), tc.epochs, history, len(frames), world)


def box_counts(seen: dict[int, list[str]], frames: int, classes: list[str], world: int,
               device: torch.device) -> dict[str, int]:
    """Training boxes per class over the frames any process has seen (each frame counted once)."""
    col = {c: k for k, c in enumerate(classes)}
    rows = np.array([i for i, names in seen.items() for _ in names], dtype=np.int64)
    cols = np.array([col[n] for names in seen.values() for n in names], dtype=np.int64)
    counts = np.zeros((frames, max(len(classes), 1)))
    np.add.at(counts, (rows, cols), 1.0)  # on the CPU: one transfer, not a kernel launch per box
    table = torch.as_tensor(counts, device=device)
    if world > 1:
        import torch.distributed as dist

        dist.all_reduce(table, op=dist.ReduceOp.MAX)
    total = table.sum(0)
    return {c: int(total[k]) for c, k in col.items() if total[k] > 0}


def rank_steps(order: np.ndarray, batch: int, rank: int, world: int) -> list[list[int]]:
    """This rank's frames of each step of an epoch: frames r, r + W, ... of every global batch of ``batch`` frames
    of ``order`` (the last batch may be shorter). Over the ranks every frame of ``order`` is taken exactly once and
    every rank has the same number of steps as one process; a rank may get no frame in a step (a batch, such as
    the short last one, with fewer frames than ranks) and then takes part with a step of weight zero."""
    steps = [order[k:k + batch] for k in range(0, len(order), batch)]
    return [[int(i) for i in step[rank::world]] for step in steps]


def _regroup(loader, steps: list[list[int]]):
    """The loader's frames (one per item, in order) grouped into ``steps``."""
    items = (chunk[0] for chunk in loader)
    for step in steps:
        yield [next(items) for _ in step]
