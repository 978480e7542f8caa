"""``hqov3d track`` (and ``propose --temporal``): a propose/refine run's per-frame proposals -> tracks per class
across each sequence's frames -> one box per track, reselected on the points of all its frames
(:mod:`hqov3d.tracker`) -> the same per-frame records, each box with its :class:`~hqov3d.data.evidence.TrackInfo`.

A sequence is a nuScenes scene, an Argoverse log, a KITTI tracking sequence (or any data's frames in time order,
split where the clock or the ego jumps: :mod:`hqov3d.pipeline.sequences`). Every frame needs a global pose: a frame
without one is an error naming it. Frames whose proposals failed are recorded as failed and left out. Sequences are
the runner's work items (:mod:`hqov3d.pipeline.runner`): a sequence whose records all exist, ok, for this
configuration and these proposals is not tracked again; ``workers`` processes (or Ray tasks) track a sequence each.
With a denoiser checkpoint the ACA refinement runs after the consensus, so the two stack.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hqov3d.config import Settings, build, fingerprint, setting
from hqov3d.data import DatasetSpec
from hqov3d.data.frame import Frame
from hqov3d.data.manifest import RunFolder
from hqov3d.data.records import FrameRecord, read_record, read_records
from hqov3d.data.run_summary import RunSummary, read_run_summary
from hqov3d.errors import DataError
from hqov3d.pipeline.outputs import write_outputs
from hqov3d.pipeline.propose import ProposeConfig
from hqov3d.pipeline.ray_backend import resolved
from hqov3d.pipeline.refine import refined_proposals
from hqov3d.pipeline.runner import Job, RunOptions, WorkItem, run_items
from hqov3d.pipeline.sequences import NO_POSE, frame_time, named_sequences, sequence_frame, sequence_key
from hqov3d.tracker import TrackConfig, track_sequence

log = logging.getLogger(__name__)


@dataclass
class TrackingConfig(Settings):
    """What ``track`` does: ``track`` (association, consensus, scores), ``max_gap_s`` (a sequence is split where
    the clock jumps more) and ``checkpoint`` (a denoiser to refine the tracked boxes with; None: none). The
    reselection uses the selector and ground settings of the proposals' own run."""

    track: TrackConfig = field(default_factory=TrackConfig)
    max_gap_s: float = setting(5.0, gt=0.0)
    checkpoint: str | None = None


@dataclass
class TrackJob(Job):
    """One run's tracking, as every process needs it (picklable: a pool process builds its own
    :class:`TrackWorker` from it)."""

    spec: DatasetSpec
    proposals: str
    out: str
    fingerprint: str
    method: str
    cfg: TrackingConfig
    made: ProposeConfig  # the proposals' own settings: selector, ground, priors

    def build(self) -> TrackWorker:
        return TrackWorker(self)


class TrackWorker:
    """One process's dataset (and denoiser): tracks a sequence into its frames' records."""

    def __init__(self, job: TrackJob, refiner=None) -> None:
        self.job, self.dataset, self.refiner = job, job.spec.open(), refiner
        if job.cfg.checkpoint and refiner is None:
            from hqov3d.denoiser.refiner import Refiner

            self.refiner = Refiner(job.cfg.checkpoint)

    def process(self, item: WorkItem, record) -> list[tuple[FrameRecord, Frame | None]]:
        """Track sequence ``item`` (frame ids in time order). A frame that no longer loads fails alone; the
        sequence is tracked without it."""
        job, done = self.job, []
        t = time.perf_counter()
        loaded = []
        for fid in item.frames:
            try:
                loaded.append((fid, self.dataset.load_frame(fid)))
            except DataError as exc:
                log.warning("track: %s", exc)
                rec = record(fid)
                rec.fail(str(exc))
                done.append((rec, None))
        seq, frames = [fid for fid, _ in loaded], [f for _, f in loaded]
        sources = [read_record(job.proposals, f) for f in seq]
        seq_frames = [sequence_frame(f, job.made.ground) for f in frames]
        load_ms = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        props = [r.proposals for r in sources]  # every frame here has ok proposals (run_track left the rest out)
        prior_of = {n: np.asarray(job.made.prior(n)) for n in sorted({p.name for ps in props for p in ps})}
        tracked, _ = track_sequence(seq_frames, props, prior_of, job.made.selector, job.cfg.track)
        for ps in tracked:  # ids unique over the run, whichever process tracked the sequence
            for p in ps:
                if p.track is not None and p.track.track_id is not None:
                    p.track.track_id = f"{item.name}:{p.track.track_id}"
        track_ms = (time.perf_counter() - t) * 1e3 / max(len(seq), 1)
        for fid, frame, src, boxes in zip(seq, frames, sources, tracked):
            rec = record(fid)
            rec.dataset, rec.detections, rec.lidar2global = frame.dataset, src.detections, frame.lidar2global
            rec.proposals, rec.skipped = boxes, src.skipped
            refine_ms = 0.0
            if self.refiner is not None and boxes:
                t = time.perf_counter()
                rec.proposals = refined_proposals(self.refiner, frame, boxes, job.made.priors)
                refine_ms = (time.perf_counter() - t) * 1e3
            rec.timings_ms = {"load": load_ms / len(seq), "tracking": track_ms, "refine": refine_ms,
                              "total": load_ms / len(seq) + track_ms + refine_ms}
            done.append((rec, frame))
        return done


def _sequence_items(dataset, source: dict[str, FrameRecord], max_gap_s: float, progress: bool
                    ) -> tuple[list[WorkItem], dict[str, str]]:
    """The run's sequences (a pass over the frames' poses and times) and the frames left out, with why."""
    meta, left_out = [], {}
    for fid in tqdm(sorted(source), desc="track: reading poses", disable=not progress, unit="frame"):
        if not source[fid].ok:
            left_out[fid] = f"proposals of this frame failed: {source[fid].error}"
            continue
        try:
            frame = dataset.load_frame(fid)
        except DataError as exc:  # propose read it, so the data changed since: that frame fails, the run goes on
            log.warning("track: %s", exc)
            left_out[fid] = str(exc)
            continue
        if frame.lidar2global is None:
            raise DataError(NO_POSE, frame.source or None, fid)
        meta.append((fid, sequence_key(frame), frame_time(frame), frame.lidar2global[:2, 3]))
    return [WorkItem(name, tuple(seq)) for name, seq in named_sequences(meta, max_gap_s)], left_out


def run_track(proposals: str | Path, spec: DatasetSpec, out: str | Path, cfg: TrackingConfig | None = None,
              run: RunOptions | None = None, progress: bool = True, overwrite: bool = False) -> RunSummary:
    """Track every sequence of a run; returns the summary (also ``out/summary.json``)."""
    cfg, run = cfg or TrackingConfig(), run or RunOptions()
    proposals, out = Path(proposals), Path(out)
    folder = RunFolder(out, "track", {"PROPOSALS": proposals, "DATA": spec.path, "data root": spec.data_root,
                                      "checkpoint": cfg.checkpoint})
    src = read_run_summary(proposals, "a propose or refine output folder")
    made = build(ProposeConfig, src.propose_config, strict=False)  # a refine run's come from its propose run
    source = read_records(proposals)
    for name in sorted({p.name for r in source.values() for p in r.proposals}):
        made.prior(name)  # a class without a prior is the user's to fix, before any work
    dataset = spec.open()
    missing = sorted(set(source) - set(dataset.frame_ids()))
    if missing:
        raise DataError(f"{len(missing)} frames of the proposals are not in {spec.path} (e.g. {missing[0]}); "
                        "other data or split?", proposals)
    checkpoint, refiner = None, None
    if cfg.checkpoint:  # loaded here first: a bad checkpoint is an error before any work
        from hqov3d.denoiser.refiner import Refiner

        refiner = Refiner(cfg.checkpoint)
        checkpoint = {"config": refiner.meta["fingerprint"], "weights": refiner.meta.get("sha256")}
    settings = {"track": dataclasses.asdict(cfg.track), "selector": dataclasses.asdict(made.selector),
                "ground": dataclasses.asdict(made.ground), "max_gap_s": cfg.max_gap_s,
                "proposals": src.fingerprint, "checkpoint": checkpoint,
                # the records themselves: a propose run resumed since (frames fixed) is another input
                "records": fingerprint([source[f].to_json() for f in sorted(source)])}
    fp = fingerprint(settings)
    frame_ids = sorted(source)
    folder.claim(fp, frame_ids, overwrite)
    method = f"{src.method}+track" + ("+aca" if checkpoint else "")
    t0 = time.perf_counter()
    items, left_out = _sequence_items(dataset, source, cfg.max_gap_s, progress)
    remote = run.backend == "ray"
    job = TrackJob(resolved(spec) if remote else spec, str(proposals.resolve() if remote else proposals),
                   str(out.resolve() if remote else out), fp, method, cfg, made)
    for fid, why in left_out.items():
        rec = job.record(fid)
        rec.fail(why)
        rec.write(out)
    worker = TrackWorker(job, refiner) if run.workers <= 1 and run.backend == "local" else None
    result = run_items(job, items, run, progress, desc="track", local_worker=worker)
    records = {**{f: read_record(out, f) for f in left_out}, **result.records}
    tracks = {p.track.track_id for r in records.values() for p in r.proposals
              if p.track is not None and p.track.track_id is not None}
    summary = RunSummary("track", method, fp, src.classes, src.class_members, dataclasses.asdict(spec),
                         dataclasses.asdict(cfg), src.propose_config, str(proposals.resolve()), settings,
                         wall_seconds=time.perf_counter() - t0, processed=len(result.processed), workers=run.workers,
                         backend=run.backend, sequences=len(items), tracks=len(tracks),
                         tracked_now=len(result.processed))
    write_outputs(out, frame_ids, records, summary)
    folder.write_summary(summary)
    return summary
