"""The Python API page runs as written: every ```python block of docs/api.md, in order, in one namespace, in a
temporary folder (what a reader copying them would do)."""
from __future__ import annotations

import os
import re
from pathlib import Path

from tests.support.shared import SHARED, need

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def _blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_page_has_examples():
    assert len(_blocks(DOC.read_text())) >= 5


def test_every_example_of_the_python_api_page_runs(tmp_path, monkeypatch, capsys):
    need(SHARED / "data" / "kitti" / "training")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HQOV3D_SHARED", str(SHARED))
    namespace: dict = {}
    ran = 0
    for i, block in enumerate(_blocks(DOC.read_text())):
        exec(compile(block, f"{DOC.name} block {i + 1}", "exec"), namespace)  # noqa: S102  (our own docs)
        ran += 1
    assert ran == len(_blocks(DOC.read_text())) and (tmp_path / "out" / "kitti-imcv" / "summary.json").is_file()
    assert "mean BEV IoU" in capsys.readouterr().out
    assert os.environ["HQOV3D_SHARED"] == str(SHARED)
