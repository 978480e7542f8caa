"""``--backend ray`` on a local Ray instance writes exactly what the local backend writes."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hqov3d.classes import NOVEL_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.run_summary import read_run_summary
from hqov3d.denoiser.train import train_denoiser
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.refine import run_refine
from hqov3d.pipeline.runner import RunOptions
from tests.support.denoiser import small_denoiser_config

pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'hqov3d[ray]'")


def _boxes(folder):
    out = {}
    for path in sorted((folder / "frames").glob("*.json")):
        rec = json.loads(path.read_text())
        out[rec["frame_id"]] = (rec["status"], [(p["box"], p["name"], p["score"]) for p in rec.get("proposals", [])])
    return out


@pytest.mark.slow
def test_ray_backend_matches_local_for_propose_and_refine(synth_world, tmp_path):
    spec = DatasetSpec(str(synth_world))
    cfg = ProposeConfig(classes=NOVEL_CLASSES + ("car",))
    local, ray_out = tmp_path / "local", tmp_path / "ray"
    run_propose(spec, cfg, local, progress=False)
    proc = subprocess.run([sys.executable, "-m", "hqov3d.cli", "propose", str(synth_world), "--classes",
                           ",".join(cfg.classes), "--backend", "ray", "--workers", "2", "--out", str(ray_out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _boxes(ray_out) == _boxes(local) and len(_boxes(local)) == 6
    assert (ray_out / "results_nusc.json").read_bytes() == (local / "results_nusc.json").read_bytes()
    summary = read_run_summary(ray_out)
    assert summary.backend == "ray" and summary.processed == 6 and not summary.failed

    ckpt = tmp_path / "ckpt"
    train_denoiser(DatasetSpec(str(synth_world), split="synth_train"), small_denoiser_config(epochs=1), ckpt,
                   progress=False)
    run_refine(local, spec, ckpt, tmp_path / "ref-local", progress=False)
    summary = run_refine(local, spec, ckpt, tmp_path / "ref-ray", run=RunOptions(workers=2, backend="ray"),
                         progress=False)
    assert summary.processed == 6 and not summary.failed
    # torch's CPU kernels sum in an order that depends on the thread count (Ray runs a task on 1 thread):
    # refined boxes agree to float precision, not bit for bit
    ray_boxes, local_boxes = _boxes(tmp_path / "ref-ray"), _boxes(tmp_path / "ref-local")
    assert ray_boxes.keys() == local_boxes.keys() and len(local_boxes) == 6
    compared = 0
    for fid, (status, boxes) in local_boxes.items():
        assert ray_boxes[fid][0] == status and len(ray_boxes[fid][1]) == len(boxes)
        for (b1, n1, s1), (b2, n2, s2) in zip(ray_boxes[fid][1], boxes):
            assert n1 == n2 and s1 == pytest.approx(s2, abs=1e-4)
            np.testing.assert_allclose(b1, b2, atol=1e-4)
            compared += 1
    assert compared > 0
    again = run_propose(spec, cfg, ray_out, run=RunOptions(workers=2, backend="ray"), progress=False)
    assert again.processed == 0  # resumption is the same as with the local backend


def test_unknown_backend():
    with pytest.raises(ValueError, match="backend must be one of local, ray"):
        RunOptions(backend="spark")


def test_a_missing_ray_is_a_one_line_error(monkeypatch):
    import sys

    from hqov3d.errors import ConfigError
    from hqov3d.pipeline.ray_backend import map_items

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as where it is not installed
    with pytest.raises(ConfigError, match="needs Ray: pip install"):
        list(map_items(lambda item: [], [1], ()))


@pytest.mark.slow
def test_a_task_whose_worker_dies_is_a_failed_frame_not_a_lost_run():
    import os

    from hqov3d.pipeline.ray_backend import map_items

    die = lambda code: os._exit(code)  # noqa: E731  (a lambda travels by value to the worker)
    results = dict(map_items(die, [3], (), num_cpus=1, max_retries=0))  # the worker process exits
    assert isinstance(results[3], str) and "ray task failed" in results[3]
