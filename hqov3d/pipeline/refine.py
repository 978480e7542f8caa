"""``hqov3d refine``: run the trained ACA denoiser over a ``propose`` output folder.

Writes the same layout as ``propose`` (:mod:`hqov3d.pipeline.outputs`) with each box refined, its confidence
replaced by the fused score ``w * IoU_pred + (1 - w) * s`` (``s``: the proposal's confidence, or its 2D score with
``fuse_with="2d"``, the paper's) and its provenance extended by ``box_before``, ``iou_pred``, ``score_before`` and
``refined``. Frames are resumable as in ``propose`` (:mod:`hqov3d.pipeline.runner`). Proposals of frames that are
not in DATA, or whose proposals failed, are recorded as failed with the reason; frames without proposals stay empty.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hqov3d.config import fingerprint
from hqov3d.data import DatasetSpec
from hqov3d.data.frame import Frame
from hqov3d.data.manifest import Manifest, check_apart, prepare_output
from hqov3d.data.records import FrameRecord, Proposal, read_record, read_records, read_run_summary
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.pipeline.outputs import write_outputs
from hqov3d.pipeline.runner import BACKENDS, FrameJob, run_frames

FUSE_WITH = ("proposal", "2d")  # as the Refiner takes them; checked here too, before torch is imported


@dataclass
class RefineConfig:
    """How ``refine`` runs the denoiser (None: the checkpoint's own value).

    Attributes:
        t_start: DDIM start step; steps: DDIM steps.
        iou_weight: weight of the predicted IoU in the fused score (default 0.6).
        gate: keep a proposal unrefined unless the denoiser rates its refined box higher (False: the paper's).
        fuse_with: fuse the predicted IoU with the proposal's confidence (``proposal``) or its 2D score (``2d``).
        device: torch device (``cpu``, ``cuda``).
    """

    t_start: int | None = None
    steps: int | None = None
    iou_weight: float | None = None
    gate: bool = True
    fuse_with: str = "proposal"
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.fuse_with not in FUSE_WITH:
            raise ValueError(f"fuse_with must be one of {FUSE_WITH}, got {self.fuse_with!r}")


@dataclass
class RefineJob(FrameJob):
    """``refine`` on one frame, in whichever process runs it: the source record is read from ``proposals``."""

    spec: DatasetSpec
    checkpoint: str
    cfg: RefineConfig
    proposals: str
    fingerprint: str
    method: str
    out: str

    @property
    def num_gpus(self) -> float:
        return 1.0 if self.cfg.device.startswith("cuda") else 0.0

    def build(self) -> RefineWorker:
        return RefineWorker(self.spec, self.checkpoint, self.cfg, self.proposals)


class RefineWorker:
    """One process's dataset and refiner (the network loads once per process)."""

    def __init__(self, spec: DatasetSpec, checkpoint: str | Path, cfg: RefineConfig, proposals: str | Path) -> None:
        from hqov3d.denoiser.refiner import Refiner

        self.spec, self.proposals, self.dataset = spec, Path(proposals), spec.open()
        self.refiner = Refiner(checkpoint, cfg.device, cfg.t_start, cfg.steps, cfg.iou_weight, cfg.gate, cfg.fuse_with)
        self.known = set(self.dataset.frame_ids())

    def process(self, record: FrameRecord) -> Frame:
        fid = record.frame_id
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
        record.proposals = refined_proposals(self.refiner, frame, source.proposals)
        t2 = time.perf_counter()
        record.dataset, record.detections, record.lidar2global = frame.dataset, source.detections, frame.lidar2global
        record.skipped = source.skipped
        record.timings_ms = {"load": (t1 - t0) * 1e3, "refine": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}
        return frame


def refined_proposals(refiner, frame: Frame, props: list[Proposal]) -> list[Proposal]:
    """A frame's proposals refined by a :class:`~hqov3d.denoiser.refiner.Refiner`, each with its box and score
    before, the predicted IoU and whether it changed in the provenance."""
    boxes = np.array([p.box for p in props], dtype=np.float64).reshape(-1, 7)
    scores = np.array([p.score if refiner.fuse_with == "proposal" else p.provenance.get("score_2d", p.score)
                       for p in props])
    refined, iou, fused, changed = refiner.refine(frame, boxes, [p.name for p in props], scores)
    return [Proposal(b, p.name, float(s), {**p.provenance, "box_before": p.box.tolist(), "score_before": p.score,
                                           "iou_pred": float(q), "refined": bool(c)})
            for p, b, q, s, c in zip(props, refined, iou, fused, changed)]


def run_refine(proposals: str | Path, spec: DatasetSpec, checkpoint: str | Path, out: str | Path,
               cfg: RefineConfig | None = None, progress: bool = True, backend: str = "local",
               ray_address: str | None = None, workers: int = 1, limit: int | None = None,
               overwrite: bool = False) -> dict:
    """Refine every frame's proposals; returns the summary (also ``out/summary.json``).

    ``backend="ray"`` refines frames as Ray tasks (a local instance of ``workers`` CPUs when ``ray_address`` is
    None), ``workers`` > 1 locally in worker processes; the files written are the same.
    """
    from hqov3d.pipeline.ray_backend import resolved

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    cfg = cfg or RefineConfig()
    proposals, out = Path(proposals), Path(out)
    inputs = {"PROPOSALS": proposals, "DATA": spec.path, "data root": spec.data_root, "checkpoint": checkpoint}
    check_apart(out, inputs, "refine")
    src_summary = read_run_summary(proposals, "a propose output folder")
    source = read_records(proposals)
    worker = RefineWorker(spec, checkpoint, cfg, proposals)  # the local run's, and the settings it resolves
    refiner = worker.refiner
    settings = {"checkpoint": refiner.meta["fingerprint"], "t_start": refiner.t_start, "steps": refiner.steps,
                "iou_weight": refiner.iou_weight, "gate": refiner.gate, "fuse_with": refiner.fuse_with,
                "proposals": src_summary.get("fingerprint")}
    method = f"{src_summary.get('method', '?')}+aca"
    frame_ids = [f for f in source if source[f].ok] + [f for f in source if not source[f].ok]
    frame_ids = frame_ids[:limit] if limit else frame_ids
    prepare_output(out, Manifest("refine", fingerprint(settings), inputs,
                                 list(frame_ids)), overwrite)
    remote = backend == "ray"
    job = RefineJob(resolved(spec) if remote else spec, str(Path(checkpoint).resolve() if remote else checkpoint),
                    cfg, str(proposals.resolve() if remote else proposals), fingerprint(settings), method,
                    str(out.resolve() if remote else out))
    records, processed, wall = run_frames(job, frame_ids, workers, backend, ray_address, progress, desc="refine",
                                          local_worker=worker)
    boxes_done = sum(len(records[f].proposals) for f in processed if records[f].ok)
    summary = write_outputs(out, frame_ids, records, method)
    summary.update(dataset=dataclasses.asdict(spec), fingerprint=job.fingerprint, settings=settings,
                   processed=len(processed), proposals_from=str(proposals.resolve()), wall_seconds=wall,
                   config={"classes": src_summary.get("config", {}).get("classes", []),
                           "refine": dataclasses.asdict(cfg)},
                   boxes_per_second=boxes_done / wall if boxes_done and wall > 0 else None)
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, default=str))
    return summary
