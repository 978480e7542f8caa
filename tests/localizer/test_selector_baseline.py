"""Proposal Selector and the `baseline-ray` variant of Find n' Propagate on a box whose near faces the LiDAR sees."""
from __future__ import annotations

import numpy as np

from hqov3d.baseline import BaselineConfig, ray_search
from hqov3d.geometry.iou import bev_iou
from hqov3d.localizer import GroundModel, fit_box
from hqov3d.selector import SelectorConfig, candidate_boxes, select
from tests.support.scenes import CAMERA, road_points, surface_points

CAR = np.array([15.0, 3.0, -1.8 + 0.8, 4.6, 1.9, 1.6, 0.4])
PRIOR = np.array([4.63, 1.97, 1.74])


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    pts = surface_points(CAR, rng, 250)
    ground = GroundModel.fit(np.concatenate([road_points(rng, slope=0.0), pts]))
    return pts, ground


def test_candidates_rest_on_the_ground_and_cover_the_points():
    pts, ground = _scene()
    cands = candidate_boxes(pts, fit_box(pts), PRIOR, np.zeros(3), ground, SelectorConfig())
    assert cands.shape == (25 * 3 * 3, 7)
    np.testing.assert_allclose(cands[:, 2] - cands[:, 5] / 2, -1.8, atol=0.1)


def test_a_sparse_cluster_gets_the_coarse_lattice_only_when_asked():
    pts, ground = _scene()
    few = pts[:6]
    cfg = SelectorConfig(coarse_points=6, coarse_yaws=8)
    coarse = candidate_boxes(few, fit_box(few), PRIOR, np.zeros(3), ground, cfg)
    assert coarse.shape == ((8 + 1) * 1 * 3, 7)  # 8 yaws + the fitted one, the prior's size, 3 near-face offsets
    np.testing.assert_allclose(coarse[:, 3:6], np.broadcast_to(PRIOR, (27, 3)))
    assert len(candidate_boxes(pts[:7], fit_box(pts[:7]), PRIOR, np.zeros(3), ground, cfg)) == 25 * 3 * 3
    assert len(candidate_boxes(few, fit_box(few), PRIOR, np.zeros(3), ground, SelectorConfig())) == 25 * 3 * 3


def test_selector_finds_the_car_from_its_visible_faces():
    pts, ground = _scene()
    box2d = CAMERA.project_boxes(CAR[None])[0][0]
    sel = select(pts, fit_box(pts), [(box2d, CAMERA)], PRIOR, ground, SelectorConfig())
    assert bev_iou(sel.box[None], CAR[None])[0, 0] > 0.75
    assert sel.s_pts > 0.95 and sel.s_iou > 0.8
    assert sel.s_total == 0.5 * sel.s_pts + 0.5 * sel.s_iou


def test_baseline_finds_the_car_and_drops_inconsistent_boxes():
    pts, _ = _scene()
    cam = CAMERA.project_points(pts)
    box2d = CAMERA.project_boxes(CAR[None])[0][0]
    res = ray_search(pts, cam.depth, box2d, CAMERA, PRIOR, BaselineConfig())
    assert res is not None and bev_iou(res.box[None], CAR[None])[0, 0] > 0.3
    np.testing.assert_allclose(res.box[3:6], PRIOR)
    assert ray_search(np.zeros((0, 3)), np.zeros(0), box2d, CAMERA, PRIOR, BaselineConfig()) is None
    tiny_box = np.array([790.0, 440.0, 792.0, 442.0])
    assert ray_search(pts, cam.depth, tiny_box, CAMERA, PRIOR, BaselineConfig()) is None
