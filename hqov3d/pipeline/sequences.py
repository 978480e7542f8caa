"""A run's frames as sequences for ``track``: which scene, log or KITTI tracking sequence a frame belongs to, its
time, the grouping (split at clock and ego jumps) and each frame's :class:`~hqov3d.tracker.SequenceFrame`."""
from __future__ import annotations

from collections import Counter

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.errors import DataError
from hqov3d.localizer import GroundConfig, split_ground
from hqov3d.tracker import SequenceFrame

KITTI_TRACKING_HZ = 10.0
MAX_EGO_SPEED = 40.0  # m/s: consecutive frames further apart than this (+ EGO_SLACK_M) are not one drive
EGO_SLACK_M = 5.0
NO_POSE = "the frame has no global pose (ego pose); tracking needs one for every frame (KITTI tracking: an oxts file)"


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


def sequences(items: list[tuple], max_gap_s: float, max_ego_speed: float = MAX_EGO_SPEED) -> list[list[str]]:
    """Frame ids grouped by sequence from (frame id, key, time[, (2,) ego position]) tuples: by key, then in time
    order, split where the clock jumps more than ``max_gap_s`` or the ego would have moved faster than
    ``max_ego_speed`` (data without scene names: two logs recorded at once must not interleave)."""
    out: list[list[str]] = []
    by_key: dict[str, list[tuple]] = {}
    for item in items:
        fid, key, t = item[:3]
        by_key.setdefault(key, []).append((t, fid, item[3] if len(item) > 3 else None))
    for key in sorted(by_key):
        run: list[str] = []
        last = None
        for t, fid, pos in sorted(by_key[key], key=lambda x: (x[0], x[1])):
            if last is not None:
                dt = t - last[0]
                jump = pos is not None and last[1] is not None and \
                    np.hypot(*(np.asarray(pos) - last[1])) > max_ego_speed * dt + EGO_SLACK_M
                if dt > max_gap_s or jump:
                    out.append(run)
                    run = []
            run.append(fid)
            last = (t, None if pos is None else np.asarray(pos, dtype=np.float64))
        out.append(run)
    return out


def sequence_frame(frame: Frame, ground_cfg: GroundConfig) -> SequenceFrame:
    if frame.lidar2global is None:
        raise DataError(NO_POSE, frame.source or None, frame.frame_id)
    ground, keep = split_ground(frame.xyz, ground_cfg)
    points = frame.xyz[keep].astype(np.float64)
    lags = (frame.points[keep, frame.point_channels.index("time_lag")].astype(np.float64)
            if "time_lag" in frame.point_channels else None)
    return SequenceFrame(frame.frame_id, frame_time(frame), np.asarray(frame.lidar2global, dtype=np.float64), points,
                         ground, frame.cameras, lags)


def named_sequences(meta: list[tuple[str, str, float]], max_gap_s: float) -> list[tuple[str, list[str]]]:
    """(name, frame ids) of each sequence: its key (``seq`` where the data has none), ``~<part>`` where a clock
    jump split it."""
    groups = sequences(meta, max_gap_s)
    key_of = {m[0]: m[1] for m in meta}
    keys = [key_of[seq[0]] or "seq" for seq in groups]
    parts, seen = Counter(keys), Counter()
    named = []
    for key, seq in zip(keys, groups):
        seen[key] += 1
        named.append((key if parts[key] == 1 else f"{key}~{seen[key]}", seq))
    return named
