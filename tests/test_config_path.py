"""One way to configure every command: defaults <- --config table <- --set <- flags (sugar for --set)."""
from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from hqov3d.cli import app
from hqov3d.cli.options import command_values, dataset_spec
from hqov3d.data.run_summary import read_run_summary
from hqov3d.errors import ConfigError

runner = CliRunner()
COMMANDS = ("synth", "info", "show", "propose", "train-denoiser", "refine", "export", "evaluate", "compare")


@pytest.mark.parametrize("command", COMMANDS)
def test_every_configurable_command_takes_config_and_set(command):
    res = runner.invoke(app, [command, "--help"], terminal_width=200)
    assert res.exit_code == 0, res.output
    assert "--config" in res.output and "--set" in res.output


def test_flags_override_set_which_overrides_the_file(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[propose]\nmethod = "baseline"\nnms_iou = 0.2\n[propose.data]\nsplit = "a"\nsweeps = 3\n'
                   '[propose.run]\nworkers = 2\n')
    values = command_values("propose", cfg, ["data.split=b", "nms_iou=0.3"], method="imcv", data={"sweeps": None})
    assert values["method"] == "imcv" and values["nms_iou"] == 0.3  # a flag beats the file; --set beats it too
    assert values["data"] == {"split": "b", "sweeps": 3} and values["run"] == {"workers": 2}
    spec = dataset_spec(tmp_path, values)
    assert (spec.path, spec.split, spec.sweeps, spec.format) == (str(tmp_path), "b", 3, "auto")


def test_bad_data_keys_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown config keys \\['data.nope'\\]"):
        dataset_spec(tmp_path, {"data": {"nope": 1}})
    with pytest.raises(ConfigError, match="DATA argument"):
        dataset_spec(tmp_path, {"data": {"path": "/elsewhere"}})
    res = runner.invoke(app, ["info", str(tmp_path), "--set", "data.sweeps=many"])
    assert res.exit_code != 0 and "data.sweeps must be an integer" in str(res.exception)


def test_set_reaches_the_data_and_run_tables_of_a_real_run(tmp_path, kitti_root):
    cfg = tmp_path / "kitti.toml"
    cfg.write_text('[propose]\nclasses = ["Car"]\n[propose.run]\nlimit = 2\n')
    res = runner.invoke(app, ["propose", str(kitti_root.parent), "--out", str(tmp_path / "p"), "--config", str(cfg),
                              "--set", "data.nonfinite=drop"])
    assert res.exit_code == 0, res.output
    summary = read_run_summary(tmp_path / "p")
    assert summary.frames == 2 and summary.dataset["nonfinite"] == "drop"
    assert summary.classes == ["Car"] and summary.config["classes"] == ["Car"]
    res = runner.invoke(app, ["evaluate", str(tmp_path / "p"), "--data", str(kitti_root.parent),
                              "--out", str(tmp_path / "e"), "--set", "pictures=false", "--set", "min_points=5"])
    assert res.exit_code == 0, res.output
    metrics = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert metrics["config"]["evaluate"]["min_points"] == 5 and not (tmp_path / "e" / "pr_curves.png").exists()
