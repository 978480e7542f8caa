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

    def _same_origin(self) -> bool:
        """Only the page this server serves may talk to it: Host (and Origin, where a browser sends one) must be
        this server's own 127.0.0.1 / localhost address, which a page of another site (or a DNS-rebound name)
        cannot claim."""
        port = self.server.server_address[1]
        own = {f"127.0.0.1:{port}", f"localhost:{port}"}
        origin = self.headers.get("Origin")
        return self.headers.get("Host") in own and (origin is None or origin in {f"http://{h}" for h in own})

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        if not self._same_origin():
            return self._json(403, {"error": "this server answers only its own page on 127.0.0.1"})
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
        if not self._same_origin():
            return self._json(403, {"error": "this server answers only its own page on 127.0.0.1"})
        if not self.path.split("?")[0].endswith(API):
            return self._json(404, {"error": "only " + API + " takes POST"})
        # JSON only: a cross-site form or "simple" request cannot send it without a preflight this server refuses
        if self.headers.get("Content-Type", "").split(";")[0].strip() != "application/json":
            return self._json(415, {"error": "decisions are posted as application/json"})
        try:
            size = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            size = -1
        if size <= 0 or size > MAX_BODY:
            return self._json(400, {"error": f"a decisions body of 1 byte to {MAX_BODY} bytes, got {size}"})
        try:
            decisions = self._validate(json.loads(self.rfile.read(size)))
        except ValueError as exc:  # DataError is a ValueError
            return self._json(400, {"error": str(exc)})
        # what was understood is written, in the schema's own form (nothing else the body carried)
        write_atomic(self.state["file"], json.dumps(decisions.to_json(self.state["run_path"]), indent=1))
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
             "fingerprint": fingerprint, "run_path": str(Path(run).resolve())}
    handler = functools.partial(ReviewHandler, directory=str(folder), state=state)
    try:
        return ThreadingHTTPServer(("127.0.0.1", port), handler)
    except OSError as exc:
        raise DataError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror or exc}; pass another --port") from exc
