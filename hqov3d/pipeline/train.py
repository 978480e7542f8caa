"""``hqov3d train-denoiser``: the base-class proposals it learns IMCV's errors from, then the denoiser's training.

With ``train.proposal_pairs > 0`` every training dataset first goes through ``propose`` for its own base classes
(IMCV, GT2D boxes of the base-class annotations, the default propose settings): the proposals it writes into
``OUT/proposals/<k>/`` (k: the dataset's place on the command line; resumable like any propose run) are paired with
the base boxes they were made for (:class:`hqov3d.denoiser.frames.FrameSet`). Only base-class annotations are read;
frames without a camera image give no proposals and train on Gaussian noise alone. Under ``torchrun`` rank 0
proposes and the other processes read its records.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.frames import dataset_splits
from hqov3d.denoiser.train import TrainingSummary, distributed, train_denoiser
from hqov3d.pipeline.propose import ProposeConfig, run_propose

log = logging.getLogger(__name__)


def base_proposals(spec: DatasetSpec, base_names: frozenset[str], out: Path, progress: bool = True
                   ) -> dict[str, tuple[np.ndarray, list[str]]]:
    """IMCV proposals (GT2D) of a dataset's base classes (native names ``base_names``): frame id -> ((P, 7) boxes,
    P native names). Writes a propose run into ``out`` (none for a dataset without images)."""
    if not base_names:
        return {}
    if not spec.open().camera_names():
        log.info("%s has no camera images: its frames train on Gaussian noise around the boxes alone", spec.path)
        return {}
    summary = run_propose(spec, ProposeConfig(classes=tuple(sorted(base_names))), out, progress=progress)
    if summary.failed:
        log.info("%s: %d frames give no proposals to train on (e.g. %s)", spec.path, len(summary.failed),
                 next(iter(summary.failed.items())))
    return read_proposals(out)


def read_proposals(out: Path) -> dict[str, tuple[np.ndarray, list[str]]]:
    """The proposals of a propose run in ``out``: frame id -> ((P, 7) boxes, P names); {} where there is none."""
    return {fid: (rec.boxes, list(rec.names)) for fid, rec in read_records(out).items()}


def run_train_denoiser(specs: list[DatasetSpec], cfg: DenoiserConfig, out: str | Path, progress: bool = True,
                       restart: bool = False) -> TrainingSummary:
    """Train the denoiser on ``specs`` (:func:`hqov3d.denoiser.train.train_denoiser`), with base-class proposal
    pairs where ``train.proposal_pairs`` asks for them."""
    out = Path(out)
    proposals = None
    if cfg.train.proposal_pairs > 0:
        splits = dataset_splits([s.open() for s in specs], cfg)
        rank, world, _ = distributed(cfg.train.device)
        folders = [out / "proposals" / str(k) for k in range(len(specs))]
        if rank == 0:  # under torchrun one process proposes, the others read its records
            proposals = [base_proposals(spec, base, folder, progress)
                         for spec, (base, _, _), folder in zip(specs, splits, folders)]
        if world > 1:
            import torch.distributed as dist

            dist.barrier()
            if rank > 0:
                proposals = [read_proposals(folder) for folder in folders]
        log.info("proposal pairs: %d base-class proposals over %d datasets",
                 sum(len(b) for p in proposals for b, _ in p.values()), len(specs))
    return train_denoiser(specs, cfg, out, progress=progress, restart=restart, proposals=proposals)
