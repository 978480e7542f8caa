"""The box-frame points the denoiser reads: the right points, features that move with the box."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hqov3d.denoiser.config import DenoiserConfig, ModelConfig
from hqov3d.denoiser.model import AcaDenoiser
from hqov3d.denoiser.points import POINT_FEATURES, FramePoints, box_point_features


def test_window_holds_the_points_inside_the_rotated_window_only():
    # a 4 x 2 box turned 90 degrees: its window (scale 1, margin 0) is 2 wide along x and 4 along y
    box = np.array([[10.0, 5.0, 0.0, 4.0, 2.0, 1.5, np.pi / 2]])
    pts = np.array([[10.0, 6.9, 0.0], [10.9, 5.0, 0.0], [11.5, 5.0, 0.0], [10.0, 7.5, 0.0], [30.0, 0.0, 0.0]])
    idx = FramePoints(pts).window_indices(box, 1.0, 0.0, 8, np.random.default_rng(0))
    assert sorted(i for i in idx[0] if i >= 0) == [0, 1] and (idx[0] == -1).sum() == 6
    many = FramePoints(np.random.default_rng(1).uniform(-1, 1, (500, 3)) + [10, 5, 0])
    sub = many.window_indices(box, 1.0, 0.0, 16, np.random.default_rng(0))
    assert (sub >= 0).all() and len(set(sub[0])) == 16
    assert (FramePoints(np.zeros((0, 3))).window_indices(box, 1.0, 0.0, 4, np.random.default_rng(0)) == -1).all()


@settings(max_examples=25, deadline=None)
@given(yaw=st.floats(-np.pi, np.pi), dx=st.floats(-30, 30), dy=st.floats(-30, 30), dz=st.floats(-1, 1))
def test_features_do_not_change_when_the_scene_moves(yaw, dx, dy, dz):
    rng = np.random.default_rng(3)
    box = np.array([[8.0, -2.0, -0.8, 4.2, 1.8, 1.6, 0.3]])
    pts = rng.normal(size=(300, 3)) * [2.5, 1.5, 0.6] + [8.0, -2.0, -0.8]
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    moved_pts = np.c_[pts[:, :2] @ rot.T + [dx, dy], pts[:, 2] + dz]
    moved_box = box.copy()
    moved_box[:, :2] = box[:, :2] @ rot.T + [dx, dy]
    moved_box[:, 2] += dz
    moved_box[:, 6] += yaw
    frame = torch.zeros(1, dtype=torch.long)
    a, va = box_point_features([FramePoints(pts)], frame, torch.tensor(box), 1.6, 1.0, 512)
    b, vb = box_point_features([FramePoints(moved_pts)], frame, torch.tensor(moved_box), 1.6, 1.0, 512)
    assert a.shape == (1, 512, POINT_FEATURES) and va.sum() == vb.sum()
    # the same points (up to the window edge), in the same order: compare as sets of rows
    key = lambda f, v: np.sort(np.round(f[0][v[0]].numpy(), 3), axis=0)  # noqa: E731
    np.testing.assert_allclose(key(a, va), key(b, vb), atol=2e-3)


def test_model_with_box_points_needs_them():
    cfg = DenoiserConfig(model=ModelConfig(channels=8, d_model=16, box_points=8))
    model = AcaDenoiser(cfg)
    bev = torch.zeros((1, cfg.bev.channels, 64, 64))
    boxes = torch.tensor([[5.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0]])
    args = (bev, torch.zeros(1, dtype=torch.long), boxes, boxes[:, 3:6], torch.ones(1, dtype=torch.long),
            torch.zeros(1, dtype=torch.long))
    with pytest.raises(ValueError, match="points"):
        model(*args)
    empty = (torch.zeros((1, 8, POINT_FEATURES)), torch.zeros((1, 8), dtype=torch.bool))
    residual, iou, quality = model(*args, points=empty)  # a box with no returns at all still gets an answer
    assert torch.isfinite(residual).all() and torch.isfinite(iou).all() and torch.isfinite(quality).all()
    residual.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
