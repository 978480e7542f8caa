"""The official Find n' Propagate box seeker (``--method baseline``) step by step on hand-built frames: depth range,
frustum, the 6 x 10 candidate lattice and its corner shift, the range and IoU tests, the normalised score, 2D NMS per
class and camera, no merge across cameras, ground points counted."""
from __future__ import annotations

import numpy as np
import pytest

from hqov3d.baseline import (
    BaselineConfig,
    BaselineResult,
    candidate_lattice,
    corner_extent_iou,
    depth_range,
    frustum_corners,
    frustum_search,
)
from hqov3d.data.frame import Frame
from hqov3d.geometry.boxes import points_in_boxes
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.iou import bev_iou, nms_2d
from hqov3d.pipeline.propose import ProposeConfig, propose_frame
from hqov3d.seeker import Detection2D
from tests.support.scenes import CAMERA, LIDAR2CAM, K, road_points, surface_points

CFG = BaselineConfig()
CAR = np.array([15.0, 3.0, -1.8 + 0.8, 4.6, 1.9, 1.6, 0.4])
CAR_PRIOR = np.array([4.63, 1.97, 1.74])  # the paper's (and the official anchors') car size


def _car_scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(car surface points, road points, the car's 2D box in CAMERA)."""
    rng = np.random.default_rng(seed)
    return surface_points(CAR, rng, 250), road_points(rng, slope=0.0), CAMERA.project_boxes(CAR[None])[0][0]


def _in_box(points: np.ndarray, box2d: np.ndarray) -> np.ndarray:
    proj = CAMERA.project_points(points)
    u, v = proj.uv[:, 0], proj.uv[:, 1]
    with np.errstate(invalid="ignore"):
        return proj.in_image & (u >= box2d[0]) & (u < box2d[2]) & (v >= box2d[1]) & (v < box2d[3])


def test_depth_range_is_the_quantiles_clamped_each_side():
    assert depth_range(np.array([10.0, 20.0, 30.0, 40.0, 100.0]), CFG) == (10.0, 20.0)  # q0 = min, q0.25 = 20
    assert depth_range(np.array([1.0, 3.0, 5.0, 7.0, 9.0]), CFG) == (2.0, 3.0)  # near raised to 2 m
    assert depth_range(np.array([60.0, 70.0]), CFG) == (60.0, 50.0)  # far lowered to 50 m; near is not
    assert depth_range(np.array([4.0, 8.0]), CFG) == (4.0, 5.0)  # linear interpolation between samples


def test_frustum_is_the_box_at_near_and_far_clamped_to_its_points_extent():
    box2d = np.array([700.0, 400.0, 900.0, 500.0])  # 100 px either side of the principal point, 50 px up and down
    wide = np.array([[5.0, -5.0, -5.0], [30.0, 5.0, 5.0]])
    raw = frustum_corners(box2d, 10.0, 20.0, CAMERA, wide)
    # LiDAR x forward, y left, z up: pixel (u, v) at depth d is (d, -d (u - 800) / f, -d (v - 450) / f), f = 1000
    np.testing.assert_allclose(raw[:4, 0], 10.0)
    np.testing.assert_allclose(raw[4:, 0], 20.0)
    np.testing.assert_allclose(sorted(raw[:4, 1]), [-1, -1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(sorted(raw[4:, 2]), [-1, -1, 1, 1], atol=1e-12)
    tight = np.array([[12.0, -1.5, -0.8], [18.0, 0.5, 2.0], [15.0, 0.0, 0.0]])
    clamped = frustum_corners(box2d, 10.0, 20.0, CAMERA, tight)
    np.testing.assert_allclose(clamped[:4, 0], 12.0)  # the near face moves up to the nearest point
    np.testing.assert_allclose(clamped[4:, 0], 18.0)
    np.testing.assert_allclose(clamped[:4].mean(axis=0), [12.0, -0.25, 0.0], atol=1e-12)  # y in [-1, 0.5]
    np.testing.assert_allclose(clamped[4:].mean(axis=0), [18.0, -0.5, 0.1], atol=1e-12)  # y [-1.5, 0.5], z [-0.8, 1]


def _line_frustum(near: float, far: float) -> np.ndarray:
    """A degenerate frustum on the x axis: its near face's centre at x = near, its far face's at x = far."""
    return np.array([[near, 0.0, 0.0]] * 4 + [[far, 0.0, 0.0]] * 4)


def test_lattice_is_6_centres_by_10_yaws_at_0957_of_the_prior():
    boxes, front = candidate_lattice(_line_frustum(20.0, 30.0), CAR_PRIOR, CFG)
    assert boxes.shape == (60, 7) and front.shape == (60, 3)
    np.testing.assert_allclose(boxes[:, 3:6], np.tile(CAR_PRIOR * 0.957, (60, 1)))
    yaws = np.linspace(0.0, np.pi, 10)  # torch.linspace: both ends, so yaw 0 and yaw pi are the same box
    np.testing.assert_allclose(np.cos(boxes[:, 6]), np.tile(np.cos(yaws), 6), atol=1e-12)
    np.testing.assert_allclose(np.sin(boxes[:10, 6]), np.sin(yaws), atol=1e-12)
    # centre-major; the centres (before the shift) are evenly from the near face's centre (x 20) to the far face's
    centres = boxes[:, :3] - (boxes[:, :3] - front) / 2  # the shift is centre - front
    np.testing.assert_allclose(centres[::10, 0], [20, 22, 24, 26, 28, 30])
    np.testing.assert_allclose(boxes[0, :3], boxes[9, :3], atol=1e-9)


def test_each_candidate_is_shifted_so_its_softmin_nearest_corner_sits_on_the_centre():
    boxes, front = candidate_lattice(_line_frustum(20.0, 30.0), CAR_PRIOR, CFG)
    length, w, h = CAR_PRIOR * 0.957
    # yaw 0 at (20, 0, 0): 4 corners at x = 20 - l/2 and 4 at 20 + l/2, each group equally far from the origin
    x_near, x_far = 20 - length / 2, 20 + length / 2
    d_near, d_far = np.hypot(x_near, np.hypot(w / 2, h / 2)), np.hypot(x_far, np.hypot(w / 2, h / 2))
    x_front = (x_near * np.exp(-d_near) + x_far * np.exp(-d_far)) / (np.exp(-d_near) + np.exp(-d_far))
    np.testing.assert_allclose(front[0], [x_front, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(boxes[0, :3], [20 + (20 - x_front), 0.0, 0.0], atol=1e-12)
    assert abs(boxes[0, 0] - length / 2 - 20.0) < 0.1  # the box's near face is (almost) on the centre point
    # yaw pi/2 would put the near face w/2 ahead instead; at yaw 4 pi / 9 (80 deg) it is the w side that faces us
    assert boxes[4, 0] - 20.0 < length / 2 - 0.5


def test_corner_extent_iou_clamps_corners_behind_the_camera_to_the_image_border():
    ahead = np.array([[20.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]])
    r = 1000.0 / 19  # the near face (x = 19) spans u, v = centre +- 1000 / 19
    np.testing.assert_allclose(corner_extent_iou(ahead, np.array([800 - r, 450 - r, 800 + r, 450 + r]), CAMERA), 1.0)
    straddling = np.array([[0.5, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0]])  # corners at x = -0.5 are behind the camera
    np.testing.assert_allclose(corner_extent_iou(straddling, np.array([0.0, 0.0, 1600.0, 900.0]), CAMERA), 1.0)
    # off the left edge: corners at x = 2 land at u < 0 and are clamped to u = 0 with their v kept (200 and 700), so
    # the extent is [0, 200, 450, 700], wider than the visible part of the box (what Camera.projected_iou measures)
    beside = np.array([[6.0, 4.0, 0.0, 8.0, 1.0, 1.0, 0.0]])
    left = np.array([0.0, 0.0, 400.0, 900.0])
    np.testing.assert_allclose(corner_extent_iou(beside, left, CAMERA), 400 * 500 / (450 * 500 + 400 * 900 - 400 * 500))
    assert CAMERA.projected_iou(beside, left)[0] < 0.3


def test_the_search_keeps_the_best_normalised_score_among_iou_survivors():
    car, road, box2d = _car_scene()
    pts = np.concatenate([car, road])
    pts = pts[_in_box(pts, box2d)]
    depths = CAMERA.project_points(pts).depth
    near, far = depth_range(depths, CFG)
    cands, front = candidate_lattice(frustum_corners(box2d, near, far, CAMERA, pts), CAR_PRIOR, CFG)
    iou = corner_extent_iou(cands, box2d, CAMERA)
    assert (iou > 0.3).all()  # this 2D box fits every yaw; a stricter test drops some (the 30th best exactly too)
    cfg = BaselineConfig(min_iou=float(np.sort(iou)[30]))
    res = frustum_search(pts, depths, box2d, CAMERA, CAR_PRIOR, cfg)
    assert isinstance(res, BaselineResult) and res.depth_range == (near, far)
    ok = (np.linalg.norm(front, axis=1) < 50.0) & (iou > cfg.min_iou)
    assert res.candidates == ok.sum() == 29
    counts = points_in_boxes(pts, cands[ok]).sum(axis=0)
    score = counts / counts.max() + iou[ok]
    best = int(np.argmax(score))
    np.testing.assert_allclose(res.box, cands[ok][best])
    assert res.points_inside == counts[best]
    assert res.s_pts == pytest.approx(counts[best] / counts.max()) and res.s_iou == pytest.approx(iou[ok][best])
    assert res.score == pytest.approx(res.s_pts + res.s_iou)
    assert bev_iou(res.box[None], CAR[None])[0, 0] > 0.3


def test_ground_points_in_the_box_are_searched_and_counted():
    car, road, box2d = _car_scene()
    pts = np.concatenate([car, road])
    pts = pts[_in_box(pts, box2d)]
    res = frustum_search(pts, CAMERA.project_points(pts).depth, box2d, CAMERA, CAR_PRIOR, CFG)
    on_road = points_in_boxes(road, res.box[None])[:, 0].sum()
    assert on_road > 0 and res.points_inside == points_in_boxes(car, res.box[None]).sum() + on_road
    assert res.box[2] - res.box[5] / 2 < -1.75  # the frustum reaches down to the road, so does the box


def test_candidates_50_m_away_or_iou_at_most_03_are_dropped():
    far_car = np.array([57.0, 0.0, -1.0, 4.6, 1.9, 1.6, 0.0])
    pts = surface_points(far_car, np.random.default_rng(1), 300)
    box2d = CAMERA.project_boxes(far_car[None])[0][0]
    depths = CAMERA.project_points(pts).depth
    assert depth_range(depths, CFG)[0] > 50  # the search starts beyond 50 m, so every candidate is dropped
    assert frustum_search(pts, depths, box2d, CAMERA, CAR_PRIOR, CFG) == "every candidate is 50 m or more away"
    assert isinstance(frustum_search(pts, depths, box2d, CAMERA, CAR_PRIOR, BaselineConfig(max_range=np.inf)),
                      BaselineResult)
    # the range is that of each candidate's softmin-nearest corner before the shift, not of the shifted box
    near, far = depth_range(depths, CFG)
    cands, front = candidate_lattice(frustum_corners(box2d, near, far, CAMERA, pts), CAR_PRIOR, CFG)
    limit = float(np.linalg.norm(front, axis=1).max()) + 0.5
    assert np.linalg.norm(cands[:, :3], axis=1).min() > limit
    assert isinstance(frustum_search(pts, depths, box2d, CAMERA, CAR_PRIOR, BaselineConfig(max_range=limit)),
                      BaselineResult)
    car, _, box2d = _car_scene()
    depths = CAMERA.project_points(car).depth
    tiny = np.array([box2d[0], box2d[1], box2d[0] + 8.0, box2d[1] + 8.0])
    assert frustum_search(car, depths, tiny, CAMERA, CAR_PRIOR, CFG) == "no candidate with projected IoU > 0.3"
    assert frustum_search(np.zeros((0, 3)), np.zeros(0), box2d, CAMERA, CAR_PRIOR, CFG) == "no LiDAR points in the box"
    half = np.array([box2d[0], box2d[1], (box2d[0] + box2d[2]) / 2, box2d[3]])  # a cut 2D box: only some fit it
    in_half = car[_in_box(car, half)]
    res = frustum_search(in_half, CAMERA.project_points(in_half).depth, half, CAMERA, CAR_PRIOR, CFG)
    assert 0 < res.candidates < 60 and res.s_iou > 0.3


def test_2d_nms_is_per_class_at_04_higher_score_first_ties_in_input_order():
    a = [0.0, 0.0, 100.0, 100.0]
    boxes = np.array([a, a, [38.0, 0.0, 138.0, 100.0], [50.0, 0.0, 150.0, 100.0], a])
    # IoU with a: 1 (a tie in score), 62/138 = 0.449 (> 0.4), 50/150 = 0.333 (<= 0.4), another class
    scores = np.array([0.9, 0.9, 0.8, 0.7, 0.85])
    labels = ["truck", "truck", "truck", "truck", "bus"]
    np.testing.assert_array_equal(nms_2d(boxes, scores, 0.4, labels), [0, 4, 3])
    np.testing.assert_array_equal(nms_2d(boxes, scores, 0.5, labels), [0, 4, 2])
    np.testing.assert_array_equal(nms_2d(boxes, scores, 0.4), [0, 3])  # one label: the bus box is suppressed too
    np.testing.assert_array_equal(nms_2d(boxes[[1, 0]], np.array([0.9, 0.95]), 0.4, ["truck"] * 2), [1])
    assert len(nms_2d(np.zeros((0, 4)), np.zeros(0), 0.4, [])) == 0


def _frame(points: np.ndarray) -> Frame:
    cams = {"CAM": CAMERA, "CAM2": Camera("CAM2", K, LIDAR2CAM, (1600, 900))}  # two cameras seeing the same car
    return Frame("f", points, ("x", "y", "z"), cams)


def _det(camera: str, box, score: float = 1.0, cls: str = "car") -> Detection2D:
    return Detection2D(camera, np.asarray(box, dtype=np.float64), score, cls, cls)


def test_propose_keeps_one_box_per_2d_box_with_nms_per_camera_and_the_score_threshold():
    car, road, box2d = _car_scene()
    frame = _frame(np.concatenate([car, road]))
    shifted = box2d + np.array([0.3, 0.0, 0.3, 0.0]) * (box2d[2] - box2d[0])  # IoU 0.54 with box2d
    dets = [_det("CAM", box2d, 0.9), _det("CAM", shifted, 0.8), _det("CAM2", shifted, 0.8),
            _det("CAM", box2d, 0.44, "truck"), _det("CAM2", box2d, 0.9)]
    out = propose_frame(frame, dets, ProposeConfig(classes=("car", "truck"), method="baseline"))
    props = out.proposals
    assert [(p.view.camera, p.view.score_2d) for p in props] == [
        ("CAM", 0.9), ("CAM2", 0.9)]  # CAM2's shifted box lost to CAM2's own box; nothing merged across cameras
    reasons = {(s.view.camera, s.view.score_2d): s.reason for s in out.skipped}
    assert reasons[("CAM", 0.8)].startswith("2D NMS") and reasons[("CAM2", 0.8)].startswith("2D NMS")
    assert reasons[("CAM", 0.44)] == "2D score below 0.45"
    np.testing.assert_allclose(props[0].box, props[1].box)  # the same car twice, from two identical cameras
    # every point in the 2D box is searched, the road's too
    assert props[0].evidence.frustum.points_in_2d_box == int(_in_box(frame.xyz.astype(np.float64), box2d).sum())
    assert props[0].evidence.frustum.points_in_2d_box > int(_in_box(car, box2d).sum()) + 100
    ray = propose_frame(frame, [_det("CAM", box2d, 0.9), _det("CAM2", box2d, 0.9)],
                        ProposeConfig(classes=("car",), method="baseline-ray"))
    assert len(ray.proposals) == 1 and ray.proposals[0].evidence.views == 2  # the variant merges them
    for prop in props + ray.proposals:
        assert 0.0 < prop.score < 0.9  # the calibrated confidence, from each method's weights
