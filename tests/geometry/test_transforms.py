"""Quaternion -> rotation (vectorised, used by the Argoverse loader) against pyquaternion."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyquaternion import Quaternion

from hqov3d.geometry.transforms import quaternion_matrix

unit = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(lambda q: np.asarray(q) / np.linalg.norm(q))


@settings(max_examples=200, deadline=None)
@given(st.lists(unit, min_size=1, max_size=5))
def test_matches_pyquaternion_and_is_a_rotation(quats):
    q = np.stack(quats)
    rot = quaternion_matrix(q)
    assert rot.shape == (len(q), 3, 3)
    for r, wxyz in zip(rot, q):
        np.testing.assert_allclose(r, Quaternion(*wxyz).rotation_matrix, atol=1e-9)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_rejects_non_unit_and_nan():
    with pytest.raises(ValueError, match="unit quaternion"):
        quaternion_matrix([1.0, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="unit quaternion"):
        quaternion_matrix([np.nan, 0.0, 0.0, 1.0])
