"""Debian's Chromium for the review page's browser tests (skipped, saying why, where it is missing)."""
from __future__ import annotations

import json
import shutil

import pytest

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def chromium_path() -> str:
    for name in ("/usr/bin/chromium", "chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    pytest.skip("no Chromium browser installed (Debian: apt-get install chromium; .ci/run installs it as root)")

#: The page is ready: its script ran and the shown frame's images are in.
READY = "window.__review && window.__review.ready && document.body.dataset.ready === '1'"


def open_page(browser, url: str):
    """(page, page errors) of the review page at ``url`` in a new 1500 x 950 tab, once it is ready."""
    page = browser.new_page(viewport={"width": 1500, "height": 950}, accept_downloads=True)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function(READY, timeout=30000)
    return page, errors


def wait_frame(page, frame_id: str) -> None:
    """Wait until the page shows frame ``frame_id``, images in."""
    page.wait_for_function(f"{READY} && document.body.dataset.frame === {json.dumps(frame_id)}", timeout=10000)


def colour_pixels(png: bytes, hex_colour: str, tol: int = 30) -> int:
    """How many pixels of the PNG ``png`` are within ``tol`` of ``hex_colour`` ("#rrggbb") in every channel."""
    import io

    import numpy as np
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    want = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(rgb - want).max(axis=2) <= tol).sum())


def read_index(page_dir) -> dict:
    """The review folder's ``index.js`` as a dict."""
    return json.loads((page_dir / "index.js").read_text().split("=", 1)[1].rstrip().rstrip(";"))
