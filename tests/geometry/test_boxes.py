"""The box convention: corners, points in boxes, rigid transforms and the nuScenes / KITTI converters."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hqov3d.geometry.box_conversions import boxes_from_kitti, boxes_from_nuscenes, boxes_to_kitti, boxes_to_nuscenes
from hqov3d.geometry.boxes import (
    as_boxes,
    bev_corners,
    box_corners,
    count_points_in_boxes,
    points_in_boxes,
    transform_boxes,
    wrap_angle,
)
from hqov3d.geometry.projection import transform_points
from tests.support.strategies import boxes, rigid_any, rigid_z


def test_corner_order_and_heading():
    box = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.0, np.pi / 2]])
    c = box_corners(box)[0]
    # Heading +y: the front face (+l/2) is at y = 2 + 2, bottom face first.
    np.testing.assert_allclose(c[0], [1.0 - 1.0, 4.0, 2.5], atol=1e-12)
    np.testing.assert_allclose(c[3], [1.0 + 1.0, 4.0, 2.5], atol=1e-12)
    np.testing.assert_allclose(c[4:, 2], 3.5)
    np.testing.assert_allclose(c.mean(axis=0), box[0, :3], atol=1e-12)
    # BEV corners run counter-clockwise: positive signed area.
    xy = bev_corners(box)[0]
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    assert area == pytest.approx(8.0)


def test_as_boxes_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        as_boxes(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="non-finite"):
        as_boxes([[0, 0, 0, 1, 1, 1, np.nan]])
    with pytest.raises(ValueError, match="non-positive"):
        as_boxes([[0, 0, 0, 1, 0, 1, 0]])
    assert as_boxes(np.zeros((0, 7))).shape == (0, 7)


@settings(max_examples=60, deadline=None)
@given(boxes(), st.integers(0, 2**31 - 1))
def test_points_in_boxes_matches_transform_then_axis_aligned(bxs, seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-60, 60, (400, 3))
    pts[:, 2] = rng.uniform(-6, 6, 400)
    got = points_in_boxes(pts, bxs)
    for j, b in enumerate(bxs):
        # Independent check: build world->box as a matrix and test |local| <= size / 2.
        box2world = np.eye(4)
        c, s = np.cos(b[6]), np.sin(b[6])
        box2world[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        box2world[:3, 3] = b[:3]
        local = transform_points(pts, np.linalg.inv(box2world))
        expected = np.all(np.abs(local) <= b[3:6] / 2 + 1e-9, axis=1)
        edge = np.any(np.abs(np.abs(local) - b[3:6] / 2) < 1e-7, axis=1)
        assert np.array_equal(got[~edge, j], expected[~edge])


@settings(max_examples=40, deadline=None)
@given(boxes(n=1), st.integers(0, 2**31 - 1))
def test_points_sampled_inside_are_inside(bx, seed):
    rng = np.random.default_rng(seed)
    b = bx[0]
    local = rng.uniform(-0.49, 0.49, (200, 3)) * b[3:6]
    c, s = np.cos(b[6]), np.sin(b[6])
    world = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1) + b[:3]
    assert points_in_boxes(world, bx).all()
    outside = world + np.array([c, s, 0.0]) * b[3]  # shifted a full length along the heading
    assert not points_in_boxes(outside, bx).any()


@settings(max_examples=60, deadline=None)
@given(boxes(), rigid_z(), st.integers(0, 2**31 - 1))
def test_membership_invariant_under_rigid_transform(bxs, transform, seed):
    pts = np.random.default_rng(seed).uniform(-40, 40, (300, 3))
    moved_pts, moved_boxes = transform_points(pts, transform), transform_boxes(bxs, transform)
    # Points within a micrometre of a face may flip by rounding: compare strict against loose membership.
    strict_before, loose_before = points_in_boxes(pts, bxs, -1e-6), points_in_boxes(pts, bxs, 1e-6)
    strict_after = points_in_boxes(moved_pts, moved_boxes, -1e-6)
    loose_after = points_in_boxes(moved_pts, moved_boxes, 1e-6)
    assert np.all(strict_before <= loose_after)
    assert np.all(strict_after <= loose_before)


@settings(max_examples=60, deadline=None)
@given(boxes(), rigid_any())
def test_nuscenes_round_trip(bxs, lidar2global):
    back = boxes_from_nuscenes(boxes_to_nuscenes(bxs, lidar2global), np.linalg.inv(lidar2global))
    np.testing.assert_allclose(back[:, :6], bxs[:, :6], atol=1e-6)
    np.testing.assert_allclose(wrap_angle(back[:, 6] - bxs[:, 6]), 0, atol=1e-6)


def test_nuscenes_box_agrees_with_devkit_geometry():
    from nuscenes.utils.geometry_utils import points_in_box

    rng = np.random.default_rng(0)
    bxs = np.array([[5.0, -3.0, 0.5, 4.6, 1.9, 1.7, 0.7], [-12.0, 8.0, -0.4, 0.7, 0.6, 1.8, -2.5]])
    lidar2global = np.eye(4)
    lidar2global[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    lidar2global[:3, 3] = [400.0, 1100.0, 1.8]
    nusc_boxes = boxes_to_nuscenes(bxs, lidar2global, names=["car", "pedestrian"])
    pts = np.concatenate([b[:3] + rng.uniform(-1, 1, (300, 3)) * b[3:6] for b in bxs])
    pts_global = transform_points(pts, lidar2global)
    ours = points_in_boxes(pts, bxs)
    for j, nb in enumerate(nusc_boxes):
        assert np.array_equal(points_in_box(nb, pts_global.T), ours[:, j])
        np.testing.assert_allclose(np.sort(nb.corners().T, axis=0),
                                   np.sort(transform_points(box_corners(bxs[j:j + 1])[0], lidar2global), axis=0),
                                   atol=1e-9)


def _kitti_calib_rect():
    rect = np.eye(4)
    rect[:3, :3] = [[0.0069, -0.99997, -0.0028], [-0.0012, 0.0027, -0.99999], [0.99998, 0.0069, -0.0011]]
    u, _, vt = np.linalg.svd(rect[:3, :3])
    rect[:3, :3] = u @ vt
    rect[:3, 3] = [-0.02, -0.06, -0.33]
    return rect


@settings(max_examples=60, deadline=None)
@given(boxes())
def test_kitti_round_trip(bxs):
    rect = _kitti_calib_rect()
    kitti = boxes_to_kitti(bxs, rect)
    back = boxes_from_kitti(kitti, rect)
    np.testing.assert_allclose(back[:, :6], bxs[:, :6], atol=1e-9)
    # KITTI keeps only rotation_y: the heading is projected on the camera's xz plane, which is tilted from the
    # LiDAR's xy plane by the calibration's ~0.3 degrees, so yaw comes back to within tilt^2.
    np.testing.assert_allclose(wrap_angle(back[:, 6] - bxs[:, 6]), 0, atol=1e-4)


def test_kitti_axis_conventions():
    # Identity-like calibration: camera z = lidar x, camera x = -lidar y, camera y = -lidar z.
    rect = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
    # A car 10 m ahead heading along lidar +x (away from the camera): rotation_y = -pi/2.
    kitti = boxes_to_kitti(np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]]), rect)[0]
    h, w, length, x, y, z, ry, alpha = kitti
    assert (h, w, length) == (1.5, 2.0, 4.0)
    np.testing.assert_allclose([x, y, z], [0.0, 0.75, 10.0], atol=1e-12)  # bottom centre, y down
    assert ry == pytest.approx(-np.pi / 2)
    assert alpha == pytest.approx(-np.pi / 2)


def test_count_points_in_boxes_empty():
    assert count_points_in_boxes(np.zeros((0, 3)), np.zeros((2, 7)) + [0, 0, 0, 1, 1, 1, 0]).tolist() == [0, 0]
    assert points_in_boxes(np.zeros((5, 3)), np.zeros((0, 7))).shape == (5, 0)


@settings(max_examples=60, deadline=None)
@given(boxes(), rigid_any())
def test_global_boxes_are_the_devkit_boxes_without_the_devkit(bxs, lidar2global):
    from hqov3d.geometry.box_conversions import boxes_to_global

    centres, wlh, quats = boxes_to_global(bxs, lidar2global)
    devkit = boxes_to_nuscenes(bxs, lidar2global)
    assert np.array_equal(centres, np.array([b.center for b in devkit]))  # equal floats, not close ones
    assert np.array_equal(wlh, np.array([b.wlh for b in devkit]))
    assert np.array_equal(quats, np.array([b.orientation.elements for b in devkit]))


@settings(max_examples=40, deadline=None)
@given(boxes(), boxes(), st.integers(0, 2**31 - 1))
def test_batched_points_in_boxes_is_each_problem_alone(first, second, seed):
    from hqov3d.geometry.boxes import points_in_boxes_batched

    rng = np.random.default_rng(seed)
    m = min(len(first), len(second))
    pts = np.stack([b[0, :3] + rng.uniform(-1, 1, (16, 3)) * b[0, 3:6] for b in (first, second)])
    got = points_in_boxes_batched(pts, np.stack([first[:m], second[:m]]), margin=0.05)
    for k, bxs in enumerate((first[:m], second[:m])):
        assert np.array_equal(got[k], points_in_boxes(pts[k], bxs, margin=0.05))
