"""Hypothesis strategies for boxes and rigid transforms."""
from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

coord = st.floats(-50, 50, allow_nan=False, allow_infinity=False)
extent = st.floats(0.2, 12.0, allow_nan=False, allow_infinity=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False, allow_infinity=False)


@st.composite
def boxes(draw, n: int | None = None):
    count = n if n is not None else draw(st.integers(1, 5))
    rows = [[draw(coord), draw(coord), draw(st.floats(-3, 3)), draw(extent), draw(extent), draw(st.floats(0.2, 5)),
             draw(angle)] for _ in range(count)]
    return np.array(rows, dtype=np.float64)


@st.composite
def rigid_z(draw):
    """A rigid transform made of a rotation about z and a translation."""
    yaw = draw(angle)
    t = np.array([draw(coord), draw(coord), draw(st.floats(-5, 5))])
    m = np.eye(4)
    m[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    m[:3, 3] = t
    return m


@st.composite
def rigid_any(draw, max_tilt: float = 0.05):
    """A rigid transform with a full 3D rotation (tilt up to ``max_tilt`` rad) and a translation."""
    from scipy.spatial.transform import Rotation

    yaw = draw(angle)
    roll, pitch = draw(st.floats(-max_tilt, max_tilt)), draw(st.floats(-max_tilt, max_tilt))
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("zyx", [yaw, pitch, roll]).as_matrix()
    m[:3, 3] = [draw(coord), draw(coord), draw(st.floats(-5, 5))]
    return m
