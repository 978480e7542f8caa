"""``hqov3d track`` (and ``propose --temporal``): a propose/refine run's per-frame proposals -> tracks per class
across each sequence's frames -> one box per track, reselected on the points of all its frames
(:mod:`hqov3d.tracker`) -> the same per-frame records, each box with its ``track_id``.

A sequence is a nuScenes scene, an Argoverse log, a KITTI tracking sequence (or any data's frames in time order,
split where the clock or the ego jumps: :mod:`hqov3d.pipeline.sequences`). Every frame needs a global pose: a frame
without one is an error naming it. Frames whose proposals failed are recorded as failed and left out. Sequences are
resumable: a sequence whose records all exist, ok, for this configuration and these proposals is not tracked
again; ``workers`` processes track a sequence each at a time. With a denoiser checkpoint the ACA refinement runs
after the consensus, so the two stack.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hqov3d.classes import size_prior
from hqov3d.config import build, fingerprint
from hqov3d.data import DatasetSpec
from hqov3d.data.manifest import Manifest, check_apart, prepare_output
from hqov3d.data.records import FrameRecord, read_record, read_records, read_run_summary
from hqov3d.errors import ConfigError, DataError
from hqov3d.files import write_atomic
from hqov3d.localizer import GroundConfig
from hqov3d.pipeline.outputs import write_native_labels, write_outputs
from hqov3d.pipeline.refine import refined_proposals
from hqov3d.pipeline.runner import setup_pool_process
from hqov3d.pipeline.sequences import NO_POSE, frame_time, named_sequences, sequence_frame, sequence_key
from hqov3d.selector import SelectorConfig
from hqov3d.tracker import TrackConfig, track_sequence

log = logging.getLogger(__name__)


@dataclass
class TrackingConfig:
    """What ``track`` does: ``track`` (association, consensus, scores), ``max_gap_s`` (a sequence is split where
    the clock jumps more) and ``checkpoint`` (a denoiser to refine the tracked boxes with; None: none). The
    reselection uses the selector and ground settings of the proposals' own run."""

    track: TrackConfig = field(default_factory=TrackConfig)
    max_gap_s: float = 5.0
    checkpoint: str | None = None


@dataclass
class TrackJob:
    """One run's tracking, as every process needs it (picklable: a pool process builds its own
    :class:`TrackWorker` from it)."""

    spec: DatasetSpec
    proposals: str
    out: str
    fingerprint: str
    method: str
    cfg: TrackingConfig
    selector: SelectorConfig
    ground: GroundConfig
    priors: dict


class TrackWorker:
    """One process's dataset (and denoiser): tracks a sequence and writes its frames' records."""

    def __init__(self, job: TrackJob, refiner=None) -> None:
        self.job, self.dataset, self.refiner = job, job.spec.open(), refiner
        if job.cfg.checkpoint and refiner is None:
            from hqov3d.denoiser.refiner import Refiner

            self.refiner = Refiner(job.cfg.checkpoint)

    def run(self, name: str, seq: list[str]) -> dict[str, float]:
        """Track sequence ``name`` (frame ids in time order), write its records; returns ms per stage. A failure is
        recorded for each of its frames (with the traceback where it was a bug, not bad input)."""
        timing = {"load": 0.0, "tracking": 0.0, "refine": 0.0}
        try:
            self._track(name, seq, timing)
        except Exception as exc:  # noqa: BLE001  (one sequence's failure is recorded; the run goes on)
            bug = None if isinstance(exc, DataError) else traceback.format_exc()
            (log.error if bug else log.warning)("track: sequence %s failed: %s", name, exc)
            for fid in seq:
                rec = FrameRecord(fid, self.job.fingerprint, self.job.method)
                rec.fail(str(exc), bug)
                rec.write(self.job.out)
        return timing

    def _track(self, name: str, seq: list[str], timing: dict[str, float]) -> None:
        job = self.job
        t = time.perf_counter()
        loaded = []
        for fid in seq:
            try:
                loaded.append((fid, self.dataset.load_frame(fid)))
            except DataError as exc:  # that frame fails; the sequence is tracked without it
                log.warning("track: %s", exc)
                rec = FrameRecord(fid, job.fingerprint, job.method)
                rec.fail(str(exc))
                rec.write(job.out)
        seq = [fid for fid, _ in loaded]
        frames = [f for _, f in loaded]
        sources = [read_record(job.proposals, f) for f in seq]
        seq_frames = [sequence_frame(f, job.ground) for f in frames]
        timing["load"] += (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        props = [r.proposals for r in sources]  # every frame here has ok proposals (run_track left the rest out)
        prior_of = {n: np.asarray(size_prior(n, job.priors)) for n in sorted({p.name for ps in props for p in ps})}
        tracked, _ = track_sequence(seq_frames, props, prior_of, job.selector, job.cfg.track)
        for ps in tracked:  # ids unique over the run, whichever process tracked the sequence
            for p in ps:
                if "track_id" in p.provenance:
                    p.provenance["track_id"] = f"{name}:{p.provenance['track_id']}"
        timing["tracking"] += (time.perf_counter() - t) * 1e3
        for fid, frame, src, boxes in zip(seq, frames, sources, tracked):
            rec = FrameRecord(fid, job.fingerprint, job.method, dataset=frame.dataset, detections=src.detections,
                              lidar2global=frame.lidar2global, proposals=boxes, skipped=src.skipped)
            if self.refiner is not None and boxes:
                t = time.perf_counter()
                rec.proposals = refined_proposals(self.refiner, frame, boxes)
                timing["refine"] += (time.perf_counter() - t) * 1e3
            rec.write(job.out)
            write_native_labels(Path(job.out), frame, rec)


_POOL_WORKER: list[TrackWorker] = []


def _init_pool(job: TrackJob, parent: int) -> None:
    setup_pool_process(parent)
    _POOL_WORKER.append(TrackWorker(job))


def _run_in_pool(name: str, seq: list[str]) -> dict[str, float]:
    return _POOL_WORKER[0].run(name, seq)


def run_track(proposals: str | Path, spec: DatasetSpec, out: str | Path, cfg: TrackingConfig | None = None,
              progress: bool = True, overwrite: bool = False, workers: int = 1) -> dict:
    """Track every sequence of a run (``workers`` processes, a sequence each at a time); returns the summary (also
    ``out/summary.json``)."""
    cfg = cfg or TrackingConfig()
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    proposals, out = Path(proposals), Path(out)
    check_apart(out, {"PROPOSALS": proposals, "DATA": spec.path, "data root": spec.data_root,
                      "checkpoint": cfg.checkpoint}, "track")
    src_summary = read_run_summary(proposals, "a propose or refine output folder")
    src_cfg = src_summary.get("config", {})
    made = _propose_config(src_summary)  # a refine run's come from the propose run it refined
    selector = _recorded(SelectorConfig, made.get("selector"))
    ground_cfg = _recorded(GroundConfig, made.get("ground"))
    priors = {k: tuple(v) for k, v in (made.get("priors") or {}).items()}
    source = read_records(proposals)
    for name in sorted({p.name for r in source.values() for p in r.proposals}):
        size_prior(name, priors)  # a class without a prior is the user's to fix, before any work
    dataset = spec.open()
    known = set(dataset.frame_ids())
    missing = [f for f in source if f not in known]
    if missing:
        raise DataError(f"{len(missing)} frames of the proposals are not in {spec.path} (e.g. {missing[0]}); "
                        "other data or split?", proposals)
    checkpoint, refiner = None, None
    if cfg.checkpoint:  # loaded here first: a bad checkpoint is an error before any work
        from hqov3d.denoiser.refiner import Refiner

        refiner = Refiner(cfg.checkpoint)
        checkpoint = {"config": refiner.meta["fingerprint"], "weights": refiner.meta.get("sha256")}
    settings = {"track": dataclasses.asdict(cfg.track), "selector": dataclasses.asdict(selector),
                "ground": dataclasses.asdict(ground_cfg), "max_gap_s": cfg.max_gap_s,
                "proposals": src_summary.get("fingerprint"), "checkpoint": checkpoint,
                # the records themselves: a propose run resumed since (frames fixed) is another input
                "records": fingerprint([source[f].to_json() for f in sorted(source)])}
    fp = fingerprint(settings)
    frame_ids = sorted(source)
    prepare_output(out, Manifest("track", fp, {"PROPOSALS": proposals, "DATA": spec.path}, frame_ids), overwrite)
    method = f"{src_summary.get('method', '?')}+track" + ("+aca" if checkpoint else "")
    t0 = time.perf_counter()
    meta, unreadable = [], {}  # (frame id, sequence key, time, ego position): a pass over the frames' metadata
    for fid in tqdm(frame_ids, desc="track: reading poses", disable=not progress, unit="frame"):
        if not source[fid].ok:
            unreadable[fid] = f"proposals of this frame failed: {source[fid].error}"
            continue
        try:
            frame = dataset.load_frame(fid)
        except DataError as exc:  # propose read it, so the data changed since: that frame fails, the run goes on
            log.warning("track: %s", exc)
            unreadable[fid] = str(exc)
            continue
        if frame.lidar2global is None:
            raise DataError(NO_POSE, frame.source or None, fid)
        meta.append((fid, sequence_key(frame), frame_time(frame), frame.lidar2global[:2, 3]))
    for fid, why in unreadable.items():
        rec = FrameRecord(fid, fp, method)
        rec.fail(why)
        rec.write(out)
    named = named_sequences(meta, cfg.max_gap_s)
    # a sequence is done when every frame's record is this run's and ok (failures are retried)
    todo = [(n, seq) for n, seq in named
            if not all((r := read_record(out, f)) is not None and r.fingerprint == fp and r.ok for f in seq)]
    job = TrackJob(spec, str(proposals), str(out), fp, method, cfg, selector, ground_cfg, priors)
    timing = {"load": 0.0, "tracking": 0.0, "refine": 0.0}
    bar = tqdm(total=len(frame_ids), initial=len(frame_ids) - sum(len(s) for _, s in todo), desc="track",
               disable=not progress, unit="frame")
    if workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_pool,
                                 initargs=(job, os.getpid())) as pool:
            futures = {pool.submit(_run_in_pool, n, seq): seq for n, seq in todo}
            for fut in as_completed(futures):
                for k, v in fut.result().items():
                    timing[k] += v
                bar.update(len(futures[fut]))
    elif todo:
        worker = TrackWorker(job, refiner)
        for n, seq in todo:
            for k, v in worker.run(n, seq).items():
                timing[k] += v
            bar.update(len(seq))
    bar.close()
    wall = time.perf_counter() - t0
    records = {f: read_record(out, f) for f in frame_ids}
    tracks = {p.provenance["track_id"] for r in records.values() for p in r.proposals if "track_id" in p.provenance}
    done = sum(len(s) for _, s in todo)
    summary = write_outputs(out, frame_ids, records, method)
    summary.update(dataset=dataclasses.asdict(spec), fingerprint=fp, settings=settings,
                   proposals_from=str(proposals.resolve()), wall_seconds=wall, sequences=len(named),
                   tracked_now=done, tracks=len(tracks), workers=workers,
                   tracking_ms_per_frame={k: v / max(done, 1) for k, v in timing.items()},
                   config={"classes": src_cfg.get("classes", []), "priors": made.get("priors", {}),
                           "track": dataclasses.asdict(cfg.track), "selector": dataclasses.asdict(selector),
                           "ground": dataclasses.asdict(ground_cfg)})
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, default=str))
    return summary


def _propose_config(summary: dict) -> dict:
    """The config of the propose run behind a run's summary: its own, or (a refine run) that of the run it
    refined."""
    cfg = summary.get("config", {})
    if "selector" in cfg or not summary.get("proposals_from"):
        return cfg
    try:
        return read_run_summary(Path(summary["proposals_from"]), "a propose output folder").get("config", {})
    except DataError:
        log.warning("the propose run %s is gone: the default selector, ground and priors are used",
                    summary["proposals_from"])
        return cfg


def _recorded(cls, raw: dict | None):
    """The config a propose run recorded (the defaults for a run that recorded none, e.g. a refine run)."""
    return build(cls, raw) if raw else cls()
