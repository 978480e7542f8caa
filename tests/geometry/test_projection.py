"""Projection of points and of boxes (visible part, clipped at the near plane and the image border)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hqov3d.geometry.boxes import BOX_EDGES, box_corners
from hqov3d.geometry.iou import iou_2d_paired
from hqov3d.geometry.projection import NEAR_PLANE, project_boxes, project_points, transform_points

K = np.array([[1000.0, 0.0, 800.0], [0.0, 1000.0, 450.0], [0.0, 0.0, 1.0]])
# LiDAR x forward, y left, z up -> camera x right, y down, z forward.
LIDAR2CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
SIZE = (1600, 900)


def test_project_points_pinhole():
    pts = np.array([[10.0, 0.0, 0.0], [10.0, 1.0, 0.5], [-5.0, 0.0, 0.0], [1.0, 50.0, 0.0]])
    proj = project_points(pts, K, LIDAR2CAM, SIZE)
    np.testing.assert_allclose(proj.uv[0], [800.0, 450.0])
    np.testing.assert_allclose(proj.uv[1], [800.0 - 100.0, 450.0 - 50.0])
    np.testing.assert_allclose(proj.depth[:3], [10.0, 10.0, -5.0])
    assert proj.in_image.tolist() == [True, True, False, False]
    assert np.isnan(proj.uv[2]).all()  # behind the camera: no pixel


GRID = 120  # samples along each edge of a face in the dense reference


def _brute_force_box(box: np.ndarray, samples: int = GRID) -> np.ndarray | None:
    """Extent of the projections of a dense grid on the box's six faces (in front of the near plane, in the
    image). The faces carry the clipped solid's whole boundary, so this converges to the exact extent."""
    g = np.linspace(-0.5, 0.5, samples)
    a, b = (m.reshape(-1) for m in np.meshgrid(g, g, indexing="ij"))
    faces = []
    for axis in range(3):
        for side in (-0.5, 0.5):
            f = np.zeros((len(a), 3))
            others = [i for i in range(3) if i != axis]
            f[:, axis], f[:, others[0]], f[:, others[1]] = side, a, b
            faces.append(f)
    local = np.concatenate(faces) * box[3:6]
    c, s = np.cos(box[6]), np.sin(box[6])
    pts = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1) + box[:3]
    cam = transform_points(pts, LIDAR2CAM)
    cam = cam[cam[:, 2] >= NEAR_PLANE]
    if len(cam) == 0:
        return None
    uv = cam @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= SIZE[0]) & (uv[:, 1] >= 0) & (uv[:, 1] <= SIZE[1])
    if inside.sum() < 4:
        return None
    uv = uv[inside]
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


@st.composite
def boxes_that_may_be_in_view(draw) -> np.ndarray:
    """Boxes with x in [-6, 40], y in [-15, 15] and z in [-3, 3] that are not out of view for certain: some of the box
    may lie in front of the near plane and within the image's field of view (|y| <= 0.8 x, |z| <= 0.45 x)."""
    length, width, height = draw(st.floats(0.3, 8)), draw(st.floats(0.3, 4)), draw(st.floats(0.3, 4))
    reach = 0.5 * np.hypot(length, width)  # how far the box reaches from its centre in the ground plane
    x = draw(st.floats(max(-6.0, NEAR_PLANE - reach), 40))
    ahead = max(x + reach, 0.0)  # the box's farthest depth
    side = min(15.0, 0.8 * ahead + reach)
    up = min(3.0, 0.45 * ahead + height / 2)
    return np.array([x, draw(st.floats(-side, side)), draw(st.floats(-up, up)), length, width, height,
                     draw(st.floats(-np.pi, np.pi))])


@pytest.mark.slow
def test_project_boxes_matches_dense_sampling():
    ran = {"near": 0, "resolved": 0}  # examples that reached the conditional checks below

    @settings(max_examples=150, deadline=None)
    @given(boxes_that_may_be_in_view())
    def check(box):
        got, visible = project_boxes(box[None], K, LIDAR2CAM, SIZE)
        ref = _brute_force_box(box)
        assume(ref is not None)  # nothing (or a sliver) in view: no reference to compare with
        assert visible[0]
        b = got[0]
        # The exact extent contains every sampled projection and is close to the dense sample's extent.
        assert b[0] <= ref[0] + 1e-6 and b[1] <= ref[1] + 1e-6 and b[2] >= ref[2] - 1e-6 and b[3] >= ref[3] - 1e-6
        nearest = transform_points(box_corners(box[None])[0], LIDAR2CAM)[:, 2].min()
        if nearest > 1.0:  # else the near-plane cut projects far out, where a finite grid misses the extremes
            # Every point of the faces lies within one grid step of a sample, and a step moves a projection in view by
            # at most about 1.4 f step / depth: the exact extent exceeds the sampled one by no more on any side.
            slack = 2.0 * K[0, 0] * box[3:6].max() / (GRID - 1) / nearest
            assert b[0] >= ref[0] - slack and b[1] >= ref[1] - slack and b[2] <= ref[2] + slack \
                and b[3] <= ref[3] + slack, (b, ref, slack)
            ran["near"] += 1
            if min(ref[2] - ref[0], ref[3] - ref[1]) > 10 * slack:  # well resolved: the boxes agree closely
                assert iou_2d_paired(b, ref) > 0.95
                ran["resolved"] += 1

    check()
    assert ran["near"] > 0 and ran["resolved"] > 0, ran


@settings(max_examples=200, deadline=None)
@given(boxes_that_may_be_in_view())
def test_border_extent_from_the_box_edges_equals_every_corner_pair(box):
    """A box crossing the image border: its hull meets a border line on the projection of a box edge, so the 12
    edges give the extent every pair of corners gives."""
    from hqov3d.geometry import projection

    corners = transform_points(box_corners(box[None])[0], LIDAR2CAM)
    assume((corners[:, 2] >= NEAR_PLANE).all())  # the edges path is for boxes wholly in front
    uv = corners[:, :2] / corners[:, 2:3] * K[0, 0] + K[:2, 2]
    valid = np.ones((1, 8), bool)
    for along, line in ((uv[:, 0], 0.0), (uv[:, 0], SIZE[0]), (uv[:, 1], 0.0), (uv[:, 1], SIZE[1])):
        across = uv[:, 1] if along is uv[:, 0] else uv[:, 0]
        pairs = projection._convex_extent_on_line(along[None], across[None], valid, line)
        edges = projection._convex_extent_on_line(along[None], across[None], valid, line, BOX_EDGES)
        np.testing.assert_allclose(edges, pairs, rtol=0, atol=1e-6)


def test_partly_behind_and_fully_behind():
    # A long truck passing beside the camera: its rear is behind the camera, its front ahead and left.
    truck = np.array([[2.0, 3.0, 0.0, 12.0, 2.5, 3.0, 0.0]])
    got, visible = project_boxes(truck, K, LIDAR2CAM, SIZE)
    assert visible[0]
    assert got[0, 0] == 0.0  # reaches the left border of the image
    corners_cam = transform_points(box_corners(truck)[0], LIDAR2CAM)
    assert (corners_cam[:, 2] < 0).any()  # really partly behind
    behind = np.array([[-10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3]])
    assert not project_boxes(behind, K, LIDAR2CAM, SIZE)[1][0]
    around = np.array([[0.0, 0.0, 0.0, 6.0, 6.0, 6.0, 0.0]])  # the camera sits inside the box
    got, visible = project_boxes(around, K, LIDAR2CAM, SIZE)
    assert visible[0]
    np.testing.assert_allclose(got[0], [0, 0, 1600, 900])


def test_project_boxes_agrees_with_devkit_for_boxes_in_front():
    from nuscenes.utils.geometry_utils import view_points

    rng = np.random.default_rng(1)
    bxs = np.column_stack([rng.uniform(15, 40, 20), rng.uniform(-5, 5, 20), rng.uniform(-1, 1, 20),
                           rng.uniform(1, 5, 20), rng.uniform(1, 3, 20), rng.uniform(1, 3, 20),
                           rng.uniform(-np.pi, np.pi, 20)])
    got, visible = project_boxes(bxs, K, LIDAR2CAM, SIZE)
    inside = 0
    for b, g, v in zip(bxs, got, visible):
        uv = view_points(transform_points(box_corners(b[None])[0], LIDAR2CAM).T, K, normalize=True)[:2]
        ref = np.array([uv[0].min(), uv[1].min(), uv[0].max(), uv[1].max()])
        if (ref[:2] >= 0).all() and ref[2] <= SIZE[0] and ref[3] <= SIZE[1]:
            assert v
            np.testing.assert_allclose(g, ref, atol=1e-6)
            inside += 1
    assert inside == len(bxs)  # 15-40 m ahead and at most 5 m aside: every box lies wholly in the image


def test_project_boxes_empty_and_bad_shape():
    got, visible = project_boxes(np.zeros((0, 7)), K, LIDAR2CAM, SIZE)
    assert got.shape == (0, 4) and visible.shape == (0,)
    with pytest.raises(ValueError):
        project_boxes(np.zeros((2, 5)), K, LIDAR2CAM, SIZE)
