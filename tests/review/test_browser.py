"""The review page in a real headless browser (Debian's Chromium driven by Playwright for Python): open a small
synthetic run's page from disk, step through frames, reject one proposal, accept one, change one's class, save, and
the export has exactly those changes; a screenshot shows boxes. ``--serve``'s server saves what the page posts.

Skipped, saying why, only where Chromium or Playwright is not installed (``.ci/run`` installs Chromium)."""
from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest

from hqov3d.classes import BASE_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.records import read_records
from hqov3d.pipeline.export import ExportConfig, run_export
from tests.support.browser import READY, colour_pixels, open_page

pytestmark = pytest.mark.slow  # Playwright starts its driver and Chromium as subprocesses
_open = open_page


def _step(page, key: str) -> str:
    before = page.evaluate("document.body.dataset.frame")
    page.keyboard.press(key)
    page.wait_for_function(f"{READY} && document.body.dataset.frame !== {json.dumps(before)}", timeout=10000)
    return page.evaluate("document.body.dataset.frame")


def test_review_in_a_real_browser_then_export(browser, synth_world, review_run, page_dir, tmp_path):
    index = json.loads((page_dir / "index.js").read_text().split("=", 1)[1].rstrip().rstrip(";"))
    records = read_records(review_run)
    novel = {e["id"]: [i for i, p in enumerate(records[e["id"]].proposals) if p.name not in BASE_CLASSES]
             for e in index["frames"]}
    target = next(k for k, e in enumerate(index["frames"]) if k >= 2 and len(novel[e["id"]]) >= 3)
    page, errors = _open(browser, (page_dir / "index.html").as_uri())
    assert page.evaluate("document.body.dataset.frame") == index["frames"][0]["id"]
    seen = [_step(page, "ArrowRight") for _ in range(target)]  # step frame to frame, as a reviewer does
    seen.append(_step(page, "ArrowLeft"))
    seen.append(_step(page, "n"))
    fid = index["frames"][target]["id"]
    assert seen[-1] == fid and seen[-2] == index["frames"][target - 1]["id"]

    rej, acc, cls = novel[fid][:3]
    rec = records[fid]
    new = next(c for c in index["classes"] if c not in BASE_CLASSES and c != rec.proposals[cls].name)
    page.click(f'#proplist .prow[data-i="{rej}"] .nm')  # select it, then the shortcut
    page.keyboard.press("r")
    page.click(f'#proplist .prow[data-i="{acc}"] button[data-a="accept"]')
    page.select_option(f'#proplist .prow[data-i="{cls}"] select', new)
    assert "reject" in page.get_attribute(f'#proplist .prow[data-i="{rej}"]', "class")
    assert "accept" in page.get_attribute(f'#proplist .prow[data-i="{cls}"]', "class")

    # the picture shows boxes: the BEV and a camera hold pixels of the proposals' class colours
    colours = {index["colors"][p.name] for p in rec.proposals}
    bev = page.locator("#bev").screenshot()
    (tmp_path / "bev.png").write_bytes(bev)
    assert max(colour_pixels(bev, c) for c in colours) > 40, "no box drawn in the bird's-eye view"
    cams = page.locator("#cams").screenshot()
    assert max(colour_pixels(cams, c) for c in colours) > 40, "no box drawn on the camera images"

    with page.expect_download() as dl:
        page.keyboard.press("s")
    dl.value.save_as(tmp_path / "decisions.json")
    saved = json.loads((tmp_path / "decisions.json").read_text())
    assert set(saved["decisions"]) == {fid} and len(saved["decisions"][fid]) == 3
    assert not errors, errors
    page.reload()  # localStorage keeps the work
    page.wait_for_function(READY, timeout=30000)
    assert page.evaluate("Object.keys(JSON.parse(localStorage.getItem(Object.keys(localStorage)[0]))).length") == 1
    page.close()

    spec = DatasetSpec(str(synth_world))
    plain = run_export(review_run, spec, tmp_path / "plain.pkl", ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES,
                                                                              score_threshold=0.0), progress=False)
    cfg = ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES, score_threshold=0.0,
                       decisions=str(tmp_path / "decisions.json"))
    summary = run_export(review_run, spec, tmp_path / "rev.pkl", cfg, progress=False)
    assert summary.labels["pseudo"] == plain.labels["pseudo"] - 1
    before = {e["token"]: e for e in load_pickle_safely(tmp_path / "plain.pkl")["data_list"]}
    infos = load_pickle_safely(tmp_path / "rev.pkl")
    cats = {v: k for k, v in infos["metainfo"]["categories"].items()}
    assert {e["token"] for e in infos["data_list"]} == set(before) and fid in before  # the reviewed frame is checked
    for entry in infos["data_list"]:
        old = [i for i in before[entry["token"]]["instances"] if i["is_pseudo"]]
        mine = [i for i in entry["instances"] if i["is_pseudo"]]
        if entry["token"] != fid:  # every other frame exactly as without the review
            assert [(i["bbox_3d"], i["bbox_label_3d"]) for i in mine] == [(i["bbox_3d"], i["bbox_label_3d"])
                                                                          for i in old]
            assert not any(i["is_reviewed"] for i in mine)
            continue
        props = rec.proposals
        key = [np.round(i["bbox_3d"], 4).tolist() for i in mine]
        assert np.round(props[rej].box, 4).tolist() not in key and len(mine) == len(old) - 1
        by_box = {tuple(np.round(i["bbox_3d"], 4)): i for i in mine}
        changed = by_box[tuple(np.round(props[cls].box, 4))]
        accepted = by_box[tuple(np.round(props[acc].box, 4))]
        assert cats[changed["bbox_label_3d"]] == new and changed["is_reviewed"]
        assert cats[accepted["bbox_label_3d"]] == props[acc].name and accepted["is_reviewed"]
        assert sum(i["is_reviewed"] for i in mine) == 2
        others = [i for i in mine if i is not changed and i is not accepted]
        assert [(i["bbox_3d"], i["bbox_label_3d"]) for i in others] == [
            (i["bbox_3d"], i["bbox_label_3d"]) for i in old
            if np.round(i["bbox_3d"], 4).tolist() not in [np.round(props[j].box, 4).tolist() for j in (rej, acc, cls)]]


def test_served_page_saves_decisions_through_the_server(browser, review_run, page_dir):
    from hqov3d.review.server import make_server

    server = make_server(page_dir, review_run, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        host, port = server.server_address[:2]
        assert host == "127.0.0.1"
        page, errors = _open(browser, f"http://127.0.0.1:{port}/index.html")
        page.keyboard.press("a")  # accept the selected (first) proposal of the first frame
        page.keyboard.press("s")
        page.wait_for_function("document.getElementById('savestate').textContent.startsWith('saved')", timeout=10000)
        saved = json.loads((page_dir / "decisions.json").read_text())
        assert sum(len(v) for v in saved["decisions"].values()) == 1 and not errors
        bad = page.evaluate("""async () => { const r = await fetch('api/decisions', {method: 'POST',
            headers: {'Content-Type': 'application/json'},
            body: JSON.stringify({schema: 'hqov3d-review-decisions', version: 1, decisions: {nope: {}}})});
            return [r.status, (await r.json()).error]; }""")
        assert bad[0] == 400 and "no record of this frame" in bad[1]
        page.close()
        # another site's page (a form post, or a DNS-rebound host name) cannot overwrite the decisions
        body = json.dumps({"schema": "hqov3d-review-decisions", "version": 1, "decisions": {}}).encode()
        for headers, status in (({"Content-Type": "text/plain"}, 415),
                                ({"Content-Type": "application/json", "Origin": "http://evil.example"}, 403),
                                ({"Content-Type": "application/json", "Host": "evil.example"}, 403)):
            req = urllib.request.Request(f"http://127.0.0.1:{port}/api/decisions", body, headers, method="POST")
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(req, timeout=10)
            assert err.value.code == status
        assert sum(len(v) for v in json.loads((page_dir / "decisions.json").read_text())["decisions"].values()) == 1
    finally:
        server.shutdown()
        server.server_close()
        (page_dir / "decisions.json").unlink(missing_ok=True)
