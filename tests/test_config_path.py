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


@pytest.mark.parametrize("setting, message", [
    ("nms_iou=nan", "nms_iou must be a number, got NaN"),
    ("selector.num_yaws=-1", "selector.num_yaws must be >= 0, got -1"),
    ('method="magic"', "method must be one of imcv, baseline, baseline-ray, got 'magic'"),
    ("seeker.score_threshold=2.0", "seeker.score_threshold must be <= 1, got 2.0"),
    ('selector.size_scales=["a"]', "selector.size_scales[0] must be a number, got 'a'"),
    ("localizer.seed_attempts=1.5", "localizer.seed_attempts must be an integer, got 1.5"),
    ("selector.fit.elite=99", "selector.fit.elite must be in [1, population = 16], got 99"),
    ("priors.car=[1.0, 2.0]", "priors.car must hold 3 values"),
    ("confidence.imcv=[1.0, inf, 0.0, 0.0]", "confidence.imcv must be 4 finite numbers"),
])
def test_every_setting_is_checked_where_it_is_declared_and_named_by_its_key(setting, message):
    import re

    from hqov3d.config import build, parse_overrides
    from hqov3d.pipeline.propose import ProposeConfig

    with pytest.raises(ConfigError, match=re.escape(message)):
        build(ProposeConfig, parse_overrides([setting]))


def test_every_config_class_is_validated_in_the_one_place():
    import dataclasses
    import importlib
    from pathlib import Path

    import hqov3d
    from hqov3d.config import Settings

    root = Path(hqov3d.__file__).parent
    configs = set()
    for path in sorted(root.rglob("*.py")):
        if path.name == "__main__.py":
            continue
        parts = ("hqov3d",) + path.relative_to(root).with_suffix("").parts
        module = importlib.import_module(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
        for name, obj in vars(module).items():
            if isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == module.__name__ \
                    and (name.endswith("Config") or name in ("RunOptions", "DatasetSpec", "LidarSpec")):
                configs.add(obj)
    assert len(configs) == 25  # every command's settings and their parts
    assert not [c.__name__ for c in configs if not issubclass(c, Settings)]
