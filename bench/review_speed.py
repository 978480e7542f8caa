"""How fast the review page opens a tracked run of 1,000 frames, steps frame to frame and decides a whole track, in
headless Chromium.

    .venv/bin/python bench/review_speed.py [--frames 1000] [--steps 40] [--json bench/results/review_speed.json]
                                           [--work DIR]

The run is a real one: ``--frames`` synthetic keyframes (scenes of 20 keyframes, no extra sweeps, seed 0, all in
``synth_val``), proposed with GT2D by IMCV (2 workers), tracked (``hqov3d track``), and the page ``hqov3d review``
builds for it (6 cameras of 800 px JPEGs and the points of a 32-beam sweep per frame, each frame its own data file).
Debian's Chromium, driven by Playwright for Python, opens it from disk:

* open: the page's own timings (list ready after navigation, first frame drawn) and the wall time until the first
  frame's images are loaded;
* step: ``--steps`` presses of ArrowRight, each waited for until the next frame is drawn; the page's timings per step
  (frame drawn, images loaded) and the wall time per step, Playwright included;
* track: with a tracked box selected, the time the page takes to handle one key press that decides its whole track
  (``r``, then ``u`` to clear it; the frame list of every frame is redrawn with the new counts), measured in the page.

Timings depend on the machine and its load: compare numbers of one run, on one machine. Building the run is timed
too (synth, propose, track, review), as a reference for what a 1,000-frame review costs before the page opens.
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

from hqov3d.data import DatasetSpec
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.review import build_review
from hqov3d.pipeline.runner import RunOptions
from hqov3d.pipeline.synth import SynthConfig, generate_world
from hqov3d.pipeline.track import run_track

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


def build_page(work: Path, frames: int) -> tuple[Path, dict]:
    """The review page of a tracked synthetic run of ``frames`` keyframes (see the module docstring), and the wall
    seconds of each step that built it."""
    world, spec, seconds = work / "world", None, {}
    t = time.perf_counter()
    generate_world(world, SynthConfig(scenes=-(-frames // 20), samples_per_scene=20, sweeps_per_sample=0, seed=0,
                                      val_fraction=1.0, workers=2), progress=False)
    seconds["synth"] = time.perf_counter() - t
    spec = DatasetSpec(str(world), split="synth_val")
    steps = {"propose": lambda: run_propose(spec, ProposeConfig(), work / "run", RunOptions(workers=2, limit=frames),
                                            progress=False),
             "track": lambda: run_track(work / "run", spec, work / "track", progress=False),
             "review": lambda: build_review(work / "track", spec, work / "page", progress=False)}
    for name, step in steps.items():
        t = time.perf_counter()
        step()
        seconds[name] = time.perf_counter() - t
    return work / "page", seconds


TRACK_KEY = """key => { const t = performance.now();
    document.dispatchEvent(new KeyboardEvent("keydown", {key: key, bubbles: true}));
    return performance.now() - t; }"""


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
            track_ms = []
            for _ in range(60):  # select a box of a track, then decide the track and clear it, timed in the page
                st = page.evaluate("window.__review.state()")
                if st["sel"] >= 0 and st["tracks"][st["sel"]] is not None:
                    break
                page.keyboard.press("j" if len(st["tracks"]) > 1 and st["sel"] + 1 < len(st["tracks"]) else "n")
                page.wait_for_function(READY, timeout=10000)
            else:
                raise SystemExit("no tracked box found in the first frames of the run")
            for key in ("r", "u") * 5:
                track_ms.append(page.evaluate(TRACK_KEY, key))
            timing = page.evaluate("window.__review")
            page.close()
        finally:
            browser.close()
    return {"timing": timing, "wall_open_ms": wall_open * 1000, "wall_step_ms": walls, "track_key_ms": track_ms}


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
            "step": {"frame_drawn": stats(data), "images_loaded": stats(images), "wall_incl_playwright": stats(walls)},
            "track_key": stats(raw["track_key_ms"])}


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
             s["wall_incl_playwright"]["p95_ms"]),
            (f"track: one key decides a whole track ({result['track_key']['n']} presses)",
             result["track_key"]["median_ms"], result["track_key"]["p95_ms"])]
    lines = ["| measure | ms (median) | p95 ms |", "|---|---:|---:|"]
    lines += [f"| {name} | {ms(v)} | {ms(p)} |" for name, v, p in rows]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000, help="frames in the page (default 1000)")
    ap.add_argument("--steps", type=int, default=40, help="frame-to-frame steps to time (default 40)")
    ap.add_argument("--json", type=Path, default=Path("bench/results/review_speed.json"), help="where to write")
    ap.add_argument("--chromium", help="the Chromium executable (default: chromium on PATH)")
    ap.add_argument("--work", type=Path, help="keep the run and page here (a rerun resumes them: only the page's "
                                              "assets are written again); default: a temporary folder")
    args = ap.parse_args()
    if args.steps < 1 or args.frames <= args.steps:
        ap.error("--steps must be at least 1 and --frames more than --steps (each step needs a next frame)")
    exe = find_chromium(args.chromium)
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        raise SystemExit("Playwright for Python is not installed (pip install -c requirements.lock -e '.[dev]')")
    with tempfile.TemporaryDirectory() as tmp:
        work = (args.work or Path(tmp)).resolve()
        print(f"building a tracked synthetic run of {args.frames} frames and its review page ...", flush=True)
        page, built = build_page(work, args.frames)
        index_kib = (page / "index.js").stat().st_size / 1024
        page_mib = sum(f.stat().st_size for f in page.rglob("*") if f.is_file()) / 2**20
        print(f"measuring {args.frames} frames, {args.steps} steps in {exe} ...", flush=True)
        raw = measure(exe, page, args.steps)
    result = summarise(raw, args.steps)
    print(f"\nReview page of a tracked run of {args.frames} frames (index.js {index_kib:.0f} KiB, the folder "
          f"{page_mib:.0f} MiB; built in " + ", ".join(f"{k} {v:.0f} s" for k, v in built.items())
          + "), headless Chromium:\n")
    print(table(result))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "command": f"python bench/review_speed.py --frames {args.frames} --steps {args.steps}",
        "browser": exe, "frames": args.frames, "steps": args.steps, "index_js_kib": round(index_kib, 1),
        "page_mib": round(page_mib, 1), "build_s": {k: round(v, 1) for k, v in built.items()},
        **result, "raw": {"wall_step_ms": raw["wall_step_ms"], "page_steps": raw["timing"]["steps"]}}, indent=1))
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
