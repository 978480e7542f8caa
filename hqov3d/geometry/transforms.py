"""Rigid transforms: validation, inversion and construction from nuScenes-style poses."""
from __future__ import annotations

import numpy as np

#: Tolerance on ``R @ R.T - I`` and ``det(R) - 1`` for a matrix to count as a rotation.
RIGID_TOLERANCE = 1e-3


def check_intrinsics(matrix: np.ndarray, name: str = "intrinsics") -> np.ndarray:
    """Validate a pinhole camera matrix.

    Args:
        matrix: (3, 3) ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
        name: what to call it in error messages.

    Returns:
        (3, 3) float64 copy.

    Raises:
        ValueError: wrong shape, non-finite, non-positive focal lengths or a last row other than (0, 0, 1).
    """
    arr = np.asarray(matrix, dtype=np.float64)
    if arr.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 camera matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries")
    if arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise ValueError(f"{name} has non-positive focal lengths fx={arr[0, 0]}, fy={arr[1, 1]}")
    if not np.allclose(arr[2], [0.0, 0.0, 1.0], atol=1e-6) or abs(arr[1, 0]) > 1e-6:
        raise ValueError(f"{name} is not a pinhole camera matrix (last row {arr[2].tolist()})")
    return arr.copy()


def check_rigid(matrix: np.ndarray, name: str = "transform") -> np.ndarray:
    """Validate a 4x4 rigid transform (rotation + translation, no scale or shear).

    Args:
        matrix: (4, 4) homogeneous transform.
        name: what to call it in error messages.

    Returns:
        (4, 4) float64 copy.

    Raises:
        ValueError: wrong shape (a 3x3 where a 4x4 is due, say), non-finite entries, a last row other than
            (0, 0, 0, 1), or a rotation part that is not orthonormal with determinant +1.
    """
    arr = np.asarray(matrix, dtype=np.float64)
    if arr.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 rigid transform, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name} last row must be (0, 0, 0, 1), got {arr[3].tolist()}")
    rot = arr[:3, :3]
    ortho_err = float(np.abs(rot @ rot.T - np.eye(3)).max())
    det = float(np.linalg.det(rot))
    if ortho_err > RIGID_TOLERANCE or abs(det - 1.0) > RIGID_TOLERANCE:
        raise ValueError(
            f"{name} is not rigid: |R R^T - I| = {ortho_err:.3g}, det(R) = {det:.4f} (tolerance {RIGID_TOLERANCE})"
        )
    return arr.copy()


def invert_rigid(matrix: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform, computed as ``[R^T, -R^T t]``."""
    matrix = np.asarray(matrix, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = matrix[:3, :3].T
    out[:3, 3] = -matrix[:3, :3].T @ matrix[:3, 3]
    return out


def pose_matrix(translation, rotation_wxyz) -> np.ndarray:
    """(4, 4) transform from a translation (3,) and a unit quaternion (w, x, y, z), as nuScenes stores poses."""
    from pyquaternion import Quaternion

    out = np.eye(4)
    out[:3, :3] = Quaternion(np.asarray(rotation_wxyz, dtype=np.float64)).rotation_matrix
    out[:3, 3] = np.asarray(translation, dtype=np.float64)
    return out


def rotation_to_quaternion(rotation: np.ndarray) -> list[float]:
    """(3, 3) rotation -> [w, x, y, z] unit quaternion (nuScenes order)."""
    from pyquaternion import Quaternion

    q = Quaternion(matrix=np.asarray(rotation, dtype=np.float64), rtol=1e-5, atol=1e-5)
    return [float(q.w), float(q.x), float(q.y), float(q.z)]


def quaternion_matrix(wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) -> (..., 3, 3) rotations; raises ValueError if far from unit norm."""
    q = np.asarray(wxyz, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(np.abs(norm - 1.0) > 1e-3):
        raise ValueError(f"not a unit quaternion (norm {np.ravel(norm)[:3].tolist()})")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
