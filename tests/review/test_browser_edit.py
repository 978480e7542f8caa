"""Reviewing whole tracks and editing boxes by hand in a real headless browser (Debian's Chromium driven by
Playwright): a track rejected with one key press is gone from the export in every frame of the track; a box dragged
in the bird's-eye view (synthetic mouse events) is saved where it was dropped and exported so; the side view draws
the selected box's points and its top edge drags the height; fit to points and the numeric fields edit the box.

Skipped, saying why, only where Chromium or Playwright is not installed (``.ci/run`` installs Chromium)."""
from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest

from hqov3d.classes import BASE_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.records import read_records
from hqov3d.pipeline.export import ExportConfig, run_export
from hqov3d.review.decisions import proposal_key
from tests.support.browser import colour_pixels, open_page, read_index, wait_frame

pytestmark = pytest.mark.slow  # Playwright starts its driver and Chromium as subprocesses


def _export(run, world, out, decisions=None) -> dict[str, np.ndarray]:
    """Frame id -> (N, 7) pseudo-label boxes exported (mmdet3d infos) from ``run``, with ``decisions``."""
    cfg = ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES, score_threshold=0.0,
                       decisions=None if decisions is None else str(decisions))
    run_export(run, DatasetSpec(str(world)), out, cfg, progress=False)
    return {e["token"]: np.array([i["bbox_3d"] for i in e["instances"] if i["is_pseudo"]]).reshape(-1, 7)
            for e in load_pickle_safely(out)["data_list"]}


def _has(boxes: np.ndarray, box, atol: float = 1e-4) -> bool:
    return bool(np.any(np.all(np.isclose(boxes, np.asarray(box, float), atol=atol), axis=1)))


def _show(page, index: dict, fi: int, pi: int) -> None:
    """Show frame ``fi`` of the index (no filters: list position = index) and select its proposal ``pi``."""
    page.click(f'#frames .frow[data-k="{fi}"]')
    wait_frame(page, index["frames"][fi]["id"])
    page.click(f'#proplist .prow[data-i="{pi}"] .nm')


def test_one_key_rejects_a_whole_track_in_every_frame_of_the_export(browser, synth_world, tracked_run,
                                                                    tracked_page, tmp_path):
    index = read_index(tracked_page)
    assert index["tracked"] and index["version"] == 2
    members = defaultdict(list)
    for fi, e in enumerate(index["frames"]):
        for pi, row in enumerate(e["p"]):
            if row[5] is not None and index["classes"][row[0]] not in BASE_CLASSES:
                members[row[5]].append((fi, pi))
    tid, track = max(((t, m) for t, m in members.items() if len({f for f, _ in m}) >= 2),
                     key=lambda kv: (len(kv[1]), kv[0]))
    page, errors = open_page(browser, (tracked_page / "index.html").as_uri())
    _show(page, index, *track[0])
    assert "whole track" in page.text_content("#b-mode")
    assert page.locator("#trackrows .trow").count() == len(track)
    page.keyboard.press("r")  # one key press: the whole track
    assert page.locator("#trackrows .trow.reject").count() == len(track)
    page.click(f'#trackrows .trow[data-fi="{track[-1][0]}"]')  # the strip goes to the track's last frame
    wait_frame(page, index["frames"][track[-1][0]]["id"])
    assert page.get_attribute("#proplist .prow.sel", "data-i") == str(track[-1][1])
    assert "reject" in page.get_attribute("#proplist .prow.sel", "class")
    others = [pi for pi, row in enumerate(index["frames"][track[-1][0]]["p"]) if row[5] != tid]
    if others:  # J: the next box without a decision (not one of the rejected track)
        page.keyboard.press("J")
        assert int(page.get_attribute("#proplist .prow.sel", "data-i")) in others
        assert not {"accept", "reject"} & set(page.get_attribute("#proplist .prow.sel", "class").split())
    with page.expect_download() as dl:
        page.keyboard.press("s")
    dl.value.save_as(tmp_path / "decisions.json")
    saved = json.loads((tmp_path / "decisions.json").read_text())
    assert saved["version"] == 2 and saved["tracks"] == {tid: {"action": "reject"}} and saved["decisions"] == {}
    assert not errors, errors
    page.close()

    records = read_records(tracked_run)
    plain = _export(tracked_run, synth_world, tmp_path / "plain.pkl")
    reviewed = _export(tracked_run, synth_world, tmp_path / "rev.pkl", tmp_path / "decisions.json")
    gone = defaultdict(list)
    for fi, pi in track:
        fid = index["frames"][fi]["id"]
        gone[fid].append(records[fid].proposals[pi].box)
    assert len(gone) >= 2
    for fid, boxes in plain.items():
        if fid not in gone:
            np.testing.assert_array_equal(reviewed[fid], boxes)  # frames without the track: as without review
            continue
        assert len(reviewed[fid]) == len(boxes) - len(gone[fid])
        for box in gone[fid]:
            assert _has(boxes, box) and not _has(reviewed[fid], box)


def _biggest_novel(index: dict, records) -> tuple[int, int]:
    """(frame index, proposal index) of the largest novel-class box within 35 m (easy to grab by mouse)."""
    best = max(((float(p.box[3] * p.box[4]), fi, pi) for fi, e in enumerate(index["frames"])
                for pi, p in enumerate(records[e["id"]].proposals)
                if p.name not in BASE_CLASSES and np.hypot(*p.box[:2]) < 35))
    return best[1], best[2]


def test_a_dragged_box_is_saved_and_exported_where_it_was_dropped(browser, synth_world, review_run, page_dir,
                                                                 tmp_path):
    index, records = read_index(page_dir), read_records(review_run)
    fi, pi = _biggest_novel(index, records)
    fid, prop = index["frames"][fi]["id"], records[index["frames"][fi]["id"]].proposals[pi]
    key, box = proposal_key(pi, prop), prop.box
    page, errors = open_page(browser, (page_dir / "index.html").as_uri())
    _show(page, index, fi, pi)
    here = page.evaluate(f"window.__review.screenOf({box[0]}, {box[1]})")
    page.mouse.move(*here)
    for _ in range(3):  # zoom in about the box (the wheel keeps the point under the pointer)
        page.mouse.wheel(0, -300)
    start = page.evaluate(f"window.__review.screenOf({box[0]}, {box[1]})")
    one_m = np.hypot(*np.subtract(page.evaluate(f"window.__review.screenOf({box[0] + 1}, {box[1]})"), start))
    end = page.evaluate(f"window.__review.screenOf({box[0] + 1.5}, {box[1] - 0.75})")
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(*end, steps=6)
    page.mouse.up()
    moved = page.evaluate("window.__review.decisions()")["decisions"][fid][key]
    tol = 1.5 / one_m  # metres per 1.5 pixels
    assert moved["action"] == "accept" and "yaw_offset" not in moved
    np.testing.assert_allclose(moved["box"][:2], [box[0] + 1.5, box[1] - 0.75], atol=tol)
    np.testing.assert_allclose(moved["box"][2:], np.round(box[2:], 4), atol=2e-4)  # only moved

    # the side view draws the box's points; dragging its top edge up 20 px raises the top, the bottom stays
    assert page.evaluate("window.__review.sidePoints") > 0
    side = page.locator("#sv-side")
    assert colour_pixels(side.screenshot(), "#ffd36b", 40) > 0, "no point inside the box drawn in the side view"
    w, h = page.evaluate("(c => [c.clientWidth, c.clientHeight])(document.getElementById('sv-side'))")
    rect = side.bounding_box()
    b = moved["box"]
    m = max(1.0, 0.25 * max(b[3], b[4], b[5]))
    s = min(w / (b[3] + 2 * m), h / (b[5] + 2 * m))
    top = (rect["x"] + w / 2, rect["y"] + h / 2 - b[5] / 2 * s)
    page.mouse.move(*top)
    page.mouse.down()
    page.mouse.move(top[0], top[1] - 20, steps=4)
    page.mouse.up()
    taller = page.evaluate("window.__review.decisions()")["decisions"][fid][key]["box"]
    assert taller[5] == pytest.approx(b[5] + 20 / s, abs=1.5 / s)
    assert taller[2] - taller[5] / 2 == pytest.approx(b[2] - b[5] / 2, abs=1e-3)

    page.keyboard.press("g")  # fit to points: the box shrinks to the returns inside it
    fitted = page.evaluate("window.__review.decisions()")["decisions"][fid][key]["box"]
    assert fitted[5] < taller[5] and fitted[3] <= taller[3] + 1e-3
    page.fill('#boxfields input[data-j="3"]', "5.5")  # the exact length, typed
    page.press('#boxfields input[data-j="3"]', "Enter")
    page.click("#frameinfo")  # leave the field: its change event
    final = page.evaluate("window.__review.decisions()")["decisions"][fid][key]["box"]
    assert final[3] == 5.5 and final[:3] == fitted[:3]
    with page.expect_download() as dl:
        page.keyboard.press("s")
    dl.value.save_as(tmp_path / "decisions.json")
    assert not errors, errors
    page.close()

    exported = _export(review_run, synth_world, tmp_path / "rev.pkl", tmp_path / "decisions.json")
    assert _has(exported[fid], final) and not _has(exported[fid], box)
