"""A local OpenAI-compatible chat-completions server with scripted answers (the edge CI cannot run).

It speaks the real wire protocol: ``POST /v1/chat/completions`` with a JSON body, answered with
``chat.completion`` JSON (id, object, created, model, choices[].message, usage) or an error
object. Each request pops the next scripted reply; ``llamacpp=True`` makes it refuse structured
output the way llama-cpp-python's server does (HTTP 500 for ``json_schema``, and for a
``json_object`` schema that still holds ``$defs`` references).
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


@dataclass(frozen=True)
class Reply:
    """One scripted answer: a completion text, or an HTTP error, optionally after ``delay_s``."""

    content: str = ""
    status: int = 200
    delay_s: float = 0.0
    finish_reason: str = "stop"

    @staticmethod
    def plan(steps: list[tuple[str, str, str | None]], question: str | None = None) -> Reply:
        body = {
            "reasoning": "scripted",
            "steps": [{"skill": s, "target": t, "object": o} for s, t, o in steps],
            "question": question,
        }
        return Reply(json.dumps(body))


class FakeOpenAI:
    """``with FakeOpenAI([...]) as llm:`` serves on ``llm.url`` (``http://127.0.0.1:<port>/v1``)."""

    def __init__(self, replies: list[Reply], llamacpp: bool = False, model: str = "fake-model") -> None:
        self.replies: deque[Reply] = deque(replies)
        self.requests: list[dict[str, Any]] = []
        self.llamacpp = llamacpp
        self.model = model
        self.release = threading.Event()  # set at exit, so a delayed reply never outlives the test
        self._lock = threading.Lock()
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}/v1"

    def __enter__(self) -> FakeOpenAI:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release.set()
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)

    def _answer(self, body: dict[str, Any]) -> tuple[int, dict[str, Any], float]:
        with self._lock:
            self.requests.append(body)
            fmt = body.get("response_format") or {}
            if self.llamacpp and fmt.get("type") == "json_schema":
                return 500, {"error": {"message": "json_schema is not supported", "type": "server_error"}}, 0.0
            if self.llamacpp and fmt.get("type") == "json_object" and "$ref" in json.dumps(fmt.get("schema", {})):
                return 500, {"error": {"message": "KeyError: '#/$defs/Step'", "type": "server_error"}}, 0.0
            reply = self.replies.popleft() if self.replies else Reply(status=500, content="script exhausted")
        if reply.status != 200:
            return reply.status, {"error": {"message": reply.content, "type": "scripted", "code": reply.status}}, 0.0
        completion = {
            "id": f"chatcmpl-{len(self.requests)}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": body.get("model", self.model),
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": reply.content},
                    "finish_reason": reply.finish_reason,
                }
            ],
            "usage": {"prompt_tokens": 100, "completion_tokens": 20, "total_tokens": 120},
        }
        return 200, completion, reply.delay_s

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                if self.path != "/v1/chat/completions":
                    self._send(404, {"error": {"message": f"no route {self.path}"}})
                    return
                length = int(self.headers.get("Content-Length", "0"))
                try:
                    body = json.loads(self.rfile.read(length))
                except json.JSONDecodeError:
                    self._send(400, {"error": {"message": "body is not JSON"}})
                    return
                status, payload, delay_s = fake._answer(body)
                if delay_s:
                    fake.release.wait(delay_s)
                self._send(status, payload)

            def _send(self, status: int, payload: dict[str, Any]) -> None:
                data = json.dumps(payload).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client timed out and went away

            def log_message(self, format: str, *args: Any) -> None:
                return

        return Handler
