"""Settings a user gets wrong, in a config file or a ``--set``: one line naming the key, exit 2, before any work.

Every command builds its settings through one path (``hqov3d/config.py``): wrong types, NaN, values outside a
field's range and a table given as a value (or a value as a table) are refused there, whichever command reads them.
"""
from __future__ import annotations

import logging
import sys

import pytest

from hqov3d.cli import main
from tests.support.shared import KITTI_ROOT, need


def _main(argv: list[str], monkeypatch, caplog) -> tuple[int, list[str]]:
    """The command line as ``hqov3d`` runs it, in this process: its exit code and its ERROR lines."""
    monkeypatch.setattr(sys, "argv", ["hqov3d", *argv])
    caplog.clear()
    with caplog.at_level(logging.ERROR), pytest.raises(SystemExit) as stop:
        main()
    return stop.value.code, [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]

#: (command, its table in a config file, the file's table body, the key the error must name)
CASES = [
    ("propose", "propose", "data = 7", "data"),                       # a sub-table given as a value
    ("propose", "propose", "run = [2]", "run"),
    ("propose", "propose", 'selector = "fast"', "selector"),
    ("propose", "propose.selector", "alpha_pts = inf", "alpha_pts"),
    ("propose", "propose.selector", "num_yaws = 2.5", "num_yaws"),
    ("propose", "propose.sizes", 'mode = "guess"', "mode"),
    ("propose", "propose.run", "workers = 0", "workers"),
    ("propose", "propose", "nms_iou = -0.5", "nms_iou"),
    ("propose", "propose", "priors = {Car = [4.0, nan, 1.5]}", "priors"),
    ("propose", "propose", "priors = {Car = [4.0, -1.7, 1.5]}", "priors"),
    ("propose", "propose", "classes = {Car = 1}", "classes"),
    ("propose", "propose.data", "sweeps = -3", "sweeps"),
    ("export", "export", "score_threshold = -inf", "score_threshold"),
    ("export", "export", "score_threshold = 1979-05-27", "score_threshold"),
    ("track", "track", "max_gap_s = 0", "max_gap_s"),
    ("track", "track", "max_gap_s = nan", "max_gap_s"),
    ("review", "review", "bev_range = -80", "bev_range"),
    ("review", "review", 'bev_range = "far"', "bev_range"),
]


def _argv(command: str, data: str, run: str, out: str, config: str) -> list[str]:
    if command == "propose":
        return ["propose", data, "--classes", "Car", "--out", out, "--config", config]
    return [command, run, "--data", data, "--out", out, "--config", config]


@pytest.mark.parametrize("command,table,body,key", CASES, ids=[f"{c[0]}-{c[2]}" for c in CASES])
def test_a_bad_setting_is_one_line_naming_its_key(tmp_path, monkeypatch, caplog, command, table, body, key):
    data = need(KITTI_ROOT / "training")
    run = tmp_path / "run"
    run.mkdir()
    config = tmp_path / "settings.toml"
    config.write_text(f"[{table}]\n{body}\n")
    code, errors = _main(_argv(command, str(data), str(run), str(tmp_path / "out"), str(config)), monkeypatch, caplog)
    assert code == 2 and len(errors) == 1 and key in errors[0], (code, errors)
    assert not (tmp_path / "out").exists()  # refused before any work


def test_set_overrides_are_checked_like_the_file(tmp_path, monkeypatch, caplog):
    data = need(KITTI_ROOT / "training")
    for item, key in (("run=3", "run"), ("data.sweeps=-1", "sweeps"), ("selector.alpha_pts=nan", "alpha_pts")):
        code, errors = _main(["propose", str(data), "--classes", "Car", "--out", str(tmp_path / "out"), "--set", item],
                             monkeypatch, caplog)
        assert code == 2 and len(errors) == 1 and key in errors[0], (item, code, errors)
    assert not (tmp_path / "out").exists()
