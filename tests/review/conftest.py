"""What the review tests share: a small synthetic run (the synthetic world proposed with GT2D for all ten classes),
its review page, and Debian's Chromium driven by Playwright (skipped, saying why, where either is missing)."""
from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.browser import CHROMIUM_ARGS, chromium_path


@pytest.fixture(scope="session")
def review_run(synth_world, tmp_path_factory) -> Path:
    from hqov3d.classes import NUSCENES_CLASSES
    from hqov3d.data import DatasetSpec
    from hqov3d.pipeline.propose import ProposeConfig, run_propose

    out = tmp_path_factory.mktemp("review_run") / "run"
    run_propose(DatasetSpec(str(synth_world)), ProposeConfig(classes=NUSCENES_CLASSES), out, progress=False)
    return out


@pytest.fixture(scope="module")
def browser():
    exe = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("Playwright for Python is not installed (pip install -c requirements.lock -e '.[dev]')")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def page_dir(synth_world, review_run, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("review_page") / "page"
    from hqov3d.data import DatasetSpec
    from hqov3d.pipeline.review import build_review

    build_review(review_run, DatasetSpec(str(synth_world)), out, progress=False)
    return out


@pytest.fixture(scope="session")
def tracked_run(synth_world, review_run, tmp_path_factory) -> Path:
    """``review_run`` tracked (``hqov3d track``): every confirmed box carries a track id."""
    from hqov3d.data import DatasetSpec
    from hqov3d.pipeline.track import run_track

    out = tmp_path_factory.mktemp("tracked_run") / "run"
    run_track(review_run, DatasetSpec(str(synth_world)), out, progress=False)
    return out


@pytest.fixture(scope="module")
def tracked_page(synth_world, tracked_run, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tracked_page") / "page"
    from hqov3d.data import DatasetSpec
    from hqov3d.pipeline.review import build_review

    build_review(tracked_run, DatasetSpec(str(synth_world)), out, progress=False)
    return out
