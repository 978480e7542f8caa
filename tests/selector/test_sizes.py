"""Class sizes from the data: which instances count as well observed, per dimension, and how their sizes make a
class's (a weighted log-median shrunk towards the start, bounded by physical sense)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hqov3d.config import build
from hqov3d.data.class_size import ClassSize
from hqov3d.pipeline.size_measurement import _capped, sample
from hqov3d.pipeline.sizes import read_sizes, write_sizes
from hqov3d.selector.sizes import (
    SIZE_BOUNDS,
    SizeConfig,
    SizeObservation,
    clamp,
    estimate,
    observation,
    spans,
)

CFG = SizeConfig()
IMAGE = (1242, 375)


def _side_points(box: np.ndarray, long_face: bool, short_face: bool, n: int = 40) -> np.ndarray:
    """Returns on the faces of ``box`` nearest the origin: its long side and / or its short side."""
    x, y, _, length, width, height, yaw = box
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.linspace(-0.5, 0.5, n)
    pts = []
    if long_face:
        pts.append(np.c_[t * length, np.full(n, -width / 2)])
    if short_face:
        pts.append(np.c_[np.full(n, -length / 2), t * width])
    local = np.concatenate(pts)
    world = np.c_[x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1],
                  np.linspace(-height / 2, height / 2, len(local))]
    return world


@pytest.mark.parametrize("long_face, short_face", [(True, True), (True, False), (False, True)])
def test_a_dimension_is_observed_where_the_returns_span_it(long_face, short_face):
    box = np.array([15.0, 3.0, 0.0, 4.5, 1.8, 1.6, 0.3])
    obs = observation(box, 0.8, _side_points(box, long_face, short_face), np.array([100, 100, 300, 250]), IMAGE, CFG)
    assert obs is not None
    assert obs.observed.tolist() == [long_face, short_face, True]
    assert obs.footprint == (long_face and short_face)
    np.testing.assert_allclose(obs.size, [4.5, 1.8, 1.6])


def test_a_box_wider_than_long_reports_its_long_side_first():
    box = np.array([10.0, 0.0, 0.0, 0.6, 2.5, 1.0, 0.0])  # a barrier: its length is the short side
    assert spans(box, _side_points(box, True, False)) == pytest.approx((0.0, 1.0), abs=1e-9)


@pytest.mark.parametrize("change, why", [
    ({"s_iou": 0.3}, "projection off the 2D box"),
    ({"points": 5}, "too few returns"),
    ({"box2d": np.array([0.0, 100, 200, 250])}, "cut by the image border"),
    ({"box2d": np.array([100.0, 100, 110, 110])}, "2D box too small"),
    ({"box": np.array([90.0, 0.0, 0.0, 4.5, 1.8, 1.6, 0.3])}, "beyond max_range"),
])
def test_poorly_observed_instances_are_left_out(change, why):
    box = change.get("box", np.array([15.0, 3.0, 0.0, 4.5, 1.8, 1.6, 0.3]))
    points = _side_points(box, True, True)[: change.get("points", 80)]
    assert observation(box, change.get("s_iou", 0.8), points, change.get("box2d", np.array([100, 100, 300, 250])),
                       IMAGE, CFG) is None, why


def _obs(size, observed=(True, True, True), weight=100.0) -> SizeObservation:
    return SizeObservation(np.array(size, dtype=np.float64), weight, np.array(observed))


def test_estimate_is_the_weighted_log_median_shrunk_towards_the_start():
    observations = [_obs([4.0, 1.8, 1.5])] * 8
    est = estimate(observations, np.array([2.8, 1.26, 1.05]), CFG)
    expected = np.exp((8 * np.log([4.0, 1.8, 1.5]) + CFG.strength * np.log([2.8, 1.26, 1.05])) / (8 + CFG.strength))
    np.testing.assert_allclose(est.size, expected, atol=5e-5)  # kept to 0.1 mm
    assert est.source == "data" and est.instances == 8 and est.start == pytest.approx((2.8, 1.26, 1.05))
    alone = estimate(observations, None, CFG)
    np.testing.assert_allclose(alone.size, [4.0, 1.8, 1.5])
    assert alone.start is None


def test_estimate_ignores_outliers_and_weighs_by_returns():
    observations = [_obs([4.0, 1.8, 1.5], weight=200)] * 5 + [_obs([12.0, 4.0, 4.0], weight=10)] * 4
    np.testing.assert_allclose(estimate(observations, None, CFG).size, [4.0, 1.8, 1.5])


def test_a_dimension_nobody_observed_keeps_the_start_or_the_fallback():
    observations = [_obs([4.0, 1.8, 1.5], observed=(False, True, True))] * 6
    est = estimate(observations, np.array([3.0, 1.5, 1.4]), SizeConfig(strength=0.0))
    np.testing.assert_allclose(est.size, [3.0, 1.8, 1.5])
    est = estimate(observations, None, CFG, fallback=np.array([4.4, 1.0, 1.0]))
    np.testing.assert_allclose(est.size, [4.4, 1.8, 1.5])


def test_no_observation_keeps_the_start_and_says_so():
    est = estimate([], np.array([0.5, 2.5, 1.0]), CFG, "user")
    assert est.size == (0.5, 2.5, 1.0) and est.source == "user" and est.instances == 0
    assert estimate([], None, CFG).source == "none"


def test_the_start_orientation_is_kept():
    """A barrier's prior is wider than long, so is its estimate (the yaw convention of the class)."""
    observations = [_obs([2.2, 0.5, 1.0])] * 10
    est = estimate(observations, np.array([0.5, 2.5, 1.0]), SizeConfig(strength=0.0))
    np.testing.assert_allclose(est.size, [0.5, 2.2, 1.0])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(0.01, 100.0), st.floats(0.01, 100.0), st.floats(0.01, 100.0)), min_size=1,
                max_size=12))
def test_estimates_stay_within_physical_bounds_and_ignore_order(sizes):
    observations = [_obs(s) for s in sizes]
    est = estimate(observations, None, CFG)
    for v, (lo, hi) in zip(sorted(est.size[:2], reverse=True) + [est.size[2]], SIZE_BOUNDS):
        assert lo <= v <= hi
    assert estimate(observations[::-1], None, CFG).size == est.size


def test_clamp_and_class_size_json():
    np.testing.assert_allclose(clamp(np.array([40.0, 0.01, 2.0])), [25.0, 0.1, 2.0])
    size = ClassSize((4.0, 1.8, 1.5), "data", 12, (3.9, 1.6, 1.5), (0.1, 0.05, 0.02))
    assert ClassSize.from_json(size.to_json()) == size


def test_sizes_config_is_checked():
    with pytest.raises(ValueError, match="mode"):
        build(SizeConfig, {"mode": "learned"})
    with pytest.raises(ValueError, match="min_span"):
        build(SizeConfig, {"min_span": 1.5})


def test_sample_spreads_over_the_run_and_the_cap_over_the_frames():
    assert sample(list("abcdefghij"), 4) == ["a", "d", "g", "j"]
    assert sample(list("abc"), 10) == ["a", "b", "c"]

    class _Det:
        def __init__(self, cls):
            self.class_name = cls

    class _Input:
        def __init__(self, dets):
            self.detections = dets

    inputs = [_Input([_Det("car"), _Det("car"), _Det("bin")]) for _ in range(10)]
    _capped(inputs, 5)
    per_frame = [sum(d.class_name == "car" for d in i.detections) for i in inputs]
    assert sum(per_frame) == 5 and per_frame[0] >= 1 and per_frame[-1] >= 1  # spread, first and last frame in
    assert sum(d.class_name == "bin" for i in inputs for d in i.detections) == 5


def test_sizes_file_is_read_back_only_for_the_same_run(tmp_path):
    sizes = {"bin": ClassSize((0.6, 0.5, 1.0), "data", 7)}
    write_sizes(tmp_path, "fp1", sizes, {"frames": 3})
    assert read_sizes(tmp_path, "fp1") == sizes
    assert read_sizes(tmp_path, "fp2") is None
    (tmp_path / "sizes.json").write_text("{truncated")
    assert read_sizes(tmp_path, "fp1") is None
