"""An HTTP server whose connections are bounded in number and in time, so that stalled or slow clients (an upload
that stops half-way, a page that never reads its answer) cannot hold the server's threads.

* Each connection gets a socket timeout of :data:`IDLE_TIMEOUT` seconds (a read or write that waits longer fails).
* Each connection lives at most :data:`CONNECTION_DEADLINE` seconds in all: a watchdog thread shuts down the sockets
  of those past it (a client sending one byte every few seconds is cut off too).
* At most :data:`MAX_CONNECTIONS` are handled at once; one more is answered ``503`` at once, without a thread.
* A request that fails (a client that went away, a timeout) is one line in the log, never a traceback.
"""
from __future__ import annotations

import json
import logging
import socket
import sys
import threading
import time
from http.server import ThreadingHTTPServer

log = logging.getLogger(__name__)
IDLE_TIMEOUT = 20.0  # seconds: a connection that sends or takes nothing for this long is dropped
CONNECTION_DEADLINE = 300.0  # seconds: the longest one connection (a 64 MiB body at ~250 kB/s) may take
MAX_CONNECTIONS = 16


def busy_response(count: int) -> bytes:
    """The whole 503 answer to a connection beyond ``count`` at once."""
    body = json.dumps({"error": f"the review server is handling {count} requests already; try again"})
    return (f"HTTP/1.0 503 Service Unavailable\r\nContent-Type: application/json\r\nContent-Length: {len(body)}"
            f"\r\nRetry-After: 5\r\nConnection: close\r\n\r\n{body}").encode()


class BoundedHTTPServer(ThreadingHTTPServer):
    """A threading HTTP server with at most ``max_connections`` handler threads, each connection cut off after
    ``deadline`` seconds. (The handler's ``timeout`` attribute sets the per-read socket timeout.)"""

    def __init__(self, address, handler, max_connections: int = MAX_CONNECTIONS,
                 deadline: float = CONNECTION_DEADLINE) -> None:
        super().__init__(address, handler)
        self.deadline, self.max_connections = deadline, max_connections
        self._slots = threading.BoundedSemaphore(max_connections)
        self._live: dict[socket.socket, float] = {}  # connection -> when it must end (time.monotonic())
        self._live_lock = threading.Lock()
        self._closed = threading.Event()
        threading.Thread(target=self._watch, name="review-server-watchdog", daemon=True).start()

    def process_request(self, request, client_address) -> None:
        if not self._slots.acquire(blocking=False):
            log.warning("refused a connection from %s: %d requests in progress", client_address[0],
                        self.max_connections)
            try:
                request.settimeout(1.0)
                request.sendall(busy_response(self.max_connections))
            except OSError:
                pass
            self.shutdown_request(request)
            return
        with self._live_lock:
            self._live[request] = time.monotonic() + self.deadline
        try:
            super().process_request(request, client_address)
        except BaseException:  # no thread started: give its slot back
            self._end(request)
            raise

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._end(request)

    def _end(self, request) -> None:
        with self._live_lock:
            if self._live.pop(request, None) is not None:
                self._slots.release()

    def _cut(self, due_before: float) -> None:
        """Shut down the connections due before ``due_before``: a blocked read in their thread returns at once."""
        with self._live_lock:
            overdue = [s for s, due in self._live.items() if due <= due_before]
        for sock in overdue:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass  # closed meanwhile

    def _watch(self) -> None:
        while not self._closed.wait(1.0):
            self._cut(time.monotonic())

    def server_close(self) -> None:
        self._closed.set()
        self._cut(float("inf"))  # closing: nothing in progress may keep the join below waiting
        super().server_close()

    def handle_error(self, request, client_address) -> None:
        """One line in the log (the client went away, a read timed out), never a traceback."""
        exc = sys.exc_info()[1]
        log.warning("a request from %s failed: %s", client_address[0], f"{type(exc).__name__}: {exc}")
