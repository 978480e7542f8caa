"""``hqov3d train-denoiser``: the base-class proposals it learns IMCV's errors from, then the denoiser's training.

With ``train.proposal_pairs > 0`` every training dataset first goes through ``propose`` for its own base classes
(IMCV, GT2D boxes of the base-class annotations, the default propose settings): the proposals it writes into
``OUT/proposals/<k>/`` (k: the dataset's place on the command line; resumable like any propose run) are paired with
the base boxes they were made for (:class:`hqov3d.denoiser.frames.FrameSet`). Only base-class annotations are read;
frames without a camera image give no proposals and train on Gaussian noise alone. Under ``torchrun`` rank 0
proposes and the other processes read its records.

``OUT`` is guarded like every command's output (:class:`~hqov3d.data.manifest.RunFolder`): apart from every dataset
(and ``train.init_from``), one run per folder (its manifest: the configuration and the datasets' identity), never
another command's folder nor one hqov3d did not write; ``--overwrite`` deletes only :data:`TRAIN_FILES`. A dataset
given twice counts once; a checkpoint whose data changed since is not resumed
(:mod:`hqov3d.denoiser.training_data`).
"""
from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np

from hqov3d.config import fingerprint
from hqov3d.data import DatasetSpec
from hqov3d.data.manifest import MANIFEST, RUN_FILES, Manifest, RunFolder, previous_run, refuse_other_command
from hqov3d.data.records import read_records
from hqov3d.denoiser.checkpoint import CHECKPOINT_FILES, config_of, read_checkpoint_json
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.denoiser.frames import dataset_splits
from hqov3d.denoiser.train import TrainingSummary, distributed, train_denoiser
from hqov3d.denoiser.training_data import check_resumable, data_fingerprint, data_state, resume_key, unique_specs
from hqov3d.errors import ConfigError, DataError
from hqov3d.files import write_atomic
from hqov3d.pipeline.propose import ProposeConfig, run_propose

log = logging.getLogger(__name__)
COMMAND = "train-denoiser"
#: What ``train-denoiser`` writes in its folder (the only files ``--overwrite`` deletes there): the checkpoint, the
#: summary, the manifest and the base-class proposal runs.
TRAIN_FILES = (*CHECKPOINT_FILES, "summary.json", MANIFEST, *(f"proposals/*/{p}" for p in RUN_FILES))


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
                       restart: bool = False, overwrite: bool = False) -> TrainingSummary:
    """Train the denoiser on ``specs`` (:func:`hqov3d.denoiser.train.train_denoiser`), with base-class proposal
    pairs where ``train.proposal_pairs`` asks for them, into the guarded folder ``out`` (module docstring).
    ``restart``: start over from epoch 0; with another configuration or data in ``out`` it replaces that run like
    ``overwrite``."""
    out = Path(out)
    specs, _ = unique_specs(list(specs))
    inputs: dict[str, str | None] = {"train.init_from": cfg.train.init_from}
    for k, spec in enumerate(specs, 1):
        inputs[f"DATA {k}" if len(specs) > 1 else "DATA"] = spec.path
        inputs[f"data root {k}" if len(specs) > 1 else "data root"] = spec.data_root
    folder = RunFolder(out, COMMAND, inputs, TRAIN_FILES)
    datasets = [spec.open() for spec in specs]
    state, data_fp = data_state(specs, datasets), data_fingerprint(specs)
    run_fp = fingerprint({"config": resume_key(cfg), "data": data_fp})
    rank, world, _ = distributed(cfg.train.device)
    if rank == 0:  # one process claims the folder; the others train beside it
        _refuse_foreign(out)
        earlier = _earlier_checkpoint(out)
        if (earlier or (out / MANIFEST).is_file()) and not (restart or overwrite):
            meta = _checkpoint(out)
            if meta is not None:
                check_resumable(meta, cfg, data_fp, state, out)  # its own words for another config, data or state
        if earlier:  # it passed (or is started over): from now on a guarded folder of this run
            log.info("%s: a checkpoint of an earlier hqov3d version (no %s); %s", out, MANIFEST,
                     "starting it over" if restart or overwrite else "resuming it")
            write_atomic(out / MANIFEST, json.dumps(dataclasses.asdict(Manifest(COMMAND, run_fp, folder.inputs)),
                                                    indent=1))
        folder.claim(run_fp, overwrite=restart or overwrite)
    proposals = None
    if cfg.train.proposal_pairs > 0:
        splits = dataset_splits(datasets, cfg)
        folders = [out / "proposals" / str(k) for k in range(len(specs))]
        if rank == 0:  # under torchrun one process proposes, the others read its records
            proposals = [base_proposals(spec, base, sub, progress)
                         for spec, (base, _, _), sub in zip(specs, splits, folders)]
        if world > 1:
            import torch.distributed as dist

            dist.barrier()
            if rank > 0:
                proposals = [read_proposals(sub) for sub in folders]
        log.info("proposal pairs: %d base-class proposals over %d datasets",
                 sum(len(b) for p in proposals for b, _ in p.values()), len(specs))
    summary = train_denoiser(specs, cfg, out, progress=progress, restart=restart or overwrite, proposals=proposals,
                             state=state)
    if rank == 0:
        folder.write_summary({"command": COMMAND, **dataclasses.asdict(summary),
                              "datasets": [dataclasses.asdict(s) for s in specs], "data_state": state})
    return summary


def _checkpoint(out: Path) -> dict | None:
    """The checkpoint.json of ``out``, or None where there is none."""
    return read_checkpoint_json(out) if (out / "checkpoint.json").is_file() else None


def _refuse_foreign(out: Path) -> None:
    """Refuse another command's folder or another tool's manifest before reading any checkpoint there, even with
    ``--overwrite`` (the run-folder guard's own rules, applied this early)."""
    if (out / MANIFEST).is_file():
        refuse_other_command(out, previous_run(out), COMMAND, TRAIN_FILES)


def _earlier_checkpoint(out: Path) -> bool:
    """Whether ``out`` is a checkpoint folder of an earlier version: no manifest, a checkpoint.json train-denoiser
    wrote and no file but train-denoiser's."""
    if (out / MANIFEST).exists() or not (out / "checkpoint.json").is_file():
        return False
    own = {p for pattern in TRAIN_FILES for p in out.glob(pattern)}
    if any(p.is_file() and p not in own for p in out.rglob("*")):
        return False  # other files beside it: not only ours, and the claim refuses the folder
    try:
        meta = read_checkpoint_json(out)
        config_of(meta)
    except (DataError, ConfigError):
        return False
    return isinstance(meta.get("sha256"), dict) and "epoch" in meta
