"""The localizer's fast paths give exactly what the straightforward code gives: eps-graph components vs sklearn's
DBSCAN (min_samples 1), cluster groups and bounds, the merge-gap test, and FitBox against its reference form."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN

from hqov3d.localizer import LocalizerConfig, cluster_candidates, cluster_labels, eps_components, fit_box
from hqov3d.localizer.localizer import _within_gap


def _dbscan(points: np.ndarray, eps: float, min_samples: int = 1) -> np.ndarray:
    # the kd-tree computes |p - q|^2 directly, as eps_components does (brute force uses the |p|^2 - 2pq + |q|^2
    # expansion, which can fall either side of eps at exact ties)
    return DBSCAN(eps=eps, min_samples=min_samples, algorithm="kd_tree").fit_predict(points)


def _cloud(kind: int, n: int, rng: np.random.Generator) -> np.ndarray:
    if kind == 0:
        return rng.uniform(-3, 3, (n, 3))
    if kind == 1:  # a lattice at exactly eps spacing: every neighbour pair is a tie
        return rng.integers(-6, 6, (n, 3)) * 0.5
    if kind == 2:  # duplicated points
        return np.repeat(rng.uniform(-2, 2, (max(n // 5, 1), 3)), 5, 0)[:n]
    if kind == 3:  # a line of points
        return np.column_stack([rng.uniform(0, 30, n), np.zeros(n), np.zeros(n)])
    # LiDAR-like float32 returns of a long thin object
    return (rng.normal(0, 1, (n, 3)) * [8, 2, 0.5] + [20, 0, -1]).astype(np.float32).astype(np.float64)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 4), st.integers(1, 700), st.sampled_from([0.05, 0.3, 0.5, 1.0]), st.integers(0, 10_000))
def test_eps_components_are_dbscan_with_one_sample(kind, n, eps, seed):
    points = _cloud(kind, n, np.random.default_rng(seed))
    labels = eps_components(points, eps)
    np.testing.assert_array_equal(labels, _dbscan(points, eps))  # same partition, same numbering


def test_eps_components_dense_and_degenerate_sets():
    rng = np.random.default_rng(5)
    car = rng.normal(0, 0.6, (4000, 3)) * [2.0, 0.8, 0.5] + [8.0, 1.0, -0.8]  # thousands of points within eps
    np.testing.assert_array_equal(eps_components(car, 0.5), _dbscan(car, 0.5))
    plane = np.column_stack([rng.uniform(0, 2, 2000), rng.uniform(0, 2, 2000), np.zeros(2000)])
    planes = np.concatenate([plane, plane + [0, 0, 0.55]])[rng.permutation(4000)]  # 0.55 m apart: two clusters
    labels = eps_components(planes, 0.5)
    assert labels.max() == 1
    np.testing.assert_array_equal(labels, _dbscan(planes, 0.5))
    assert eps_components(np.zeros((0, 3)), 0.5).shape == (0,)
    np.testing.assert_array_equal(eps_components(np.ones((1, 3)), 0.5), [0])
    # points too far apart for the cell grid: sklearn's DBSCAN answers, as it always did (brute force up to 400
    # points, whose distance expansion is coarse this far out, so not the kd-tree's partition)
    far = np.concatenate([rng.uniform(-1, 1, (30, 3)), rng.uniform(-1, 1, (30, 3)) + 1e7])
    assert eps_components(far, 0.5) is None
    np.testing.assert_array_equal(cluster_labels(far, 0.5, 1),
                                  DBSCAN(eps=0.5, min_samples=1, algorithm="brute").fit_predict(far))


def test_min_samples_above_one_keeps_dbscan_noise_out():
    rng = np.random.default_rng(1)
    points = np.concatenate([rng.normal(0, 0.2, (60, 3)) + [10, 0, 0], rng.uniform(-20, 20, (20, 3))])
    np.testing.assert_array_equal(cluster_labels(points, 0.5, 4), _dbscan(points, 0.5, 4))
    uv = rng.uniform(0, 100, (len(points), 2))
    clusters = cluster_candidates(points, uv, np.array([0.0, 0.0, 100.0, 100.0]), LocalizerConfig(dbscan_min_samples=4))
    labels = _dbscan(points, 0.5, 4)
    np.testing.assert_array_equal(clusters.indices, np.flatnonzero(labels >= 0))


def test_cluster_groups_and_bounds():
    rng = np.random.default_rng(2)
    points = rng.uniform(-4, 4, (500, 3))
    clusters = cluster_candidates(points, rng.uniform(0, 50, (500, 2)), np.array([0.0, 0.0, 50.0, 50.0]),
                                  LocalizerConfig(dbscan_eps=0.4))
    assert len(clusters.s_geo) > 5
    for k in range(len(clusters.s_geo)):
        rows = np.flatnonzero(clusters.labels == k)
        np.testing.assert_array_equal(clusters.members(k), rows)
        lo, hi = clusters.bounds(k)
        np.testing.assert_array_equal(lo, clusters.points[rows].min(0))
        np.testing.assert_array_equal(hi, clusters.points[rows].max(0))


@pytest.mark.parametrize("shift", [0.0, 0.3, 0.999, 1.0, 1.001, 1.5, 5.0])
def test_within_gap_is_the_brute_force_test(shift):
    rng = np.random.default_rng(int(shift * 1000))
    merged = rng.uniform(0, 1, (3000, 3))  # large enough for several row blocks
    pts = rng.uniform(0, 1, (200, 3)) + [1.0 + shift, 0.0, 0.0]
    brute = not np.sqrt(((pts[:, None, :] - merged[None, :, :]) ** 2).sum(-1).min()) > 1.0
    got = _within_gap(pts, merged, merged.min(0), merged.max(0), pts.min(0), pts.max(0), 1.0)
    assert got == brute
    # exactly at the gap: a point one metre from another
    assert _within_gap(np.array([[1.0, 0.0, 0.0]]), np.zeros((1, 3)), np.zeros(3), np.zeros(3),
                       np.array([1.0, 0, 0]), np.array([1.0, 0, 0]), 1.0)


def _fit_box_reference(points: np.ndarray, min_size: float = 0.1) -> np.ndarray:
    """FitBox as first written (one heading search per call, u and v apart)."""
    from scipy.spatial import ConvexHull

    def best(hull, angles):
        cos, sin = np.cos(angles), np.sin(angles)
        u = hull[:, 0:1] * cos + hull[:, 1:2] * sin
        v = -hull[:, 0:1] * sin + hull[:, 1:2] * cos
        du, dv = u.max(0) - u.min(0), v.max(0) - v.min(0)
        return int(np.argmin(du * dv + 1e-6 * (du + dv))), u, v, du, dv

    pts = np.asarray(points, dtype=np.float64)
    xy = pts[:, :2]
    hull = xy if len(xy) <= 8 else xy[ConvexHull(xy).vertices]
    coarse = np.deg2rad(np.arange(0.0, 90.0, 1.0))
    angles = coarse[best(hull, coarse)[0]] + np.deg2rad(np.arange(-1.0, 1.0001, 0.05))
    k, u, v, du, dv = best(hull, angles)
    cos, sin = np.cos(angles), np.sin(angles)
    cu, cv = (u[:, k].max() + u[:, k].min()) / 2, (v[:, k].max() + v[:, k].min()) / 2
    cx, cy = cu * cos[k] - cv * sin[k], cu * sin[k] + cv * cos[k]
    length, width, yaw = du[k], dv[k], angles[k]
    if width > length:
        length, width, yaw = width, length, yaw + np.pi / 2
    z0, z1 = pts[:, 2].min(), pts[:, 2].max()
    return np.array([cx, cy, (z0 + z1) / 2, max(length, min_size), max(width, min_size), max(z1 - z0, min_size),
                     (yaw + np.pi) % (2 * np.pi) - np.pi])


@settings(max_examples=80, deadline=None)
@given(st.integers(3, 400), st.floats(0.01, 5.0), st.integers(0, 10_000))
def test_fit_box_is_bit_identical_to_its_reference(n, scale, seed):
    rng = np.random.default_rng(seed)
    points = rng.normal(0, scale, (n, 3)) * [2.0, 1.0, 0.5] + rng.uniform(-50, 50, 3)
    np.testing.assert_array_equal(fit_box(points), _fit_box_reference(points))
