"""One sequence's proposals -> tracked proposals: association per class, consensus and reselection per confirmed
track, every frame's box from the track, the track's evidence in the score, and (optionally) the frames a track
was missed in filled."""
from __future__ import annotations

import dataclasses

import numpy as np

from hqov3d.data.evidence import TrackInfo
from hqov3d.data.records import Proposal
from hqov3d.geometry.boxes import transform_boxes
from hqov3d.geometry.iou import bev_iou
from hqov3d.selector import SelectorConfig
from hqov3d.tracker.accumulation import SequenceFrame, object_pose, place_in_frames, reselect
from hqov3d.tracker.association import Observation, Track, associate
from hqov3d.tracker.config import TrackConfig
from hqov3d.tracker.consensus import TrackModel, track_model


def _evidence_points(prop: Proposal) -> int:
    """The LiDAR points in a proposal's box (at least 1: a box without the count still weighs)."""
    n = prop.evidence.points_in_box if prop.evidence is not None else None
    return max(1, int(n)) if n is not None else 1


def observations(frames: list[SequenceFrame], proposals: list[list[Proposal]], name: str) -> list[list[Observation]]:
    """Per frame, its proposals of class ``name`` as observations in the global frame (weight: points x score)."""
    out = []
    for k, (frame, props) in enumerate(zip(frames, proposals)):
        idx = [i for i, p in enumerate(props) if p.name == name]
        boxes = transform_boxes(np.array([props[i].box for i in idx]).reshape(-1, 7), frame.lidar2global)
        out.append([Observation(k, i, frame.time, b, props[i].score, _evidence_points(props[i]) * props[i].score)
                    for i, b in zip(idx, boxes)])
    return out


def evidence(scores: np.ndarray, hits: int, consistency: float) -> float:
    """A track's evidence in [0, 1]: its mean score, discounted for a short track and for frames whose own boxes
    disagree with the track's (``consistency``: their mean BEV IoU with it)."""
    return float(scores.mean() * (1 - np.exp(-hits / 3)) * (0.5 + 0.5 * consistency))


def track_sequence(frames: list[SequenceFrame], proposals: list[list[Proposal]], priors: dict[str, np.ndarray],
                   selector: SelectorConfig, cfg: TrackConfig, first_id: int = 0
                   ) -> tuple[list[list[Proposal]], int]:
    """Tracked proposals of every frame of one sequence (frames in time order) and the next free track id.

    Each frame keeps its proposals in their order, each with the box of its track in that frame and its
    :class:`~hqov3d.data.evidence.TrackInfo` (id, frames, motion, the frame's own box and score); a detection no
    track confirmed keeps its box. Filled gaps are appended (``gap_filled``). A sequence of one frame comes back as
    it is.
    """
    out = [[p.copy() for p in props] for props in proposals]
    if len(frames) < 2:  # nothing to track: the boxes and their scores stay as they are
        return out, first_id
    next_id = first_id
    for name in sorted(priors):
        tracks = associate(observations(frames, proposals, name), name, float(priors[name][0]), cfg, next_id)
        next_id += len(tracks)
        for trk in tracks:
            if trk.hits < cfg.min_hits:
                obs = trk.observations[0]
                prop = out[obs.frame][obs.index]
                prop.track = dataclasses.replace(prop.track or TrackInfo(), track_frames=1, score_frame=prop.score)
                prop.score = (1 - cfg.evidence_weight) * prop.score + cfg.evidence_weight * evidence(
                    np.array([prop.score]), 1, 1.0)
                continue
            _apply_track(trk, frames, proposals, out, priors[name], selector, cfg)
    return out, next_id


def _apply_track(trk: Track, frames: list[SequenceFrame], proposals: list[list[Proposal]], out: list[list[Proposal]],
                 prior: np.ndarray, selector: SelectorConfig, cfg: TrackConfig) -> None:
    model: TrackModel = track_model(trk, cfg)
    poses = [object_pose(model.pose(o.time), frames[o.frame].lidar2global) for o in trk.observations]
    views = [proposals[o.frame][o.index].view for o in trk.observations]
    local, info = reselect(trk, model, poses, frames, views, prior, selector, cfg)
    boxes = np.array([transform_boxes(local[None], pose)[0] for pose in poses])
    if cfg.frame_shift > 0:
        boxes = place_in_frames(boxes, trk, frames, views, selector, cfg.frame_shift)
    own = np.array([proposals[o.frame][o.index].box for o in trk.observations])
    agree = np.array([bev_iou(a[None], b[None])[0, 0] for a, b in zip(own, boxes)])
    scores = np.array([o.score for o in trk.observations])
    track_evidence = evidence(scores, trk.hits, float(agree.mean()))
    shared = dataclasses.replace(info, track_id=trk.track_id, track_frames=trk.hits, track_moving=model.moving,
                                 track_speed=round(model.speed, 3))
    for o, box, iou in zip(trk.observations, boxes, agree):
        prop = out[o.frame][o.index]
        points = prop.evidence.points_in_box if prop.evidence is not None else None
        dense = 0 < cfg.keep_dense <= int(points or 0)
        prop.track = _merged(prop.track, shared, box_frame=prop.box.tolist(), score_frame=prop.score,
                             track_agreement=float(iou), kept_frame_box=dense, velocity=_velocity(model, o.time))
        if not dense:
            prop.box = box
        prop.score = (1 - cfg.evidence_weight) * prop.score + cfg.evidence_weight * track_evidence
    if not cfg.fill_gaps:
        return
    seen = {o.frame for o in trk.observations}
    first, last = trk.observations[0].frame, trk.observations[-1].frame
    low = float(min(p.score for p in (out[o.frame][o.index] for o in trk.observations)))
    for k in range(first + 1, last):
        if k in seen:
            continue
        pose = object_pose(model.pose(frames[k].time), frames[k].lidar2global)
        box = transform_boxes(local[None], pose)[0]
        out[k].append(Proposal(box, trk.name, cfg.gap_score * low, track=dataclasses.replace(
            shared, gap_filled=True, velocity=_velocity(model, frames[k].time))))


def _merged(old: TrackInfo | None, new: TrackInfo, **fields) -> TrackInfo:
    """``old`` (a track of an earlier tracking of these boxes) with every field ``new`` and ``fields`` set."""
    if old is None:
        return dataclasses.replace(new, **fields)
    given = {k: v for k, v in dataclasses.asdict(new).items() if v is not None}
    return dataclasses.replace(old, **given, **fields)


def _velocity(model: TrackModel, time: float) -> list[float]:
    """The track's global (vx, vy) at ``time`` as the record keeps it (m/s, 3 decimals)."""
    return [round(float(v), 3) for v in model.velocity(time)]
