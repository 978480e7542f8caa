"""Object Localizer: geometry scores, box fitting, ground removal and the cluster merge of Algorithm 1."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hqov3d.geometry.boxes import box_corners, points_in_boxes
from hqov3d.geometry.iou import bev_iou
from hqov3d.localizer import GroundModel, LocalizerConfig, fit_box, geometry_scores, localize
from tests.support.scenes import CAMERA, road_points, surface_points


def test_geometry_score_prefers_the_box_centre_and_near_points():
    box2d = np.array([100.0, 100.0, 200.0, 300.0])
    uv = np.array([[150.0, 200.0], [150.0, 200.0], [100.0, 100.0]])
    s = geometry_scores(uv, np.array([10.0, 30.0, 30.0]), box2d)
    assert s[0] == pytest.approx(1.0) and s[2] == pytest.approx(0.0) and 0 < s[1] < 1


@settings(max_examples=40, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(1.0, 8.0), st.floats(0.5, 3.0), st.integers(0, 1000))
def test_fit_box_recovers_a_rectangle(yaw, length, width, seed):
    if width > length:
        length, width = width, length
    rng = np.random.default_rng(seed)
    truth = np.array([3.0, -2.0, 0.5, length, width, 1.5, yaw])
    local = rng.uniform(-0.5, 0.5, (400, 3)) * truth[3:6]
    local[:100, 0] = -0.5 * length  # make sure the extremes are sampled
    local[100:200, 0] = 0.5 * length
    local[200:300, 1] = -0.5 * width
    local[300:, 1] = 0.5 * width
    c, s = np.cos(yaw), np.sin(yaw)
    pts = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1) + truth[:3]
    box = fit_box(pts)
    assert bev_iou(box[None], truth[None])[0, 0] > 0.95
    assert points_in_boxes(pts, box[None], margin=1e-6).all()


def test_fit_box_degenerate_clusters():
    one = fit_box(np.array([[1.0, 2.0, 3.0]]))
    np.testing.assert_allclose(one[:6], [1, 2, 3, 0.1, 0.1, 0.1])
    line = fit_box(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]]))
    assert line[3] == pytest.approx(4.0) and line[4] == pytest.approx(0.1)
    with pytest.raises(ValueError):
        fit_box(np.zeros((0, 3)))


def test_ground_follows_a_sloped_road_and_keeps_objects():
    rng = np.random.default_rng(0)
    road = road_points(rng)
    car = np.array([12.0, 5.0, 0.0, 4.5, 1.9, 1.5, 0.3])
    car[2] = -1.8 + 0.03 * 12.0 + 0.2 + 0.75  # 20 cm clearance under the body
    body = box_corners(car[None])[0]
    car_pts = body.min(0) + rng.uniform(0, 1, (600, 3)) * (body.max(0) - body.min(0))
    car_pts = car_pts[points_in_boxes(car_pts, car[None])[:, 0]]
    road = road[~points_in_boxes(road, car[None] + [0, 0, -1, 0, 0, 3, 0])[:, 0]]  # the car hides the road below
    ground = GroundModel.fit(np.concatenate([road, car_pts]))
    assert ground.is_ground(road).mean() > 0.99
    assert ground.is_ground(car_pts).mean() < 0.05
    under = ground.ground_z(car[None, :2])[0]
    assert under == pytest.approx(-1.8 + 0.03 * 12.0, abs=0.12)


def test_merge_joins_an_objects_parts_but_not_the_background():
    rng = np.random.default_rng(3)
    truck = np.array([20.0, 1.0, 0.0, 6.9, 2.5, 2.8, 0.0])
    pts = surface_points(truck, rng)
    # a gap splits the truck's points in two clusters (a dark stripe the LiDAR misses)
    local_y = pts[:, 1] - truck[1]
    pts = pts[np.abs(local_y) > 0.35]
    wall = np.column_stack([np.full(200, 45.0), rng.uniform(-3, 5, 200), rng.uniform(-1, 3, 200)])
    cloud = np.concatenate([pts, wall])
    proj = CAMERA.project_points(cloud)
    box2d = CAMERA.project_boxes(truck[None])[0][0]
    inside = proj.in_image & (proj.uv[:, 0] >= box2d[0]) & (proj.uv[:, 0] <= box2d[2]) & \
        (proj.uv[:, 1] >= box2d[1]) & (proj.uv[:, 1] <= box2d[3])
    prior = np.array([6.93, 2.51, 2.84])
    loc = localize(cloud[inside], proj.uv[inside], box2d, CAMERA, prior, LocalizerConfig()).localized
    assert loc.merged >= 2 and loc.clusters >= 3
    assert (loc.points[:, 0] < 30).all(), "the wall behind stays out"
    alone = localize(cloud[inside], proj.uv[inside], box2d, CAMERA, prior, LocalizerConfig(merge=False)).localized
    assert alone.merged == 1 and len(alone.points) < len(loc.points)
    assert loc.s_iou > alone.s_iou
    assert localize(np.zeros((0, 3)), np.zeros((0, 2)), box2d, CAMERA, prior, LocalizerConfig()) is None


def test_every_seed_is_placed_and_the_best_box_wins_over_a_heavier_background():
    """A motorcycle 12 m ahead whose 2D box also frames a wall 17 m away: the wall's cluster holds more points and
    more geometry score, so it seeds first, and a motorcycle-sized box on it still projects onto the 2D box with
    IoU above 0.3. The earlier rule (``stop_iou = 0.3``) kept that box; placing every seed finds the motorcycle."""
    from hqov3d.localizer.ground import GroundModel
    from hqov3d.selector import SelectorConfig, select

    rng = np.random.default_rng(5)
    moto = np.array([12.0, 0.5, -1.8 + 0.7, 2.1, 0.8, 1.4, 1.2])
    bike = surface_points(moto, rng, 25)
    box2d = CAMERA.project_boxes(moto[None])[0][0]
    # the wall's returns fill the 2D box's frustum at 17 m, on a 0.1 m grid (one DBSCAN cluster)
    yy, zz = np.meshgrid(np.arange(-0.8, 2.2, 0.1), np.arange(-1.6, 1.3, 0.1))
    wall = np.column_stack([np.full(yy.size, 17.0), yy.ravel(), zz.ravel()])
    cloud = np.concatenate([bike, wall])
    ground = GroundModel.fit(np.concatenate([road_points(rng, slope=0.0), cloud]))
    proj = CAMERA.project_points(cloud)
    inside = proj.in_image & (proj.uv[:, 0] >= box2d[0]) & (proj.uv[:, 0] <= box2d[2]) & \
        (proj.uv[:, 1] >= box2d[1]) & (proj.uv[:, 1] <= box2d[3])
    assert inside[len(bike):].sum() > 3 * inside[: len(bike)].sum()
    prior = np.array([2.11, 0.77, 1.47])
    cfg = SelectorConfig(refine=False)

    def place(loc):
        sel = select(loc.points, loc.box, [(box2d, CAMERA)], prior, ground, cfg)
        return sel.box, sel.s_total, sel.s_iou, {}

    args = (cloud[inside], proj.uv[inside], box2d, CAMERA, prior)
    first = localize(*args, LocalizerConfig(stop_iou=0.3), place)
    every = localize(*args, LocalizerConfig(), place)
    assert first.seed == 0 and first.box[0] > 15, "the earlier rule stops at the wall"
    assert every.seed > 0 and every.rank > first.rank
    assert bev_iou(every.box[None], moto[None])[0, 0] > 0.3
