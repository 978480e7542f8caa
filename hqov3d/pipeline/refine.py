"""``hqov3d refine``: run the trained ACA denoiser over a ``propose`` (or ``track``) output folder.

Writes the same layout as ``propose`` (:mod:`hqov3d.pipeline.outputs`) with each box refined, its confidence
replaced by the fused score ``w * IoU_pred + (1 - w) * s`` (``s``: the proposal's confidence, or its 2D score with
``fuse_with="2d"``, the paper's) and its :class:`~hqov3d.data.evidence.Refinement` (box and score before, predicted
IoU, whether it changed). Frames are resumable as in ``propose`` (:mod:`hqov3d.pipeline.runner`). Proposals of
frames that are not in DATA, or whose proposals failed, are recorded as failed with the reason; frames without
proposals stay empty.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hqov3d.config import Settings, build, fingerprint, setting
from hqov3d.data import DatasetSpec
from hqov3d.data.evidence import Refinement
from hqov3d.data.frame import Frame
from hqov3d.data.manifest import RunFolder
from hqov3d.data.records import FrameRecord, Proposal, read_record, read_records
from hqov3d.data.run_summary import RunSummary, read_run_summary
from hqov3d.errors import ConfigError, DataError
from hqov3d.pipeline.outputs import write_outputs
from hqov3d.pipeline.propose import ProposeConfig
from hqov3d.pipeline.ray_backend import resolved
from hqov3d.pipeline.runner import Job, RunOptions, WorkItem, frame_items, run_items

FUSE_WITH = ("proposal", "2d")  # as the Refiner takes them; checked here too, before torch is imported


@dataclass
class RefineConfig(Settings):
    """How ``refine`` runs the denoiser (None: the checkpoint's own value).

    Attributes:
        t_start: DDIM start step; steps: DDIM steps.
        iou_weight: weight of the predicted IoU in the fused score (default 0.6).
        gate: keep a proposal unrefined unless the denoiser rates its refined box higher (False: the paper's).
        fuse_with: fuse the predicted IoU with the proposal's confidence (``proposal``) or its 2D score (``2d``).
        device: torch device (``cpu``, ``cuda``).
    """

    t_start: int | None = setting(None, ge=1)
    steps: int | None = setting(None, ge=1)
    iou_weight: float | None = setting(None, ge=0.0, le=1.0)
    gate: bool = True
    fuse_with: str = setting("proposal", choices=FUSE_WITH)
    device: str = "cpu"

    def check(self) -> None:
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError(f"device must be cpu or cuda[:N], got {self.device!r}")


@dataclass
class RefineJob(Job):
    """``refine`` on one frame, in whichever process runs it: the source record is read from ``proposals``."""

    spec: DatasetSpec
    checkpoint: str
    cfg: RefineConfig
    proposals: str
    fingerprint: str
    method: str
    out: str
    priors: dict | None = None

    @property
    def num_gpus(self) -> float:
        return 1.0 if self.cfg.device.startswith("cuda") else 0.0

    def build(self) -> RefineWorker:
        return RefineWorker(self.spec, self.checkpoint, self.cfg, self.proposals, self.priors)


class RefineWorker:
    """One process's dataset and refiner (the network loads once per process)."""

    def __init__(self, spec: DatasetSpec, checkpoint: str | Path, cfg: RefineConfig, proposals: str | Path,
                 priors: dict | None = None) -> None:
        from hqov3d.denoiser.refiner import Refiner

        self.spec, self.proposals, self.dataset, self.priors = spec, Path(proposals), spec.open(), priors
        self.refiner = Refiner(checkpoint, cfg.device, cfg.t_start, cfg.steps, cfg.iou_weight, cfg.gate, cfg.fuse_with)
        self.known = set(self.dataset.frame_ids())

    def process(self, item: WorkItem, record) -> list[tuple[FrameRecord, Frame]]:
        rec = record(item.name)
        fid = rec.frame_id
        source = read_record(self.proposals, fid)
        if source is None:
            raise DataError("no readable record of this frame in the proposals", self.proposals, fid)
        if not source.ok:
            raise DataError(f"proposals of this frame failed: {source.error}", self.proposals, fid)
        if fid not in self.known:
            raise DataError(f"the frame is not in {self.spec.path} (other data or split?)", self.proposals, fid)
        t0 = time.perf_counter()
        frame = self.dataset.load_frame(fid)
        t1 = time.perf_counter()
        rec.proposals = refined_proposals(self.refiner, frame, source.proposals, self.priors)
        t2 = time.perf_counter()
        rec.dataset, rec.detections, rec.lidar2global = frame.dataset, source.detections, frame.lidar2global
        rec.skipped = source.skipped
        rec.timings_ms = {"load": (t1 - t0) * 1e3, "refine": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}
        return [(rec, frame)]


def refined_proposals(refiner, frame: Frame, props: list[Proposal], priors: dict | None = None) -> list[Proposal]:
    """A frame's proposals refined by a :class:`~hqov3d.denoiser.refiner.Refiner`, each with its
    :class:`~hqov3d.data.evidence.Refinement` (box and score before, predicted IoU, whether it changed);
    ``priors``: class -> the size the proposals' run used."""
    boxes = np.array([p.box for p in props], dtype=np.float64).reshape(-1, 7)
    scores = np.array([p.score if refiner.fuse_with == "proposal" or p.view is None or p.view.score_2d is None
                       else p.view.score_2d for p in props])
    refined, iou, fused, changed = refiner.refine(frame, boxes, [p.name for p in props], scores, priors)
    return [p.evolve(box=b, score=float(s), refinement=Refinement(p.box.tolist(), p.score, float(q), bool(c)))
            for p, b, q, s, c in zip(props, refined, iou, fused, changed)]


def run_refine(proposals: str | Path, spec: DatasetSpec, checkpoint: str | Path, out: str | Path,
               cfg: RefineConfig | None = None, run: RunOptions | None = None, progress: bool = True,
               overwrite: bool = False) -> RunSummary:
    """Refine every frame's proposals; returns the summary (also ``out/summary.json``). ``run``: workers, limit and
    backend (:mod:`hqov3d.pipeline.runner`); every way writes the same files."""
    cfg, run = cfg or RefineConfig(), run or RunOptions()
    proposals, out = Path(proposals), Path(out)
    inputs = {"PROPOSALS": proposals, "DATA": spec.path, "data root": spec.data_root, "checkpoint": checkpoint}
    folder = RunFolder(out, "refine", inputs)
    source_summary = read_run_summary(proposals, "a propose or track output folder")
    source = read_records(proposals)
    sizes = {c: np.asarray(v, dtype=np.float64) for c, v in build(ProposeConfig, source_summary.propose_config,
                                                                   strict=False).priors.items()}
    worker = RefineWorker(spec, checkpoint, cfg, proposals, sizes)  # the local run's, and the settings it resolves
    refiner = worker.refiner
    settings = {"checkpoint": refiner.meta["fingerprint"], "t_start": refiner.t_start, "steps": refiner.steps,
                "iou_weight": refiner.iou_weight, "gate": refiner.gate, "fuse_with": refiner.fuse_with,
                "proposals": source_summary.fingerprint}
    method = f"{source_summary.method}+aca"
    frame_ids = [f for f in source if source[f].ok] + [f for f in source if not source[f].ok]
    frame_ids = frame_ids[:run.limit] if run.limit else frame_ids
    fp = fingerprint(settings)
    folder.claim(fp, frame_ids, overwrite)
    remote = run.backend == "ray"
    job = RefineJob(resolved(spec) if remote else spec, str(Path(checkpoint).resolve() if remote else checkpoint),
                    cfg, str(proposals.resolve() if remote else proposals), fp, method,
                    str(out.resolve() if remote else out), sizes)
    result = run_items(job, frame_items(frame_ids), run, progress, desc="refine", local_worker=worker)
    boxes_done = sum(len(result.records[f].proposals) for f in result.processed if result.records[f].ok)
    summary = RunSummary("refine", method, fp, source_summary.classes, source_summary.class_members,
                         dataclasses.asdict(spec), dataclasses.asdict(cfg), source_summary.propose_config,
                         str(proposals.resolve()), settings, wall_seconds=result.wall_seconds,
                         processed=len(result.processed), workers=run.workers, backend=run.backend,
                         boxes_per_second=boxes_done / result.wall_seconds
                         if boxes_done and result.wall_seconds > 0 else None)
    write_outputs(out, frame_ids, result.records, summary)
    folder.write_summary(summary)
    return summary
