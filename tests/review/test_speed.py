"""How fast the review page opens a 1,000-frame run and steps frame to frame (measured and printed, not asserted:
timings depend on the machine). ``pytest tests/review/test_speed.py -s`` prints the numbers.

The 1,000 frames are the synthetic run's page frames, each copied under a new id (its own data file; 6 cameras of
800 px JPEGs, the points of a 32-beam sweep), so every step loads and decodes a frame file as on a real run."""
from __future__ import annotations

import json
import shutil
import statistics
import time

import pytest

READY = "window.__review && window.__review.ready && document.body.dataset.ready === '1'"


@pytest.mark.slow
def test_open_and_step_times_of_a_1000_frame_run(browser, page_dir, tmp_path):
    head, body = (page_dir / "index.js").read_text().split("=", 1)
    index = json.loads(body.rstrip().rstrip(";"))
    out = tmp_path / "big"
    shutil.copytree(page_dir, out, ignore=shutil.ignore_patterns("frames"))
    (out / "frames").mkdir()
    base = index["frames"]
    texts = {e["id"]: (page_dir / e["f"]).read_text() for e in base}
    frames = []
    for k in range(1000):
        e = dict(base[k % len(base)])
        fid = f"{k:04d}-{e['id']}"
        text = texts[e["id"]].replace(json.dumps(e["id"]), json.dumps(fid), 1)
        (out / "frames" / f"f{k:04d}.js").write_text(text)
        frames.append({**e, "id": fid, "f": f"frames/f{k:04d}.js"})
    index["frames"] = frames
    (out / "index.js").write_text(head + "=" + json.dumps(index) + ";\n")

    page = browser.new_page(viewport={"width": 1500, "height": 950})
    t = time.perf_counter()
    page.goto((out / "index.html").as_uri())
    page.wait_for_function(READY, timeout=60000)
    wall_open = time.perf_counter() - t
    walls = []
    for _ in range(40):
        before = page.evaluate("document.body.dataset.frame")
        t = time.perf_counter()
        page.keyboard.press("ArrowRight")
        page.wait_for_function(f"{READY} && document.body.dataset.frame !== {json.dumps(before)}", timeout=10000)
        walls.append((time.perf_counter() - t) * 1000)
    timing = page.evaluate("window.__review")
    page.close()
    steps = timing["steps"][1:]
    data = [s["dataMs"] for s in steps]
    images = [s["imagesMs"] for s in steps if s["imagesMs"] is not None]

    def p95(v):
        return sorted(v)[int(0.95 * (len(v) - 1))]

    print(f"\n1,000-frame review page ({len(index['frames'])} frames, index.js "
          f"{(out / 'index.js').stat().st_size / 1024:.0f} KiB):"
          f"\n  open: list ready {timing['openMs']:.0f} ms after navigation, first frame drawn "
          f"{timing['firstFrameMs']:.0f} ms, its images loaded {wall_open * 1000:.0f} ms (wall, Playwright)"
          f"\n  step ({len(steps)} steps): frame drawn median {statistics.median(data):.0f} ms / p95 {p95(data):.0f} "
          f"ms; images loaded median {statistics.median(images):.0f} ms / p95 {p95(images):.0f} ms; "
          f"wall per step incl. Playwright median {statistics.median(walls):.0f} ms")
    assert len(steps) == 40  # measured, not asserted: a slow machine is no failure
