"""A reviewer's work is never lost, and the review server is bounded (issue 26, classes 1, 4 and 10).

Two pages saving over one another, a rebuild with ``--overwrite`` over saved decisions, a full disk while the server
saves, requests of any method from a foreign page, stalled and dripping uploads, too many connections at once. The
server runs in a thread of the test; the page's handling of a refused save runs in Chromium (skipped where none)."""
from __future__ import annotations

import errno
import http.client
import json
import logging
import shutil
import socket
import threading
import time
from pathlib import Path

import pytest

from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.pipeline.review import ReviewConfig, build_review
from hqov3d.review.decisions import SCHEMA, proposal_key, run_identity
from hqov3d.review.server import ReviewHandler, make_server
from tests.support.browser import CHROMIUM_ARGS, chromium_path

SMALL = ReviewConfig(image_width=64, max_points=2000)


@pytest.fixture(scope="module")
def run(synth_world, tmp_path_factory) -> Path:
    from hqov3d.pipeline.propose import ProposeConfig, run_propose

    out = tmp_path_factory.mktemp("rel_review") / "run"
    run_propose(DatasetSpec(str(synth_world)), ProposeConfig(), out, progress=False)
    return out


@pytest.fixture(scope="module")
def built(synth_world, run, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rel_review_page") / "page"
    build_review(run, DatasetSpec(str(synth_world)), out, SMALL, progress=False)
    return out


@pytest.fixture()
def page(built, tmp_path) -> Path:
    """A fresh copy of the run's review page (a test may save, break or rebuild it)."""
    return Path(shutil.copytree(built, tmp_path / "page"))


def _decisions(run: Path, picks: list[tuple[int, int, str]]) -> dict:
    """A decisions file of ``run``: (frame number, proposal index, action) each."""
    records = read_records(run)
    fids = sorted(f for f in records if records[f].proposals)
    frames: dict = {}
    for f, i, action in picks:
        rec = records[fids[f]]
        frames.setdefault(rec.frame_id, {})[proposal_key(i, rec.proposals[i])] = {"action": action}
    return {"schema": SCHEMA, "version": 1, "run": {"fingerprint": run_identity(run)[0]}, "decisions": frames}


@pytest.fixture()
def served(page, run):
    server = make_server(page, run, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()


def _call(server, method: str, path: str = "/api/decisions", body: object = None, headers: dict | None = None,
          host: str | None = None):
    """(status, headers, body bytes) of one request to ``server``."""
    port = server.server_address[1]
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    data = json.dumps(body).encode() if isinstance(body, dict) else body
    sent = {"Host": host or f"127.0.0.1:{port}", **({"Content-Type": "application/json"} if data else {}),
            **(headers or {})}
    conn.request(method, path, data, sent)
    resp = conn.getresponse()
    out = resp.status, dict(resp.getheaders()), resp.read()
    conn.close()
    return out


def test_a_stale_save_is_refused_with_a_reason_and_the_saved_work_stays(served, run, page):
    status, head, _ = _call(served, "GET")
    loaded = head["ETag"]  # both pages loaded the folder before either saved
    first, second = _decisions(run, [(0, 0, "accept")]), _decisions(run, [(1, 0, "reject")])
    status, head, body = _call(served, "POST", body=first, headers={"If-Match": loaded})
    assert status == 200 and head["ETag"] != loaded
    saved = (page / "decisions.json").read_bytes()
    status, _, body = _call(served, "POST", body=second, headers={"If-Match": loaded})
    assert status == 409 and "changed since this page loaded it" in json.loads(body)["error"]
    assert (page / "decisions.json").read_bytes() == saved
    status, _, body = _call(served, "POST", body=second)  # no revision at all: refused too
    assert status == 428 and (page / "decisions.json").read_bytes() == saved
    # a hand edit is a change as well
    (page / "decisions.json").write_text(json.dumps(_decisions(run, [(0, 0, "reject")])))
    status, _, _ = _call(served, "POST", body=second, headers={"If-Match": head["ETag"]})
    assert status == 409
    status, head, _ = _call(served, "GET")
    status, _, _ = _call(served, "POST", body=second, headers={"If-Match": head["ETag"]})
    assert status == 200


def test_a_save_over_another_runs_decisions_keeps_them_as_a_copy(served, run, page):
    foreign = json.dumps(_decisions(run, [(0, 1, "reject")]) | {"run": {"fingerprint": "f" * 32}})
    (page / "decisions.json").write_text(foreign)
    status, head, body = _call(served, "GET")
    assert status == 200 and json.loads(body) == {}  # not shown: it is not this run's
    status, _, body = _call(served, "POST", body=_decisions(run, [(0, 0, "accept")]),
                            headers={"If-Match": head["ETag"]})
    kept = json.loads(body)["kept"]
    assert status == 200 and kept.startswith("decisions.") and (page / kept).read_text() == foreign


def test_a_full_disk_while_saving_is_a_one_line_reason_and_the_old_file_stays(served, run, page, monkeypatch,
                                                                               caplog, capfd):
    _, head, _ = _call(served, "GET")
    _, head, _ = _call(served, "POST", body=_decisions(run, [(0, 0, "accept")]), headers={"If-Match": head["ETag"]})
    before = (page / "decisions.json").read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("hqov3d.files.os.fsync", full)
    with caplog.at_level(logging.INFO, logger="hqov3d"):
        status, _, body = _call(served, "POST", body=_decisions(run, [(1, 0, "reject")]),
                                headers={"If-Match": head["ETag"]})
    error = json.loads(body)["error"]
    assert status == 507 and "No space left on device" in error and "\n" not in error
    assert (page / "decisions.json").read_bytes() == before
    assert not list(page.glob(".hqov3d-*.tmp"))
    assert not any(r.exc_info for r in caplog.records) and "Traceback" not in capfd.readouterr().err


def test_every_method_checks_host_and_origin_and_only_three_are_answered(served):
    for method in ("HEAD", "GET", "POST", "PUT", "DELETE", "OPTIONS", "PROPFIND", "BREW"):
        for path in ("/api/decisions", "/decisions.json", "/index.html"):
            assert _call(served, method, path, host="evil.example:80")[0] == 403, (method, path)
            assert _call(served, method, path, headers={"Origin": "http://evil.example"})[0] == 403, (method, path)
        status, head, body = _call(served, method, "/index.html")
        assert status == {"HEAD": 200, "GET": 200, "POST": 404}.get(method, 405), method
        if method == "HEAD":
            assert body == b"" and int(head["Content-Length"]) > 0


def test_stalled_and_dripping_uploads_do_not_hold_the_server(served, monkeypatch):
    monkeypatch.setattr(ReviewHandler, "timeout", 0.5)
    served.deadline = 1.5
    port = served.server_address[1]
    head = (f"POST /api/decisions HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
            "Content-Length: 100000\r\n\r\n{").encode()
    stalled, drip = socket.create_connection(("127.0.0.1", port)), socket.create_connection(("127.0.0.1", port))
    stalled.sendall(head)
    drip.sendall(head)
    start = time.monotonic()
    stalled.settimeout(5)
    assert b" 408 " in stalled.recv(4096).split(b"\r\n")[0]  # dropped after 0.5 s of nothing
    drip.settimeout(0.2)
    answer = b""
    while time.monotonic() - start < 10 and not answer:
        try:
            drip.sendall(b" ")  # a byte every 0.2 s never trips the idle timeout; the deadline cuts it
            answer = drip.recv(4096)
        except TimeoutError:
            continue
        except OSError:
            break
    assert time.monotonic() - start < 8  # cut at the deadline (the watchdog looks every second)
    assert _call(served, "GET", "/index.html")[0] == 200
    stalled.close()
    drip.close()


def test_more_connections_than_threads_are_answered_busy(page, run):
    server = make_server(page, run, 0, max_connections=2)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    port = server.server_address[1]
    try:
        idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(2)]  # each holds a thread
        time.sleep(0.2)
        assert _call(server, "GET", "/index.html")[0] == 503
        for sock in idle:
            sock.close()
        time.sleep(0.2)
        assert _call(server, "GET", "/index.html")[0] == 200
    finally:
        server.shutdown()
        server.server_close()


def test_a_deep_request_body_is_a_one_line_400(served):
    status, _, body = _call(served, "POST", body=b"[" * 100_000, headers={"If-Match": '"none"'})
    assert status == 400 and "nested too deeply" in json.loads(body)["error"]


def test_rebuilding_with_overwrite_never_loses_saved_decisions(synth_world, run, page, tmp_path, caplog):
    spec = DatasetSpec(str(synth_world))
    saved = json.dumps(_decisions(run, [(0, 0, "accept"), (1, 1, "reject")]))
    (page / "decisions.json").write_text(saved)
    # the same run again, other settings: the decisions still fit and stay where the page reads them
    build_review(run, spec, page, ReviewConfig(image_width=48, max_points=2000), overwrite=True, progress=False)
    assert (page / "decisions.json").read_text() == saved and not list(page.glob("decisions.*.json"))
    # another run (this one redone: a box moved) into the same folder: the decisions are kept aside, said so
    other = tmp_path / "other_run"
    shutil.copytree(run, other)
    path = next(p for p in sorted((other / "frames").glob("*.json")) if json.loads(p.read_text())["proposals"])
    record = json.loads(path.read_text())
    record["proposals"][0]["box"][0] += 1.0
    path.write_text(json.dumps(record))
    with caplog.at_level(logging.WARNING):
        summary = build_review(other, spec, page, SMALL, overwrite=True, progress=False)
    copies = list(page.glob("decisions.*.json"))
    assert len(copies) == 1 and copies[0].read_text() == saved and not (page / "decisions.json").exists()
    assert summary.decisions_kept_as == str(copies[0]) and copies[0].name in caplog.text


@pytest.mark.slow  # Playwright starts its driver and Chromium as subprocesses
def test_the_page_shows_a_refused_save_and_merges_on_reload(served, run, page):
    exe = chromium_path()
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed")
    url = f"http://127.0.0.1:{served.server_address[1]}/index.html"
    ready = "window.__review && window.__review.ready"
    state = "document.getElementById('savestate').textContent"
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        context = browser.new_context()  # two tabs of one browser: one localStorage
        first, second = context.new_page(), context.new_page()
        for tab in (first, second):
            tab.goto(url)
            tab.wait_for_function(ready, timeout=30000)
        first.keyboard.press("a")
        first.keyboard.press("s")
        first.wait_for_function(f"{state}.startsWith('saved')", timeout=10000)
        second.keyboard.press("j")  # another proposal of the same frame
        second.keyboard.press("r")
        second.keyboard.press("s")
        second.wait_for_function(f"{state}.startsWith('NOT saved')", timeout=10000)
        assert "changed since this page loaded it" in second.evaluate(state)
        assert len(json.loads((page / "decisions.json").read_text())["decisions"]) == 1  # the first tab's
        second.click("#b-reload")
        second.wait_for_function(f"{state}.startsWith('reloaded')", timeout=10000)
        assert "1 unsaved changes on top" in second.evaluate(state)
        second.keyboard.press("s")
        second.wait_for_function(f"{state}.startsWith('saved')", timeout=10000)
        browser.close()
    saved = json.loads((page / "decisions.json").read_text())["decisions"]
    assert sorted(d["action"] for f in saved.values() for d in f.values()) == ["accept", "reject"]
