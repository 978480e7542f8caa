"""``hqov3d review ... --serve``: the review folder over HTTP on 127.0.0.1, plus one endpoint that keeps the
reviewer's decisions.

``GET /api/decisions`` returns ``REVIEW_DIR/decisions.json`` (``{}`` when there is none, or when it no longer fits
the run); ``POST /api/decisions`` validates the body against the run's records (:func:`parse_decisions`: 400 with
the one-line reason when it does not fit) and writes it atomically. Everything else is the folder's static files.
Only the loopback interface is bound: nothing else on the network can reach the server.
"""
from __future__ import annotations

import functools
import json
import logging
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from hqov3d.data.records import read_records
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.review.decisions import parse_decisions, run_identity

log = logging.getLogger(__name__)
MAX_BODY = 64 * 2**20  # bytes: decisions for ~500k proposals
API = "/api/decisions"


class ReviewHandler(SimpleHTTPRequestHandler):
    """Static files of the review folder and the decisions endpoint."""

    def __init__(self, *args, state: dict, **kwargs) -> None:
        self.state = state
        super().__init__(*args, **kwargs)

    def log_message(self, fmt: str, *args) -> None:  # quiet: one debug line per request
        log.debug("%s " + fmt, self.address_string(), *args)

    def _json(self, status: int, payload: dict) -> None:
        body = json.dumps(payload).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        if self.path.split("?")[0].endswith(API):
            path = self.state["file"]
            try:
                data = json.loads(path.read_text()) if path.is_file() else {}
                if data:
                    self._validate(data)
            except (OSError, ValueError) as exc:
                log.warning("ignoring %s: %s", path, exc)
                data = {}
            return self._json(200, data)
        return super().do_GET()

    def do_POST(self) -> None:  # noqa: N802
        if not self.path.split("?")[0].endswith(API):
            return self._json(404, {"error": "only " + API + " takes POST"})
        size = int(self.headers.get("Content-Length") or 0)
        if size <= 0 or size > MAX_BODY:
            return self._json(400, {"error": f"a decisions body of 1 byte to {MAX_BODY} bytes, got {size}"})
        try:
            data = json.loads(self.rfile.read(size))
            decisions = self._validate(data)
        except ValueError as exc:  # DataError is a ValueError
            return self._json(400, {"error": str(exc)})
        write_atomic(self.state["file"], json.dumps(data, indent=1))
        log.info("saved %s (%s)", self.state["file"], decisions.counts())
        return self._json(200, {"ok": True, "path": str(self.state["file"]), "counts": decisions.counts()})

    def _validate(self, data):
        return parse_decisions(data, self.state["records"], self.state["classes"], self.state["fingerprint"],
                               "decisions sent to the server")


def make_server(folder: str | Path, run: str | Path, port: int = 8765) -> ThreadingHTTPServer:
    """A server of review folder ``folder`` (built from run folder ``run``) on 127.0.0.1:``port`` (0: any free
    port; ``server.server_address`` says which)."""
    folder = Path(folder)
    if not (folder / "index.html").is_file():
        raise DataError("not a review folder (no index.html); build it with hqov3d review first", folder)
    fingerprint, classes = run_identity(run)
    state = {"file": folder / "decisions.json", "records": read_records(run), "classes": classes,
             "fingerprint": fingerprint}
    handler = functools.partial(ReviewHandler, directory=str(folder), state=state)
    try:
        return ThreadingHTTPServer(("127.0.0.1", port), handler)
    except OSError as exc:
        raise DataError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror or exc}; pass another --port") from exc
