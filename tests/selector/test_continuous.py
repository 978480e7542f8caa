"""The continuous fit after the selector's lattice: its terms on hand-computed boxes, and the search itself."""
from __future__ import annotations

import numpy as np
import pytest

from hqov3d.geometry.iou import bev_iou
from hqov3d.localizer import GroundModel, fit_box
from hqov3d.selector import ContinuousFitConfig, SelectorConfig, select
from hqov3d.selector.continuous import fit_continuous, subsample
from hqov3d.selector.fit_terms import fit_terms, ray_lengths_inside
from tests.support.scenes import CAMERA, road_points, surface_points

# An axis-aligned 4 x 2 x 2 box 10 m ahead of the sensor: x in [8, 12], y in [-1, 1], z in [-2, 0].
BOX = np.array([[10.0, 0.0, -1.0, 4.0, 2.0, 2.0, 0.0]])


def test_a_ray_counts_only_where_the_sensor_saw_through_the_box():
    pts = np.array([[20.0, 0.0, -1.0],    # behind the box: its ray crosses the whole 4 m
                    [10.0, 0.0, -1.0],    # ends inside: the return is on the object, no free space claimed
                    [20.0, 5.0, -1.0],    # misses the box in bird's-eye view
                    [20.0, 0.0, 3.0]])    # passes above it
    lengths = ray_lengths_inside(pts, BOX, np.zeros(3))
    assert lengths.shape == (1, 4)
    expected = 4.0 * np.sqrt(20.0 ** 2 + 1.0) / 20.0  # the box's 4 m along x, on a ray that drops 1 m in 20
    np.testing.assert_allclose(lengths[0], [expected, 0.0, 0.0, 0.0], atol=1e-9)


def test_edge_term_is_zero_on_the_visible_faces_and_grows_behind_them():
    on_near_face = np.array([[8.0, 0.3, -1.0], [8.0, -0.6, -1.5]])  # x = 8 is the face the sensor sees
    deep = np.array([[10.0, 0.0, -1.0]])  # 2 m behind the near face, 1 m from the side faces (not seen: |y| < 1)
    w = np.full(2, 0.5)
    s_pts, free, edge = fit_terms(on_near_face, w, BOX, np.zeros(3), 0.0, 0.5)
    assert s_pts[0] == pytest.approx(1.0) and free[0] == 0.0 and edge[0] == pytest.approx(0.0)
    s_pts, _, edge = fit_terms(deep, np.ones(1), BOX, np.zeros(3), 0.0, 0.5)
    assert s_pts[0] == 1.0 and edge[0] == pytest.approx(1.0)  # 2 m, capped at 0.5 m, over the cap
    _, _, edge = fit_terms(np.array([[8.2, 0.0, -1.0]]), np.ones(1), BOX, np.zeros(3), 0.0, 0.5)
    assert edge[0] == pytest.approx(0.2 / 0.5)


def test_subsample_keeps_the_spread_and_weights_sum_to_one():
    pts = np.arange(3000, dtype=float)[:, None].repeat(3, 1)
    kept, w = subsample(pts, 100)
    assert len(kept) == 100 and w.sum() == pytest.approx(1.0)
    assert kept[0, 0] == 0 and kept[-1, 0] >= 2900
    kept, w = subsample(pts[:10], 100)
    assert len(kept) == 10 and np.allclose(w, 0.1)


def _car_scene(yaw=0.31, seed=0):
    car = np.array([14.0, 4.0, -1.8 + 0.8, 4.4, 1.8, 1.6, yaw])
    rng = np.random.default_rng(seed)
    pts = surface_points(car, rng, 300)
    ground = GroundModel.fit(np.concatenate([road_points(rng, slope=0.0), pts]))
    return car, pts, ground


def test_fit_never_rates_its_box_below_the_lattice_and_stays_in_bounds():
    car, pts, ground = _car_scene()
    prior = np.array([4.63, 1.97, 1.74])
    box2d = CAMERA.project_boxes(car[None])[0][0]
    lattice = select(pts, fit_box(pts), [(box2d, CAMERA)], prior, ground, SelectorConfig(), refine=False)
    cfg = ContinuousFitConfig()
    fit = fit_continuous(pts, lattice.starts, [(box2d, CAMERA)], prior, ground, 0.5, 0.05, cfg)
    assert fit.objective >= fit.start_objective
    lo, hi = prior * cfg.size_range[0], prior * cfg.size_range[1]
    assert np.all(fit.box[3:6] >= lo - 1e-9) and np.all(fit.box[3:6] <= hi + 1e-9)
    starts = lattice.starts[: cfg.starts]
    near = np.linalg.norm(fit.box[:2] - starts[:, :2], axis=1) <= cfg.max_shift + 1e-9
    assert near.any()
    # the bottom sits at the ground height under the start it was searched around
    floors = ground.ground_z(starts[:, :2])
    assert np.isclose(fit.box[2] - fit.box[5] / 2, floors[near], atol=1e-9).any()
    again = fit_continuous(pts, lattice.starts, [(box2d, CAMERA)], prior, ground, 0.5, 0.05, cfg)
    np.testing.assert_array_equal(fit.box, again.box)  # seeded: one frame, one box


def test_fit_places_cars_better_than_the_lattice():
    """Eight cars at random yaws, 4.4 x 1.8 x 1.6 m against a 4.63 x 1.97 x 1.74 prior: the lattice can only offer
    the prior's size scaled and its 24 yaws; the fit moves both."""
    prior = np.array([4.63, 1.97, 1.74])
    lattice, fitted = [], []
    for seed in range(8):
        car, pts, ground = _car_scene(np.random.default_rng(100 + seed).uniform(-np.pi, np.pi), seed)
        views = [(CAMERA.project_boxes(car[None])[0][0], CAMERA)]
        a = select(pts, fit_box(pts), views, prior, ground, SelectorConfig(), refine=False)
        b = select(pts, fit_box(pts), views, prior, ground, SelectorConfig())
        assert b.fit_gain is not None and b.fit_gain >= 0
        lattice.append(bev_iou(a.box[None], car[None])[0, 0])
        fitted.append(bev_iou(b.box[None], car[None])[0, 0])
    assert np.mean(fitted) > np.mean(lattice) + 0.02 and min(fitted) > 0.8


def test_refine_switch_and_config_checks():
    car, pts, ground = _car_scene()
    prior = np.array([4.63, 1.97, 1.74])
    box2d = CAMERA.project_boxes(car[None])[0][0]
    off = select(pts, fit_box(pts), [(box2d, CAMERA)], prior, ground, SelectorConfig(refine=False))
    assert off.fit_gain is None
    with pytest.raises(ValueError, match="size_range"):
        ContinuousFitConfig(size_range=(1.1, 1.2))
    with pytest.raises(ValueError, match="population"):
        ContinuousFitConfig(population=0)
    with pytest.raises(ValueError, match="start box"):
        fit_continuous(pts, np.zeros((0, 7)), [(box2d, CAMERA)], prior, ground, 0.5, 0.05, ContinuousFitConfig())


def test_fitting_a_frames_objects_together_gives_each_the_box_it_gets_alone():
    from hqov3d.selector.continuous import FitProblem, fit_many

    prior = np.array([4.63, 1.97, 1.74])
    problems, grounds = [], []
    for seed, n in ((1, 300), (2, 40), (3, 7)):  # clouds padded to different lengths
        car, pts, ground = _car_scene(0.4 * seed, seed)
        pts = pts[:n]
        views = [(CAMERA.project_boxes(car[None])[0][0], CAMERA)]
        lattice = select(pts, fit_box(pts), views, prior, ground, SelectorConfig(), refine=False)
        problems.append(FitProblem(pts, lattice.starts, views, prior))
        grounds.append(ground)
    ground = grounds[0]  # one frame, one ground model
    cfg = ContinuousFitConfig()
    together = fit_many(problems, ground, 0.5, 0.05, cfg)
    for prob, res in zip(problems, together, strict=True):
        alone = fit_continuous(prob.points, prob.starts, prob.views, prob.prior, ground, 0.5, 0.05, cfg)
        np.testing.assert_array_equal(res.box, alone.box)
        assert res.objective == alone.objective
    reordered = fit_many(problems[::-1], ground, 0.5, 0.05, cfg)
    for a, b in zip(together, reordered[::-1], strict=True):
        np.testing.assert_array_equal(a.box, b.box)


def test_fit_config_and_inputs_are_checked():
    for bad in ({"elite": 17}, {"population": 1}, {"cap": 0.0}, {"max_shift": -1.0}, {"sigma_xy": -0.1},
                {"edge_length": -3.0}, {"iterations": -1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ContinuousFitConfig(**bad)
    car, pts, ground = _car_scene()
    with pytest.raises(ValueError, match="view"):
        fit_continuous(pts, car[None], [], np.array([4.63, 1.97, 1.74]), ground, 0.5, 0.05, ContinuousFitConfig())


def test_an_object_seen_by_two_cameras_gets_the_same_box_alone_and_in_a_batch():
    from hqov3d.geometry.camera import Camera
    from hqov3d.selector.continuous import FitProblem, fit_many

    side = Camera("SIDE", CAMERA.intrinsics, CAMERA.lidar2cam @ np.array(
        [[np.cos(0.5), np.sin(0.5), 0, 0], [-np.sin(0.5), np.cos(0.5), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]),
        CAMERA.image_size)
    prior = np.array([4.63, 1.97, 1.74])
    problems = []
    for seed, cams in ((4, (side, CAMERA)), (5, (CAMERA, side)), (6, (CAMERA,))):
        car, pts, ground = _car_scene(0.3 * seed, seed)
        views = [(cam.project_boxes(car[None])[0][0], cam) for cam in cams]
        lattice = select(pts, fit_box(pts), views, prior, ground, SelectorConfig(), refine=False)
        problems.append(FitProblem(pts, lattice.starts, views, prior))
    together = fit_many(problems, ground, 0.5, 0.05, ContinuousFitConfig())
    for prob, res in zip(problems, together, strict=True):
        alone = fit_many([prob], ground, 0.5, 0.05, ContinuousFitConfig())[0]
        np.testing.assert_array_equal(res.box, alone.box)
        assert res.s_iou == alone.s_iou
