"""How fast the review page opens a run of 1,000 frames and steps frame to frame, in headless Chromium.

    .venv/bin/python bench/review_speed.py [--frames 1000] [--steps 40] [--json bench/results/review_speed.json]

The page is the one ``hqov3d review`` builds for a small synthetic run (3 scenes of 2 keyframes with 2 sweeps each,
seed 7, proposed with GT2D for all ten classes), its frames copied under new ids up to ``--frames`` frames, each its
own data file (6 cameras of 800 px JPEGs, the points of a 32-beam sweep), so every step loads and decodes a frame
file as on a real run. Debian's Chromium, driven by Playwright for Python, opens it from disk:

* open: the page's own timings (list ready after navigation, first frame drawn) and the wall time until the first
  frame's images are loaded;
* step: ``--steps`` presses of ArrowRight, each waited for until the next frame is drawn; the page's timings per step
  (frame drawn, images loaded) and the wall time per step, Playwright included.

Timings depend on the machine and its load: compare numbers of one run, on one machine. (This was
tests/review/test_speed.py, a test whose only assertion was the step count.)
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from hqov3d.classes import NUSCENES_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.review import build_review
from hqov3d.synth.world import SynthConfig, generate_world

READY = "window.__review && window.__review.ready && document.body.dataset.ready === '1'"
# the browser tests' flags (tests/support/browser.py)
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def find_chromium(given: str | None) -> str:
    for name in ([given] if given else ["/usr/bin/chromium", "chromium", "chromium-browser"]):
        found = shutil.which(name)
        if found:
            return found
    raise SystemExit(f"no Chromium browser found ({given or 'chromium'}): Debian: apt-get install chromium "
                     "(make browser installs it as root), or give --chromium PATH")


def build_page(work: Path) -> Path:
    """The review page of the small synthetic run (the review tests' run and page)."""
    world = work / "world"
    generate_world(world, SynthConfig(scenes=3, samples_per_scene=2, sweeps_per_sample=2, seed=7), progress=False)
    run = work / "run"
    run_propose(DatasetSpec(str(world)), ProposeConfig(classes=NUSCENES_CLASSES), run, progress=False)
    page = work / "page"
    build_review(run, DatasetSpec(str(world)), page, progress=False)
    return page


def big_page(page_dir: Path, out: Path, frames: int) -> Path:
    """``page_dir`` with its frames copied under new ids (``0000-<id>``, ...) up to ``frames`` frames, in ``out``."""
    head, body = (page_dir / "index.js").read_text().split("=", 1)
    index = json.loads(body.rstrip().rstrip(";"))
    shutil.copytree(page_dir, out, ignore=shutil.ignore_patterns("frames"))
    (out / "frames").mkdir()
    base = index["frames"]
    texts = {e["id"]: (page_dir / e["f"]).read_text() for e in base}
    listed = []
    for k in range(frames):
        e = dict(base[k % len(base)])
        fid = f"{k:04d}-{e['id']}"
        text = texts[e["id"]].replace(json.dumps(e["id"]), json.dumps(fid), 1)
        (out / "frames" / f"f{k:04d}.js").write_text(text)
        listed.append({**e, "id": fid, "f": f"frames/f{k:04d}.js"})
    index["frames"] = listed
    (out / "index.js").write_text(head + "=" + json.dumps(index) + ";\n")
    return out


def measure(exe: str, page_dir: Path, steps: int) -> dict:
    """Open ``page_dir/index.html`` and step ``steps`` frames forward: the page's timings and the wall times."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            t = time.perf_counter()
            page.goto((page_dir / "index.html").as_uri())
            page.wait_for_function(READY, timeout=60000)
            wall_open = time.perf_counter() - t
            walls = []
            for _ in range(steps):
                before = page.evaluate("document.body.dataset.frame")
                t = time.perf_counter()
                page.keyboard.press("ArrowRight")
                page.wait_for_function(f"{READY} && document.body.dataset.frame !== {json.dumps(before)}",
                                       timeout=10000)
                walls.append((time.perf_counter() - t) * 1000)
            timing = page.evaluate("window.__review")
            page.close()
        finally:
            browser.close()
    return {"timing": timing, "wall_open_ms": wall_open * 1000, "wall_step_ms": walls}


def p95(values: list[float]) -> float:
    return sorted(values)[int(0.95 * (len(values) - 1))]


def summarise(raw: dict, steps: int) -> dict:
    timing = raw["timing"]
    per_step = timing["steps"][1:]  # the first entry is the opening frame
    if len(per_step) != steps:
        raise SystemExit(f"the page recorded {len(per_step)} steps, not the {steps} stepped")
    data = [s["dataMs"] for s in per_step]
    images = [s["imagesMs"] for s in per_step if s["imagesMs"] is not None]
    walls = raw["wall_step_ms"]

    def stats(values: list[float]) -> dict:
        return {"median_ms": statistics.median(values), "p95_ms": p95(values), "n": len(values)} if values else \
            {"median_ms": None, "p95_ms": None, "n": 0}

    return {"open": {"list_ready_ms": timing["openMs"], "first_frame_drawn_ms": timing["firstFrameMs"],
                     "first_images_loaded_wall_ms": raw["wall_open_ms"]},
            "step": {"frame_drawn": stats(data), "images_loaded": stats(images), "wall_incl_playwright": stats(walls)}}


def table(result: dict) -> str:
    def ms(v) -> str:
        return "-" if v is None else f"{v:.0f}"

    o, s = result["open"], result["step"]
    rows = [("open: list ready after navigation", o["list_ready_ms"], None),
            ("open: first frame drawn", o["first_frame_drawn_ms"], None),
            ("open: first frame's images loaded (wall, Playwright)", o["first_images_loaded_wall_ms"], None),
            (f"step: frame drawn ({s['frame_drawn']['n']} steps)", s["frame_drawn"]["median_ms"],
             s["frame_drawn"]["p95_ms"]),
            (f"step: images loaded ({s['images_loaded']['n']} steps)", s["images_loaded"]["median_ms"],
             s["images_loaded"]["p95_ms"]),
            ("step: wall per step incl. Playwright", s["wall_incl_playwright"]["median_ms"],
             s["wall_incl_playwright"]["p95_ms"])]
    lines = ["| measure | ms (median) | p95 ms |", "|---|---:|---:|"]
    lines += [f"| {name} | {ms(v)} | {ms(p)} |" for name, v, p in rows]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000, help="frames in the page (default 1000)")
    ap.add_argument("--steps", type=int, default=40, help="frame-to-frame steps to time (default 40)")
    ap.add_argument("--json", type=Path, default=Path("bench/results/review_speed.json"), help="where to write")
    ap.add_argument("--chromium", help="the Chromium executable (default: chromium on PATH)")
    args = ap.parse_args()
    if args.steps < 1 or args.frames <= args.steps:
        ap.error("--steps must be at least 1 and --frames more than --steps (each step needs a next frame)")
    exe = find_chromium(args.chromium)
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        raise SystemExit("Playwright for Python is not installed (pip install -c requirements.lock -e '.[dev]')")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        print("building the synthetic run's review page ...", flush=True)
        page = big_page(build_page(work), work / "big", args.frames)
        index_kib = (page / "index.js").stat().st_size / 1024
        print(f"measuring {args.frames} frames, {args.steps} steps in {exe} ...", flush=True)
        raw = measure(exe, page, args.steps)
    result = summarise(raw, args.steps)
    print(f"\nReview page of {args.frames} frames (index.js {index_kib:.0f} KiB), headless Chromium:\n")
    print(table(result))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "command": f"python bench/review_speed.py --frames {args.frames} --steps {args.steps}",
        "browser": exe, "frames": args.frames, "steps": args.steps, "index_js_kib": round(index_kib, 1),
        **result, "raw": {"wall_step_ms": raw["wall_step_ms"], "page_steps": raw["timing"]["steps"]}}, indent=1))
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
