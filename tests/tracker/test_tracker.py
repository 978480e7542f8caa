"""Track-level pseudo-labels on hand-built sequences: one size and the true heading per track, an object that leaves
the view and comes back, gap filling, and the association's hysteresis."""
from __future__ import annotations

import numpy as np
import pytest

from hqov3d.errors import ConfigError
from hqov3d.geometry.boxes import transform_boxes
from hqov3d.selector import SelectorConfig
from hqov3d.tracker import Observation, TrackConfig, associate, track_sequence
from hqov3d.tracker.consensus import axial_mean, half_turn, weighted_median
from tests.support.tracker_scenes import sequence

PRIOR = {"car": np.array([4.63, 1.97, 1.74])}
TIMES = np.arange(8) * 0.5


def _global(frames, props):
    """Per frame, the global boxes of its tracked proposals."""
    return [transform_boxes(np.array([p.box for p in ps]).reshape(-1, 7), f.lidar2global)
            for f, ps in zip(frames, props)]


def _angle(a, b):
    return float(np.abs((a - b + np.pi) % (2 * np.pi) - np.pi))


@pytest.mark.parametrize("velocity", [(0.0, 0.0), (6.0 * np.cos(0.4), 6.0 * np.sin(0.4))], ids=["static", "moving"])
def test_one_size_and_the_true_heading(velocity):
    rng = np.random.default_rng(3)
    true = np.array([18.0, 6.0, 0.85, 4.5, 1.9, 1.7, 0.4])  # bottom on the ground (z = 0 in the global frame)
    frames, props, truth = sequence(true, velocity, TIMES, rng)
    out, next_id = track_sequence(frames, props, PRIOR, SelectorConfig(), TrackConfig())
    assert next_id == 1
    boxes = np.concatenate(_global(frames, out))
    assert len(boxes) == len(TIMES)
    assert {p.track.track_id for ps in out for p in ps} == {0}
    assert np.allclose(boxes[:, 3:6], boxes[0, 3:6]), "one size for the track"
    moving = np.hypot(*velocity) > 0
    assert {p.track.track_moving for ps in out for p in ps} == {moving}
    for ps in out:  # the track's velocity, for the results file's velocity and attribute
        assert np.allclose(ps[0].track.velocity, velocity, atol=0.5)
    for box, gt in zip(boxes, truth):
        if moving:  # the motion settles the half-turn the noisy proposals flip
            assert _angle(box[6], gt[6]) < np.radians(5)
        else:
            assert abs(half_turn(box[6] - gt[6])) < np.radians(6)
        assert np.hypot(*(box[:2] - gt[:2])) < 0.5
    own = np.concatenate([transform_boxes(np.array([p.box for p in ps]), f.lidar2global)
                          for f, ps in zip(frames, props)])
    err_own = np.mean([_angle(b[6], g[6]) for b, g in zip(own, truth)])
    err_track = np.mean([_angle(b[6], g[6]) for b, g in zip(boxes, truth)])
    assert err_track < err_own  # the flipped frames are fixed (moving), or at least not made worse


def test_an_object_that_leaves_the_view_and_comes_back_keeps_its_track():
    rng = np.random.default_rng(5)
    true = np.array([15.0, -4.0, 0.85, 4.5, 1.9, 1.7, 0.0])
    seen = {0, 1, 2, 5, 6, 7}  # two frames unseen: within max_misses = 2
    frames, props, _ = sequence(true, (3.0, 0.0), TIMES, rng, seen=seen, flip_every=0)
    out, _ = track_sequence(frames, props, PRIOR, SelectorConfig(), TrackConfig())
    ids = {p.track.track_id for ps in out for p in ps}
    assert len(ids) == 1 and sum(len(ps) for ps in out) == len(seen)
    # away for longer than max_misses: a new track
    out, _ = track_sequence(frames, props, PRIOR, SelectorConfig(), TrackConfig(max_misses=1))
    assert len({p.track.track_id for ps in out for p in ps}) == 2
    # gap filling: the two unseen frames get the track's box, scored lower, marked
    out, _ = track_sequence(frames, props, PRIOR, SelectorConfig(), TrackConfig(fill_gaps=True))
    filled = [(k, p) for k, ps in enumerate(out) for p in ps if p.track.gap_filled]
    assert [k for k, _ in filled] == [3, 4]
    tracked = [p for ps in out for p in ps if not p.track.gap_filled]
    assert all(p.score < min(q.score for q in tracked) for _, p in filled)
    assert all(np.allclose(p.box[3:6], tracked[0].box[3:6]) for _, p in filled)


def test_a_single_detection_is_not_a_track_and_keeps_its_box():
    rng = np.random.default_rng(2)
    true = np.array([15.0, 3.0, 0.85, 4.5, 1.9, 1.7, 0.0])
    frames, props, _ = sequence(true, (0.0, 0.0), TIMES[:3], rng, seen={1})
    out, _ = track_sequence(frames, props, PRIOR, SelectorConfig(), TrackConfig())
    (prop,) = out[1]
    assert np.array_equal(prop.box, props[1][0].box)
    assert prop.track.track_frames == 1 and prop.track.track_id is None
    assert prop.score < props[1][0].score  # no track's evidence behind it


def _obs(frame, x, y, t):
    return Observation(frame, 0, t, np.array([x, y, 0, 4, 2, 1.5, 0]), 0.9, 10.0)


def test_association_follows_two_crossing_lanes_and_gates_far_jumps():
    frames = []
    for k in range(6):
        t = 0.5 * k
        frames.append([_obs(k, 10 * t, 0.0, t), _obs(k, 40 - 10 * t, 3.5, t)])
    tracks = associate(frames, "car", 4.6, TrackConfig())
    assert len(tracks) == 2
    for trk in tracks:
        ys = {o.box[1] for o in trk.observations}
        assert len(ys) == 1 and trk.hits == 6
    # a detection 30 m from the track's prediction starts a (never confirmed) track of its own; the lane-0 track
    # misses that frame and goes on
    frames[3] = [_obs(3, 45.0, 0.0, 1.5), frames[3][1]]
    hits = sorted(t.hits for t in associate(frames, "car", 4.6, TrackConfig()))
    assert hits == [1, 5, 6]


def test_robust_helpers_and_config_checks():
    assert weighted_median(np.array([1.0, 2.0, 100.0]), np.array([1.0, 1.0, 1.0])) == 2.0
    assert weighted_median(np.array([1.0, 2.0, 100.0]), np.array([1.0, 1.0, 5.0])) == 100.0
    assert abs(axial_mean(np.array([0.1, 0.1 + np.pi, 0.1 - np.pi]), np.ones(3)) - 0.1) < 1e-9
    for bad in ({"gate_m": 0}, {"min_hits": 0}, {"evidence_weight": 2}, {"max_speeds": {"car": -1}},
                {"keep_dense": -1}):
        with pytest.raises(ConfigError):
            TrackConfig(**bad)


def test_each_frame_moves_the_track_box_to_its_own_returns_and_2d_box_keeping_size_and_heading():
    from hqov3d.tracker.accumulation import place_in_frames

    rng = np.random.default_rng(11)
    true = np.array([16.0, 2.0, 0.85, 4.5, 1.9, 1.7, 0.3])
    frames, props, truth = sequence(true, (0.0, 0.0), TIMES[:3], rng, points=60, flip_every=0, noise=0.0)
    trk = associate([[Observation(k, 0, f.time, t, 0.8, 10.0)] for k, (f, t) in enumerate(zip(frames, truth))],
                    "car", 4.6, TrackConfig())[0]
    exact = np.array([transform_boxes(t[None], np.linalg.inv(f.lidar2global))[0] for f, t in zip(frames, truth)])
    off = exact.copy()
    off[:, :2] += [0.35, -0.25]  # a track box placed a little wrong in every frame
    placed = place_in_frames(off, trk, frames, [p[0].view for p in props], SelectorConfig(), 0.5)
    np.testing.assert_array_equal(placed[:, 3:], off[:, 3:])  # size and heading are the track's
    before = np.hypot(*(off[:, :2] - exact[:, :2]).T)
    after = np.hypot(*(placed[:, :2] - exact[:, :2]).T)
    assert np.all(after < before) and np.all(after < 0.25)
    assert np.all(np.hypot(*(placed[:, :2] - off[:, :2]).T) <= 0.5 + 1e-9)  # never beyond frame_shift
