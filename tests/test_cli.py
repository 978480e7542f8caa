"""The command line as a user runs it."""
from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from hqov3d.cli import app

runner = CliRunner()


@pytest.mark.slow
def test_synth_info_show(tmp_path):
    out = tmp_path / "world"
    res = runner.invoke(app, ["synth", "--out", str(out), "--scenes", "1", "--seed", "5", "--samples-per-scene", "1",
                              "--sweeps-per-sample", "0", "--set", "density=0.5"])
    assert res.exit_code == 0, res.output
    assert "wrote 1 frames in 1 scenes" in res.output
    summary = json.loads((out / "synth_summary.json").read_text())
    assert summary["points_per_frame"]["mean"] > 25_000
    res = runner.invoke(app, ["info", str(out)])
    assert res.exit_code == 0, res.output
    assert "dataset      nuscenes" in res.output and "frames       1" in res.output and "CAM_FRONT" in res.output
    res = runner.invoke(app, ["show", str(out), "--frame", "0", "--out", str(tmp_path / "pics")])
    assert res.exit_code == 0, res.output
    pngs = sorted(p.name for p in (tmp_path / "pics").glob("*.png"))
    assert len(pngs) == 7 and any(p.endswith("_bev.png") for p in pngs)


def test_config_file_and_bad_keys(tmp_path):
    cfg = tmp_path / "synth.toml"
    cfg.write_text("[synth]\nscenes = 1\nsamples_per_scene = 1\nsweeps_per_sample = 0\n[synth.lidar]\n"
                   "azimuth_steps = 720\n")
    res = runner.invoke(app, ["synth", "--out", str(tmp_path / "w"), "--config", str(cfg)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["synth", "--out", str(tmp_path / "w2"), "--set", "lidar.nope=1"])
    assert res.exit_code != 0 and "unknown config keys ['lidar.nope']" in str(res.exception)


def test_real_data_info(nuscenes_demo_info, kitti_root):
    res = runner.invoke(app, ["info", str(nuscenes_demo_info)])
    assert res.exit_code == 0 and "boxes        69" in res.output and "pedestrian" in res.output
    res = runner.invoke(app, ["info", str(kitti_root.parent)])
    assert res.exit_code == 0 and "dataset      kitti" in res.output and "Car" in res.output


def test_bad_path_is_a_clear_error(tmp_path):
    res = runner.invoke(app, ["info", str(tmp_path / "missing")])
    assert res.exit_code != 0
    assert "does not exist" in str(res.exception)


@pytest.mark.slow
def test_entry_point_exit_code_and_message(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "hqov3d.cli", "info", str(tmp_path / "missing")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert f"{tmp_path / 'missing'}: does not exist" in proc.stderr
