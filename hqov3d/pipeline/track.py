"""``hqov3d track`` (and ``propose --temporal``): a propose/refine run's per-frame proposals -> tracks per class
across each sequence's frames -> one box per track, reselected on the points of all its frames
(:mod:`hqov3d.tracker`) -> the same per-frame records, each box with its ``track_id``.

A sequence is a nuScenes scene, an Argoverse log, a KITTI tracking sequence (or any data's frames in time order,
split where the clock jumps by more than ``max_gap_s``). Every frame needs a global pose: a frame without one is an
error naming it. Sequences are resumable: a sequence whose records all exist with this configuration is not
tracked again. With a denoiser checkpoint the ACA refinement runs after the consensus, so the two stack.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hqov3d.classes import size_prior
from hqov3d.config import build, fingerprint
from hqov3d.data import DatasetSpec
from hqov3d.data.frame import Frame
from hqov3d.data.manifest import Manifest, check_apart, prepare_output
from hqov3d.data.records import FrameRecord, read_record, read_records, read_run_summary
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.localizer import GroundConfig, GroundModel
from hqov3d.pipeline.outputs import write_native_labels, write_outputs
from hqov3d.pipeline.refine import refined_proposals
from hqov3d.selector import SelectorConfig
from hqov3d.tracker import SequenceFrame, TrackConfig, track_sequence

log = logging.getLogger(__name__)
KITTI_TRACKING_HZ = 10.0
NO_POSE = "the frame has no global pose (ego pose); tracking needs one for every frame (KITTI tracking: an oxts file)"


@dataclass
class TrackingConfig:
    """What ``track`` does: ``track`` (association, consensus, scores), ``max_gap_s`` (a sequence is split where
    the clock jumps more) and ``checkpoint`` (a denoiser to refine the tracked boxes with; None: none). The
    reselection uses the selector and ground settings of the proposals' own run."""

    track: TrackConfig = field(default_factory=TrackConfig)
    max_gap_s: float = 5.0
    checkpoint: str | None = None


def sequence_key(frame: Frame) -> str:
    """The sequence a frame belongs to: its scene, log or KITTI tracking sequence ("" where the data says none)."""
    for key in ("scene", "log_id", "sequence", "scene_token"):
        if frame.meta.get(key) is not None:
            return str(frame.meta[key])
    return ""


def frame_time(frame: Frame) -> float:
    """Seconds; KITTI tracking frames count at 10 Hz."""
    if frame.timestamp is not None:
        return float(frame.timestamp)
    if "frame_index" in frame.meta:
        return float(frame.meta["frame_index"]) / KITTI_TRACKING_HZ
    raise DataError("the frame has no timestamp; tracking needs the frames' times", frame.source or None,
                    frame.frame_id)


def sequences(items: list[tuple[str, str, float]], max_gap_s: float) -> list[list[str]]:
    """Frame ids grouped by sequence (key, then time order; split at a clock jump over ``max_gap_s``) from
    (frame id, key, time) triples."""
    out: list[list[str]] = []
    by_key: dict[str, list[tuple[float, str]]] = {}
    for fid, key, t in items:
        by_key.setdefault(key, []).append((t, fid))
    for key in sorted(by_key):
        run: list[str] = []
        last = None
        for t, fid in sorted(by_key[key]):
            if last is not None and t - last > max_gap_s:
                out.append(run)
                run = []
            run.append(fid)
            last = t
        out.append(run)
    return out


def _sequence_frame(frame: Frame, ground_cfg: GroundConfig) -> SequenceFrame:
    if frame.lidar2global is None:
        raise DataError(NO_POSE, frame.source or None, frame.frame_id)
    ground = GroundModel.fit(frame.xyz, ground_cfg)
    keep = ~ground.is_ground(frame.xyz)
    points = frame.xyz[keep].astype(np.float64)
    lags = (frame.points[keep, frame.point_channels.index("time_lag")].astype(np.float64)
            if "time_lag" in frame.point_channels else None)
    return SequenceFrame(frame.frame_id, frame_time(frame), np.asarray(frame.lidar2global, dtype=np.float64), points,
                         ground, frame.cameras, lags)


def run_track(proposals: str | Path, spec: DatasetSpec, out: str | Path, cfg: TrackingConfig | None = None,
              progress: bool = True, overwrite: bool = False) -> dict:
    """Track every sequence of a run; returns the summary (also ``out/summary.json``)."""
    cfg = cfg or TrackingConfig()
    proposals, out = Path(proposals), Path(out)
    check_apart(out, {"PROPOSALS": proposals, "DATA": spec.path, "data root": spec.data_root,
                      "checkpoint": cfg.checkpoint}, "track")
    src_summary = read_run_summary(proposals, "a propose or refine output folder")
    src_cfg = src_summary.get("config", {})
    selector = _recorded(SelectorConfig, src_cfg.get("selector"))
    ground_cfg = _recorded(GroundConfig, src_cfg.get("ground"))
    priors = {k: tuple(v) for k, v in (src_cfg.get("priors") or {}).items()}
    source = read_records(proposals)
    dataset = spec.open()
    known = set(dataset.frame_ids())
    missing = [f for f in source if f not in known]
    if missing:
        raise DataError(f"{len(missing)} frames of the proposals are not in {spec.path} (e.g. {missing[0]}); "
                        "other data or split?", proposals)
    refiner = None
    if cfg.checkpoint:
        from hqov3d.denoiser.refiner import Refiner

        refiner = Refiner(cfg.checkpoint)
    settings = {"track": dataclasses.asdict(cfg.track), "selector": dataclasses.asdict(selector),
                "ground": dataclasses.asdict(ground_cfg), "max_gap_s": cfg.max_gap_s,
                "proposals": src_summary.get("fingerprint"),
                "checkpoint": refiner.meta["fingerprint"] if refiner else None}
    fp = fingerprint(settings)
    frame_ids = sorted(source)
    prepare_output(out, Manifest("track", fp, {"PROPOSALS": proposals, "DATA": spec.path}, frame_ids), overwrite)
    method = f"{src_summary.get('method', '?')}+track" + ("+aca" if refiner else "")
    t0 = time.perf_counter()
    meta = []  # (frame id, sequence key, time): one cheap pass over the frames' metadata
    for fid in tqdm(frame_ids, desc="track: reading poses", disable=not progress, unit="frame"):
        frame = dataset.load_frame(fid)
        if frame.lidar2global is None:
            raise DataError(NO_POSE, frame.source or None, fid)
        meta.append((fid, sequence_key(frame), frame_time(frame)))
    records: dict[str, FrameRecord] = {}
    timing = {"load": 0.0, "tracking": 0.0, "refine": 0.0}
    bar = tqdm(total=len(frame_ids), desc="track", disable=not progress, unit="frame")
    next_id = 0
    for seq in sequences(meta, cfg.max_gap_s):
        done = [read_record(out, f) for f in seq]
        if all(r is not None and r.fingerprint == fp for r in done):
            records.update({r.frame_id: r for r in done})
            next_id = max([next_id] + [p.provenance.get("track_id", -1) + 1 for r in done for p in r.proposals])
            bar.update(len(seq))
            continue
        try:
            next_id = _track_one(seq, source, dataset, out, fp, method, cfg, selector, ground_cfg, priors, refiner,
                                 records, timing, next_id)
        except Exception as exc:  # noqa: BLE001  (one sequence's failure is recorded; the run goes on)
            bug = None if isinstance(exc, DataError) else traceback.format_exc()
            (log.error if bug else log.warning)("track: sequence of %s failed: %s", seq[0], exc)
            for fid in seq:
                rec = FrameRecord(fid, fp, method)
                rec.fail(str(exc), bug)
                rec.write(out)
                records[fid] = rec
        bar.update(len(seq))
    bar.close()
    wall = time.perf_counter() - t0
    summary = write_outputs(out, frame_ids, records, method)
    summary.update(dataset=dataclasses.asdict(spec), fingerprint=fp, settings=settings,
                   proposals_from=str(proposals.resolve()), wall_seconds=wall, sequences=len(sequences(meta,
                                                                                                       cfg.max_gap_s)),
                   tracks=next_id, tracking_ms_per_frame={k: v / max(len(frame_ids), 1) for k, v in timing.items()},
                   config={"classes": src_cfg.get("classes", []), "priors": src_cfg.get("priors", {}),
                           "track": dataclasses.asdict(cfg.track), "selector": dataclasses.asdict(selector),
                           "ground": dataclasses.asdict(ground_cfg)})
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, default=str))
    return summary


def _track_one(seq, source, dataset, out, fp, method, cfg, selector, ground_cfg, priors, refiner, records, timing,
               next_id) -> int:
    """Track one sequence and write its records; returns the next free track id."""
    t = time.perf_counter()
    frames = [dataset.load_frame(f) for f in seq]
    seq_frames = [_sequence_frame(f, ground_cfg) for f in frames]
    timing["load"] += (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    srcs = [source[f] if source[f].ok else None for f in seq]
    names = sorted({p.name for r in srcs if r for p in r.proposals})
    prior_of = {n: np.asarray(size_prior(n, priors)) for n in names}
    tracked, next_id = track_sequence(seq_frames, [r.proposals if r else [] for r in srcs], prior_of, selector,
                                      cfg.track, next_id)
    timing["tracking"] += (time.perf_counter() - t) * 1e3
    for k, (fid, frame) in enumerate(zip(seq, frames)):
        src = source[fid]
        rec = FrameRecord(fid, fp, method, dataset=frame.dataset, detections=src.detections,
                          lidar2global=frame.lidar2global, skipped=src.skipped)
        if not src.ok:
            rec.fail(f"proposals of this frame failed: {src.error}")
        else:
            rec.proposals = tracked[k]
            if refiner is not None and rec.proposals:
                t = time.perf_counter()
                rec.proposals = refined_proposals(refiner, frame, rec.proposals)
                timing["refine"] += (time.perf_counter() - t) * 1e3
        rec.write(out)
        if rec.ok:
            write_native_labels(out, frame, rec)
        records[fid] = read_record(out, fid)
    return next_id


def _recorded(cls, raw: dict | None):
    """The config a propose run recorded (the defaults for a run that recorded none, e.g. a refine run)."""
    return build(cls, raw) if raw else cls()
