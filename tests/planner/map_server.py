"""STAND-IN for the mapstore's HTTP API in the planner's tests: serves a golden MapSnapshot.

It answers ``GET /map`` with the snapshot's JSON exactly as the mapstore specifies it (msgspec
encoding of shared.messages.MapSnapshot) and 404 for ``format=prompt``, so the planner renders its
own prompt. To be replaced by the real mapstore in the end-to-end issue.
"""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlsplit

import msgspec

from shared.messages import MapSnapshot


class GoldenMapServer:
    """``with GoldenMapServer(snapshot) as m:`` serves on ``m.url``; :meth:`set` swaps the map."""

    def __init__(self, snapshot: MapSnapshot) -> None:
        self._snapshot = snapshot
        self._lock = threading.Lock()
        self.requests = 0
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}"

    def set(self, snapshot: MapSnapshot) -> None:
        with self._lock:
            self._snapshot = snapshot

    def get(self) -> MapSnapshot:
        with self._lock:
            return self._snapshot

    def __enter__(self) -> GoldenMapServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                url = urlsplit(self.path)
                query = parse_qs(url.query)
                if url.path != "/map" or query.get("format") == ["prompt"]:
                    self._send(404, b'{"detail":"not found"}')
                    return
                server.requests += 1
                self._send(200, msgspec.json.encode(server.get()))

            def _send(self, status: int, data: bytes) -> None:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, format: str, *args: Any) -> None:
                return

        return Handler
