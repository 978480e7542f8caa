"""``hqov3d review`` builds a self-contained page: per-frame data apart from the index, images copied, resumable,
never inside its inputs, another run's page refused without --overwrite."""
from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hqov3d.cli import app
from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.errors import DataError
from hqov3d.pipeline.review import ReviewConfig, build_review


def _js(path, prefix):
    text = path.read_text()
    assert text.startswith(prefix)
    return json.loads(text[len(prefix):].rstrip().rstrip(";").rstrip(")"))


def test_page_files_and_resume(synth_world, review_run, page_dir):
    index = _js(page_dir / "index.js", "window.HQOV3D_REVIEW_INDEX = ")
    records = read_records(review_run)
    assert [e["id"] for e in index["frames"]] and {e["id"] for e in index["frames"]} == set(records)
    e = index["frames"][0]
    payload = _js(page_dir / e["f"], "HQOV3D_REVIEW.frame(")
    assert payload["id"] == e["id"] and len(payload["proposals"]) == len(records[e["id"]].proposals) == len(e["p"])
    assert [p["key"] for p in payload["proposals"]] == [r[4] for r in e["p"]]
    pts = np.frombuffer(base64.b64decode(payload["points"]["b64"]), "<i2").reshape(-1, 3)
    assert len(pts) == payload["points"]["n"] > 1000 and np.abs(pts[:, :2]).max() <= 8000  # cm within 80 m
    assert len(payload["cameras"]) == 6
    for cam in payload["cameras"]:
        assert cam["img"] and (page_dir / cam["img"]).is_file() and cam["w"] <= 800  # copied: no dataset path
    assert all(k in (page_dir / "index.html").read_text() for k in ("index.js", "assets/review.js"))
    again = build_review(review_run, DatasetSpec(str(synth_world)), page_dir, progress=False)
    assert again.resumed and again.written == 0


def test_review_refuses_inputs_and_other_pages(synth_world, review_run, page_dir, tmp_path):
    with pytest.raises(DataError, match="inside its input RUN"):
        build_review(review_run, DatasetSpec(str(synth_world)), review_run / "page", progress=False)
    with pytest.raises(DataError, match="--overwrite"):
        build_review(review_run, DatasetSpec(str(synth_world)), page_dir, ReviewConfig(image_width=320),
                     progress=False)
    res = CliRunner().invoke(app, ["review", str(review_run), "--data", str(synth_world), "--out",
                                   str(tmp_path / "p"), "--limit", "1", "--set", "image_width=320"])
    assert res.exit_code == 0, res.output
    index = _js(tmp_path / "p" / "index.js", "window.HQOV3D_REVIEW_INDEX = ")
    assert len(index["frames"]) == 1 and "1 frames" in res.output
