"""IoU: 2D, bird's-eye view and 3D, with properties checked by hypothesis."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hqov3d.geometry.boxes import transform_boxes
from hqov3d.geometry.iou import bev_iou, bev_iou_paired, iou_2d, iou_3d, iou_3d_paired
from tests.support.strategies import boxes, rigid_z


def test_iou_2d_known_values():
    a = np.array([[0, 0, 2, 2], [0, 0, 1, 1]], dtype=float)
    b = np.array([[1, 0, 3, 2], [5, 5, 6, 6]], dtype=float)
    np.testing.assert_allclose(iou_2d(a, b), [[1 / 3, 0.0], [0.0, 0.0]])
    assert iou_2d(np.zeros((0, 4)), b).shape == (0, 2)
    with pytest.raises(ValueError):
        iou_2d(np.zeros((2, 3)), b)


def test_bev_and_3d_known_values():
    a = np.array([[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]])
    b = np.array([[1.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0]])
    assert bev_iou(a, b)[0, 0] == pytest.approx(1 / 3)
    assert iou_3d(a, b)[0, 0] == pytest.approx(1 / 7)  # overlap 1 x 2 x 1 = 2 of 8 + 8 - 2
    rotated = a.copy()
    rotated[0, 6] = np.pi / 4
    # Square rotated by 45 degrees over the same square: intersection is a regular octagon of area 8(sqrt2 - 1).
    inter = 8 * (np.sqrt(2) - 1)
    assert bev_iou(a, rotated)[0, 0] == pytest.approx(inter / (8 - inter))


@settings(max_examples=80, deadline=None)
@given(boxes())
def test_self_iou_is_one(bxs):
    np.testing.assert_allclose(np.diag(bev_iou(bxs, bxs)), 1.0, atol=1e-9)
    np.testing.assert_allclose(iou_3d_paired(bxs, bxs), 1.0, atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(boxes(), boxes())
def test_symmetry_and_bounds(a, b):
    ab, ba = iou_3d(a, b), iou_3d(b, a)
    np.testing.assert_allclose(ab, ba.T, atol=1e-12)
    assert np.all((ab >= 0) & (ab <= 1 + 1e-12))
    bev = bev_iou(a, b)
    np.testing.assert_allclose(bev, bev_iou(b, a).T, atol=1e-12)
    assert np.all((bev >= 0) & (bev <= 1 + 1e-12))


@settings(max_examples=80, deadline=None)
@given(boxes(), boxes(), rigid_z())
def test_invariant_under_rigid_transform(a, b, transform):
    np.testing.assert_allclose(iou_3d(transform_boxes(a, transform), transform_boxes(b, transform)), iou_3d(a, b),
                               atol=1e-7)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(0.2, 6), st.floats(0.2, 6),
                          st.sampled_from([0.0, np.pi / 2, np.pi, -np.pi / 2])), min_size=2, max_size=2))
def test_axis_aligned_bev_matches_iou_2d(rows):
    bxs = np.array([[x, y, 0.0, length, w, 1.0, yaw] for x, y, length, w, yaw in rows])
    ext = np.where(np.isclose(np.abs(np.sin(bxs[:, 6])), 1.0)[:, None], bxs[:, [4, 3]], bxs[:, [3, 4]])
    rect = np.concatenate([bxs[:, :2] - ext / 2, bxs[:, :2] + ext / 2], axis=1)
    assert bev_iou_paired(bxs[:1], bxs[1:])[0] == pytest.approx(iou_2d(rect[:1], rect[1:])[0, 0], abs=1e-9)
