"""One box per object across cameras: which views are grouped (:mod:`hqov3d.selector.views`)."""
from __future__ import annotations

import numpy as np

from hqov3d.classes import size_prior
from hqov3d.data.evidence import Evidence, View
from hqov3d.data.records import Proposal
from hqov3d.localizer import size_limit
from hqov3d.selector import view_groups
from hqov3d.selector.views import ViewProposal


def test_two_cameras_seeing_parts_of_one_truck_give_one_box():
    """A truck beside the ego: each camera's view covers one half; the halves' boxes barely overlap in BEV but their
    returns touch, so the views are grouped. Two trucks a lane apart, or a truck seen twice by one camera, are not."""
    rng = np.random.default_rng(0)
    front = np.c_[rng.uniform(0.0, 3.4, 300), rng.uniform(-1.1, 1.1, 300), rng.uniform(-1, 1.5, 300)]
    back = front - [3.6, 0, 0]  # a 0.2 m gap between the halves
    far = back - [0, 6.0, 0]  # another truck, a lane away
    points = np.concatenate([front, back, far])

    def found(idx, camera, yaw, rank):
        pts = points[idx]
        box = np.r_[pts[:, :3].mean(0), 3.4, 2.2, 2.5, yaw]
        return ViewProposal(Proposal(box, "truck", 1.0, View(camera=camera), Evidence()), rank, idx, [])

    a = found(np.arange(300), "CAM_FRONT_LEFT", 0.6, 0.9)
    b = found(np.arange(300, 600), "CAM_BACK_LEFT", -0.6, 0.8)
    c = found(np.arange(600, 900), "CAM_BACK", 0.0, 0.7)
    d = found(np.arange(300, 600), "CAM_FRONT_LEFT", 0.0, 0.6)  # same camera as a: another detection
    limits = {"truck": size_limit(size_prior("truck"), 1.2)}
    assert view_groups([a, b, c], points, 0.1, 1.0, limits) == [[0, 1], [2]]
    assert view_groups([a, d], points, 0.1, 1.0, limits) == [[0], [1]]
    assert view_groups([a, b, c], points, 0.1, float("inf"), limits) == [[0], [1], [2]]  # the paper's: no gap test


def test_a_barrier_seen_by_two_cameras_is_grouped_by_its_returns():
    """The barrier prior (0.5 x 2.53 m) is wider than long: the size limit compares longest sides first, as the
    cluster merge does (it once compared the 2.5 m side with the 0.6 m limit, and barriers never grouped)."""
    rng = np.random.default_rng(1)
    left = np.c_[rng.uniform(-0.2, 0.2, 200), rng.uniform(0.05, 1.2, 200), rng.uniform(-1.5, -0.7, 200)] + [8, 0, 0]
    right = left - [0, 1.25, 0]  # the other half, 0.1 m away
    points = np.concatenate([left, right])

    def found(idx, camera, rank):
        box = np.r_[points[idx].mean(0), 0.4, 1.15, 0.8, 0.0]
        return ViewProposal(Proposal(box, "barrier", 1.0, View(camera=camera), Evidence()), rank, idx, [])

    views = [found(np.arange(200), "CAM_FRONT", 0.9), found(np.arange(200, 400), "CAM_FRONT_RIGHT", 0.8)]
    assert view_groups(views, points, 0.1, 1.0, {"barrier": size_limit(size_prior("barrier"), 1.2)}) == [[0, 1]]
