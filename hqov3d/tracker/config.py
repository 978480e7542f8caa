"""Settings of track-level pseudo-labels (``hqov3d track``, ``propose --temporal``); beyond the paper, which works
frame by frame."""
from __future__ import annotations

from dataclasses import dataclass

from hqov3d.config import Settings, setting

#: m/s the slower classes of nuScenes, KITTI and Argoverse move at most (a walker, a parked cone).
SLOW_CLASSES: dict[str, float] = {
    "pedestrian": 3.0, "Pedestrian": 3.0, "Person_sitting": 1.0, "PEDESTRIAN": 3.0, "STROLLER": 3.0,
    "WHEELCHAIR": 3.0, "traffic_cone": 1.0, "barrier": 1.0, "ON_ROAD_OBSTACLE": 1.0,
}


@dataclass
class TrackConfig(Settings):
    """How proposals of consecutive frames become tracks, and tracks one box each.

    Attributes:
        gate_m: a detection further than this (BEV, metres) from a track's predicted centre is not that track's,
            plus ``gate_per_m`` x the prior's length (a bus's centre jitters more than a cone's).
        max_speed: m/s a track with one detection may have moved since (its velocity is still unknown);
            ``max_speeds`` per class where it is lower (people walk, cones and barriers stand).
        min_hits: detections before a track is confirmed; unconfirmed detections stay as they were, untracked.
        max_misses: consecutive frames a track may go unseen (out of view, occluded) and still continue.
        moving_speed: m/s of the track's fitted constant velocity above which it is moving (heading from motion);
            ``moving_distance`` the distance it must also cover over the track; a slower track covering
            ``drift_distance`` still takes its positions (not its heading) from the fit.
        window: frames on each side of a frame in its local constant-velocity fit (positions, heading).
        margin_m: points within this of a frame's box are the object's (gathered from every frame).
        max_views: camera views (the best-observed frames' 2D boxes) the reselection scores against.
        keep_dense: a frame whose own box holds at least this many points keeps it (0, the default: every frame
            takes the track's box, one size per track; 100 measured no better on the synthetic scenes and
            Argoverse, BENCHMARKS.md).
        frame_shift: each frame's copy of the track's box may move this far (m; size and heading kept) to fit
            that frame's own returns and 2D box (0: not at all; on Argoverse 0.5 measured better, on the
            synthetic scenes, whose poses are exact, slightly worse: BENCHMARKS.md).
        evidence_weight: share of the track's evidence in a tracked box's score (0: the frame's own score).
        fill_gaps: boxes for the frames a confirmed track was missed in, interpolated, scored ``gap_score`` x the
            track's lowest score.
    """

    gate_m: float = setting(1.5, gt=0.0)
    gate_per_m: float = setting(0.25, ge=0.0)
    max_speed: float = setting(15.0, gt=0.0)
    max_speeds: dict[str, float] = setting(factory=lambda: dict(SLOW_CLASSES), gt=0.0)
    min_hits: int = setting(2, ge=1)
    max_misses: int = setting(2, ge=0)
    moving_speed: float = setting(0.3, ge=0.0)
    moving_distance: float = setting(1.0, ge=0.0)
    drift_distance: float = setting(0.9, ge=0.0)
    window: int = setting(3, ge=1)
    margin_m: float = setting(0.05, gt=0.0)
    max_views: int = setting(6, ge=1)
    keep_dense: int = setting(0, ge=0)
    frame_shift: float = setting(0.5, ge=0.0)
    evidence_weight: float = setting(0.5, ge=0.0, le=1.0)
    fill_gaps: bool = False
    gap_score: float = setting(0.5, ge=0.0, le=1.0)
