"""IMCV batched per frame (issue 25) gives the boxes of IMCV one detection at a time: every seed of every detection
merged side by side, every merged cluster placed on the lattice in one batch, every multi-view object reselected in
one batch. Pinned on frames of every shared set and the synthetic world, and on the batched pieces alone."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hqov3d.classes import NUSCENES_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.geometry.camera import Camera
from hqov3d.localizer import (
    GroundModel,
    LocalizerConfig,
    cluster_candidates,
    fit_box,
    merge_clusters,
    merge_steps,
    run_merges,
)
from hqov3d.pipeline.generators import imcv
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.runner import RunOptions
from hqov3d.seeker import SeekerConfig
from hqov3d.selector import LatticeProblem, SelectorConfig, select_many
from tests.support.scenes import CAMERA, road_points, surface_points
from tests.support.shared import DATA, need

NUSCENES = DATA / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl"
SETS = {"kitti": (DATA / "kitti", ("Car", "Pedestrian", "Cyclist", "Truck")),
        "kitti_tracking": (DATA / "kitti_tracking", ("Car", "Van", "Pedestrian", "Cyclist")),
        "nuscenes novel": (NUSCENES, None), "nuscenes all ten": (NUSCENES, NUSCENES_CLASSES),
        "argoverse": (DATA / "argoverse1", None)}


def _one_at_a_time(self, inp):
    """The generator before batching: each detection localized and placed on its own, seed by seed."""
    out = []
    for det in inp.detections:
        view = imcv.detection_view(det)
        out.append((view, *self._localize(det, inp, view)))
    return out


def _proposals(path, classes, out, limit=4) -> dict:
    cfg = ProposeConfig(method="imcv", seeker=SeekerConfig(seeker="gt2d"),
                        **({} if classes is None else {"classes": tuple(classes)}))
    run_propose(DatasetSpec(str(path)), cfg, out, RunOptions(limit=limit), progress=False)
    return {fid: [json.dumps(p.to_json(), sort_keys=True) for p in rec.proposals] + [len(rec.skipped)]
            for fid, rec in read_records(out).items()}


@pytest.mark.parametrize("name", list(SETS))
def test_batched_frame_gives_the_boxes_of_one_detection_at_a_time(name, tmp_path, monkeypatch):
    path, classes = SETS[name]
    need(path)
    batched = _proposals(path, classes, tmp_path / "batched")
    monkeypatch.setattr(imcv.IMCVGenerator, "_localize_frame", _one_at_a_time)
    alone = _proposals(path, classes, tmp_path / "alone")
    assert batched == alone and any(len(v) > 1 for v in batched.values())


def test_batched_frame_on_the_synthetic_world(synth_world, tmp_path, monkeypatch):
    batched = _proposals(synth_world, NUSCENES_CLASSES, tmp_path / "batched", limit=3)
    monkeypatch.setattr(imcv.IMCVGenerator, "_localize_frame", _one_at_a_time)
    assert batched == _proposals(synth_world, NUSCENES_CLASSES, tmp_path / "alone", limit=3)


def _scene(seed: int):
    """A car's returns with some clutter behind it, its ground and a 2D box around its projection."""
    rng = np.random.default_rng(seed)
    car = np.array([12.0 + 4 * seed, rng.uniform(-3, 3), -1.0, 4.4, 1.8, 1.6, rng.uniform(-np.pi, np.pi)])
    pts = np.concatenate([surface_points(car, rng, 40 + 60 * seed), car[:3] + rng.normal(0, 2.5, (30, 3))])
    ground = GroundModel.fit(np.concatenate([road_points(rng, slope=0.0), pts]))
    proj, _ = CAMERA.project_boxes(car[None])
    return pts, ground, proj[0] + rng.uniform(-8, 8, 4)


def test_lattice_batch_is_each_problem_alone():
    cams = [CAMERA, Camera("other", CAMERA.intrinsics, CAMERA.lidar2cam, CAMERA.image_size)]
    problems = []
    for seed in range(4):
        pts, ground, box2d = _scene(seed)
        views = [(box2d, cams[seed % 2])] + ([(box2d + 3, cams[1])] if seed == 3 else [])
        problems.append(LatticeProblem(pts[: 20 + 30 * seed], fit_box(pts), views, np.array([4.6, 1.9, 1.7])))
    cfg = SelectorConfig()
    together = select_many(problems, ground, cfg)
    for problem, sel in zip(problems, together):
        alone = select_many([problem], ground, cfg)[0]
        assert np.array_equal(sel.box, alone.box) and np.array_equal(sel.starts, alone.starts)
        assert (sel.s_pts, sel.s_iou, sel.s_total) == (alone.s_pts, alone.s_iou, alone.s_total)


def test_merges_side_by_side_are_each_merge_alone():
    cfg = LocalizerConfig()
    prior = np.array([4.6, 1.9, 1.7])
    runs = []
    for seed in range(3):
        pts, _, box2d = _scene(seed)
        proj = CAMERA.project_points(pts)
        clusters = cluster_candidates(pts, proj.uv, box2d, cfg)
        for k in range(min(cfg.seed_attempts, len(clusters.order))):
            runs.append((clusters, k, box2d))
    together = run_merges([merge_steps(c, k, prior, cfg) for c, k, _ in runs], [(b, CAMERA) for _, _, b in runs])
    assert len(together) >= 6
    for (clusters, k, box2d), loc in zip(runs, together):
        alone = merge_clusters(clusters, k, box2d, CAMERA, prior, cfg)
        assert np.array_equal(loc.indices, alone.indices) and np.array_equal(loc.box, alone.box)
        assert (loc.s_iou, loc.s_geo, loc.merged) == (alone.s_iou, alone.s_geo, alone.merged)


@pytest.mark.slow
def test_writing_nuscenes_results_does_not_import_the_devkit(tmp_path):
    """The devkit's import costs a second a process; propose writes results_nusc.json without it."""
    need(NUSCENES)
    code = ("import sys; from pathlib import Path; from hqov3d.data import DatasetSpec; "
            "from hqov3d.pipeline.propose import ProposeConfig, run_propose; from hqov3d.seeker import SeekerConfig; "
            f"run_propose(DatasetSpec({str(NUSCENES)!r}), ProposeConfig(seeker=SeekerConfig(seeker='gt2d')), "
            f"Path({str(tmp_path / 'out')!r}), progress=False); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'nuscenes'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
    results = json.loads((tmp_path / "out" / "results_nusc.json").read_text())["results"]
    assert sum(len(v) for v in results.values()) > 0
