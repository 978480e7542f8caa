"""``hqov3d review ... --serve``: the review folder over HTTP on 127.0.0.1, plus one endpoint that keeps the
reviewer's decisions.

``GET /api/decisions`` returns ``REVIEW_DIR/decisions.json`` (``{}`` when there is none, or when it no longer fits
the run) with its revision as the ``ETag``. ``POST /api/decisions`` validates the body against the run's records
(:func:`parse_decisions`: 400 with the one-line reason when it does not fit) and writes it atomically, but only over
the revision the page loaded (``If-Match``): a save from a page whose file changed since (another tab saved) is
refused with 409 and the reason, so that no tab silently replaces what another saved. A file that does not fit the
run is kept as ``decisions.<time>.json`` before it is replaced; a write that fails (a full disk) is a 507 / 500 with
a one-line reason and leaves the old file whole. Everything else is the folder's static files.

Only the loopback interface is bound, every request of any method must name this server in ``Host`` (and
``Origin``, where sent), only GET, HEAD and POST are answered, and connections are bounded in number and time
(:mod:`hqov3d.review.limits`).
"""
from __future__ import annotations

import errno
import functools
import json
import logging
import threading
from http.server import SimpleHTTPRequestHandler
from pathlib import Path

from hqov3d.data.io import parse_json
from hqov3d.data.records import read_records
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.review.decisions import parse_decisions, run_identity
from hqov3d.review.limits import CONNECTION_DEADLINE, IDLE_TIMEOUT, MAX_CONNECTIONS, BoundedHTTPServer
from hqov3d.review.store import DECISIONS, NO_FILE, digest, keep_copy, revision, unfit_reason

log = logging.getLogger(__name__)
MAX_BODY = 64 * 2**20  # bytes: decisions for ~500k proposals
API = "/api/decisions"
METHODS = ("GET", "HEAD", "POST")
SOURCE = "decisions sent to the server"


class ReviewHandler(SimpleHTTPRequestHandler):
    """Static files of the review folder and the decisions endpoint."""

    timeout = IDLE_TIMEOUT  # socket timeout of each connection (StreamRequestHandler sets it)

    def __init__(self, *args, state: dict, **kwargs) -> None:
        self.state = state
        super().__init__(*args, **kwargs)

    def log_message(self, fmt: str, *args) -> None:  # quiet: one debug line per request
        log.debug("%s " + fmt, self.address_string(), *args)

    def _json(self, status: int, payload: dict, headers: dict[str, str] | None = None) -> None:
        body = json.dumps(payload).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _same_origin(self) -> bool:
        """Only the page this server serves may talk to it: Host (and Origin, where a browser sends one) must be
        this server's own 127.0.0.1 / localhost address, which a page of another site (or a DNS-rebound name)
        cannot claim."""
        port = self.server.server_address[1]
        own = {f"127.0.0.1:{port}", f"localhost:{port}"}
        origin = self.headers.get("Origin")
        return self.headers.get("Host") in own and (origin is None or origin in {f"http://{h}" for h in own})

    def parse_request(self) -> bool:
        """Every request, whatever its method, passes the same checks before any handler sees it."""
        if not super().parse_request():
            return False
        if not self._same_origin():
            self.close_connection = True
            self._json(403, {"error": "this server answers only its own page on 127.0.0.1"})
            return False
        if self.command not in METHODS:
            self.close_connection = True
            self._json(405, {"error": f"{self.command} is not answered here (only {', '.join(METHODS)})"},
                       {"Allow": ", ".join(METHODS)})
            return False
        return True

    def _is_api(self) -> bool:
        return self.path.split("?")[0].endswith(API)

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        return self._send_decisions() if self._is_api() else super().do_GET()

    def do_HEAD(self) -> None:  # noqa: N802
        return self._send_decisions() if self._is_api() else super().do_HEAD()

    def _send_decisions(self) -> None:
        path = self.state["file"]
        with self.state["lock"]:
            try:
                raw = path.read_bytes()
            except FileNotFoundError:
                raw = None
            except OSError as exc:
                return self._json(500, {"error": f"cannot read {path}: {exc.strerror or exc}"})
        rev = digest(raw) if raw is not None else NO_FILE
        data: object = {}
        if raw is not None:
            try:
                data = parse_json(raw.decode("utf-8", errors="replace"), path, "decisions file")
                self._validate(data, str(path))
            except DataError as exc:  # the page starts empty; a save keeps this file as a copy first
                log.warning("not showing %s", exc)
                data = {}
        return self._json(200, data, {"ETag": f'"{rev}"'})

    def do_POST(self) -> None:  # noqa: N802
        if not self._is_api():
            return self._json(404, {"error": "only " + API + " takes POST"})
        # JSON only: a cross-site form or "simple" request cannot send it without a preflight this server refuses
        if self.headers.get("Content-Type", "").split(";")[0].strip() != "application/json":
            return self._json(415, {"error": "decisions are posted as application/json"})
        try:
            size = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            size = -1
        if size <= 0 or size > MAX_BODY:
            self.close_connection = True  # the body (if any) is not read
            return self._json(413 if size > MAX_BODY else 400,
                              {"error": f"a decisions body of 1 byte to {MAX_BODY} bytes, got {size}"})
        body = self._read_body(size)
        if body is None:
            return None
        try:
            decisions = self._validate(parse_json(body.decode("utf-8"), SOURCE, "request body"), SOURCE)
        except UnicodeDecodeError as exc:
            return self._json(400, {"error": f"{SOURCE}: not UTF-8 text (byte {exc.start})"})
        except ValueError as exc:  # DataError is a ValueError
            return self._json(400, {"error": str(exc)})
        return self._save(decisions)

    def _read_body(self, size: int) -> bytes | None:
        """The request body of ``size`` bytes; None (the client told where it still listens) when it stalls,
        stops or takes longer than the connection may."""
        chunks, left = [], size
        try:
            while left:
                chunk = self.rfile.read1(min(left, 2**20))
                if not chunk:
                    raise ConnectionError(f"the connection closed after {size - left} of {size} bytes")
                chunks.append(chunk)
                left -= len(chunk)
        except OSError as exc:  # TimeoutError and ConnectionError are OSErrors
            reason = (f"no data for {IDLE_TIMEOUT:g} s or the upload took longer than {CONNECTION_DEADLINE:g} s"
                      if isinstance(exc, TimeoutError) else str(exc))
            log.warning("dropped a decisions upload from %s: %s", self.client_address[0], reason)
            self.close_connection = True
            try:
                self._json(408, {"error": f"the upload stopped ({reason}); save again"})
            except OSError:
                pass  # the client is gone
            return None
        return b"".join(chunks)

    def _save(self, decisions) -> None:
        """Write ``decisions`` over the revision the page loaded (``If-Match``), keeping an unfit file first."""
        path, given = self.state["file"], self.headers.get("If-Match", "").strip().removeprefix("W/").strip('"')
        payload = json.dumps(decisions.to_json(self.state["run_path"]), indent=1).encode()
        with self.state["lock"]:
            current = revision(path)
            if not given:
                return self._json(428, {"error": "the save names no revision (If-Match: the ETag of GET "
                                                 f"{API}); reload the page and save again"})
            if given != current:
                return self._json(409, {"error": f"{DECISIONS} changed since this page loaded it (another tab or "
                                                 "window saved, or it was edited): reload the saved decisions "
                                                 "(your unsaved changes are kept on top) and save again",
                                        "revision": current})
            try:
                reason = None if current == self.state["saved"] else unfit_reason(  # a file it wrote fits
                    path, self.state["records"], self.state["classes"], self.state["fingerprint"])
                kept = keep_copy(path) if reason else None
                if kept:
                    log.warning("%s did not fit this run (%s); kept it as %s", path, reason, kept.name)
                write_atomic(path, payload)  # a failed write leaves the old file whole and no temporary
            except OSError as exc:
                why = exc.strerror or str(exc)
                log.error("could not save %s: %s", path, why)
                full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
                return self._json(507 if full else 500, {"error": f"cannot write {path} ({why}"
                                                                  + ("; free some space" if full else "")
                                                                  + "); the decisions stay in this browser"})
            self.state["saved"] = rev = digest(payload)
        log.info("saved %s (%s)", path, decisions.counts())
        return self._json(200, {"ok": True, "path": str(path), "counts": decisions.counts(), "revision": rev,
                                "kept": kept and kept.name}, {"ETag": f'"{rev}"'})

    def _validate(self, data, source: str):
        return parse_decisions(data, self.state["records"], self.state["classes"], self.state["fingerprint"],
                               source)


def make_server(folder: str | Path, run: str | Path, port: int = 8765,
                max_connections: int = MAX_CONNECTIONS) -> BoundedHTTPServer:
    """A server of review folder ``folder`` (built from run folder ``run``) on 127.0.0.1:``port`` (0: any free
    port; ``server.server_address`` says which), handling at most ``max_connections`` requests at once."""
    folder = Path(folder)
    if not (folder / "index.html").is_file():
        raise DataError("not a review folder (no index.html); build it with hqov3d review first", folder)
    fingerprint, classes = run_identity(run)
    state = {"file": folder / DECISIONS, "records": read_records(run), "classes": classes,
             "fingerprint": fingerprint, "run_path": str(Path(run).resolve()), "lock": threading.Lock(),
             "saved": None}  # the revision this server wrote last
    handler = functools.partial(ReviewHandler, directory=str(folder), state=state)
    try:
        return BoundedHTTPServer(("127.0.0.1", port), handler, max_connections)
    except OSError as exc:
        raise DataError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror or exc}; pass another --port") from exc
