"""Property-based fuzzing: the detections parser and the geometry never crash, never pass a bad value through."""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hqov3d.errors import DataError
from hqov3d.geometry.boxes import points_in_boxes
from hqov3d.geometry.iou import bev_iou, iou_2d, iou_3d
from hqov3d.geometry.projection import project_boxes
from hqov3d.seeker.detections_file import load_detections
from tests.support.strategies import boxes as box_rows

anything = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                        lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner,
                                                                                     max_size=4), max_leaves=10)
number = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10**6, 10**6)
record = st.fixed_dictionaries(
    {"frame": st.sampled_from(["f0", "f1"]) | anything, "camera": st.sampled_from(["CAM_FRONT"]) | anything,
     "box": st.lists(number, min_size=0, max_size=6) | anything, "score": number | anything,
     "label": st.sampled_from(["truck", "bus"]) | anything},
    optional={"mask": anything, "extra": anything})


_TMP = tempfile.TemporaryDirectory()  # one folder for every example, removed at exit


def _write(lines: list[str]) -> Path:
    path = Path(_TMP.name) / "dets.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path


def _valid(rec: dict) -> bool:
    box = rec["box2d"]
    return (box.shape == (4,) and np.all(np.isfinite(box)) and box[2] > box[0] and box[3] > box[1]
            and 0.0 <= rec["score"] <= 1.0 and isinstance(rec["label"], str) and isinstance(rec["camera"], str))


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(record, min_size=1, max_size=8))
def test_detections_parser_accepts_only_valid_records(records):
    path = _write([json.dumps(r, allow_nan=True) for r in records])
    kept = load_detections(path, skip_invalid=True)  # never raises on bad records
    flat = [r for rs in kept.values() for r in rs]
    assert all(_valid(r) for r in flat)
    try:
        strict = load_detections(path)
    except DataError as exc:
        assert "invalid detection records" in str(exc) and str(path) in str(exc)
        assert len(flat) < len(records)
    else:
        assert sum(map(len, strict.values())) == len(records) == len(flat)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.text(max_size=40), min_size=1, max_size=5))
def test_detections_parser_on_garbage_text(lines):
    path = _write(lines)
    try:
        load_detections(path, skip_invalid=True)
    except DataError as exc:
        assert str(path) in str(exc)


def _camera(yaw: float, height: float):
    """A forward camera at the LiDAR origin looking along LiDAR yaw ``yaw``, raised by ``height``."""
    c, s = np.cos(yaw), np.sin(yaw)
    cam2lidar = np.eye(4)
    cam2lidar[:3, :3] = np.column_stack([[s, -c, 0], [0, 0, -1], [c, s, 0]])  # x right, y down, z forward
    cam2lidar[:3, 3] = [0, 0, height]
    lidar2cam = np.linalg.inv(cam2lidar)
    return np.array([[1266.0, 0, 816.0], [0, 1266.0, 491.0], [0, 0, 1]]), lidar2cam, (1600, 900)


@settings(max_examples=150, deadline=None)
@given(box_rows(), st.floats(-np.pi, np.pi), st.floats(-1.0, 2.0))
def test_projection_of_any_box_is_finite_and_inside_the_image(bxs, yaw, height):
    """Boxes in front, behind, around or straddling the camera: visible ones get a finite 2D box inside the
    image, the others are marked invisible; nothing is NaN."""
    intr, lidar2cam, size = _camera(yaw, height)
    b2d, visible = project_boxes(bxs, intr, lidar2cam, size)
    assert b2d.shape == (len(bxs), 4) and visible.shape == (len(bxs),)
    v = b2d[visible]
    assert np.all(np.isfinite(v))
    assert np.all(v[:, 0] >= 0) and np.all(v[:, 1] >= 0) and np.all(v[:, 2] <= size[0]) and np.all(v[:, 3] <= size[1])
    assert np.all(v[:, 2] >= v[:, 0]) and np.all(v[:, 3] >= v[:, 1])


@settings(max_examples=100, deadline=None)
@given(box_rows(), box_rows())
def test_ious_are_bounded_and_points_in_boxes_total(a, b):
    for fn in (bev_iou, iou_3d):
        m = fn(a, b)
        assert m.shape == (len(a), len(b)) and np.all(np.isfinite(m)) and np.all((m >= -1e-9) & (m <= 1 + 1e-9))
    two = np.concatenate([a[:, :2] - a[:, 3:5] / 2, a[:, :2] + a[:, 3:5] / 2], axis=1)
    m2 = iou_2d(two, two)
    assert np.allclose(np.diag(m2), 1.0)
    pts = np.random.default_rng(0).uniform(-60, 60, (500, 3))
    inside = points_in_boxes(pts, a)
    assert inside.shape == (500, len(a)) and inside.dtype == bool
