"""Hostile HTTP input against the real map store and planner: fail-closed auth, 4xx with a reason, never a
500 or a cut stream, bodies refused before they are read, world names that cannot reach host files."""

from __future__ import annotations

import socket
import subprocess
import sys

import httpx
import pytest

from tests.conftest import ROOT
from tests.reliability.conftest import ADMIN_TOKEN, API_TOKEN, Stack

pytestmark = pytest.mark.integration
JSON = {"content-type": "application/json"}
LONE_SURROGATE = b'"\\ud800"'  # a JSON escape that decodes to a str UTF-8 cannot encode


def run_service(args: list[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    import os

    base = {k: v for k, v in os.environ.items() if not k.startswith("TIMESIGHT_")}
    return subprocess.run(
        [sys.executable, "-m", "services", *args], capture_output=True, text=True, cwd=ROOT,
        env={**base, **(env or {})}, timeout=60,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "env", "reason"),
    [
        (["planner", "--host", "0.0.0.0"], {}, "set TIMESIGHT_PLANNER__TOKEN"),
        (["planner", "--host", "0.0.0.0"], {"TIMESIGHT_PLANNER__TOKEN": "change-me"}, "placeholder"),
        (["planner"], {"TIMESIGHT_PLANNER__TOKEN": "change-me"}, "placeholder"),
        (["planner"], {"TIMESIGHT_PLANNER__TOKEN": " padded-secret "}, "blanks"),
        (["mapstore"], {"TIMESIGHT_MAPSTORE__ADMIN_TOKEN": "change-me-too"}, "placeholder"),
        (["mapstore"], {"TIMESIGHT_MAPSTORE__ADMIN_TOKEN": "${TIMESIGHT_ADMIN_TOKEN}"}, "placeholder"),
    ],
)
def test_a_service_that_would_be_open_or_guarded_by_a_placeholder_refuses_to_start(
    args: list[str], env: dict[str, str], reason: str
) -> None:
    out = run_service(args, env)
    assert out.returncode == 2, out.stdout + out.stderr
    assert reason in out.stderr, out.stderr
    assert "Traceback" not in out.stderr


def test_every_mutating_planner_endpoint_needs_the_token(stack: Stack) -> None:
    body = {"instruction": "bring me the blue bottle"}
    calls = [("/tasks", body), ("/tasks/any/cancel", None), ("/tasks/any/answer", {"answer": "the red one"})]
    with httpx.Client(base_url=stack.guarded.url, timeout=30) as http:
        for path, payload in calls:
            assert http.post(path, json=payload).status_code == 401, path
            assert http.post(path, json=payload, headers={"Authorization": "Bearer wrong"}).status_code == 403, path
            assert http.post(path, json=payload, headers={"Authorization": "Basic " + API_TOKEN}).status_code == 401
        ok = http.post("/tasks/any/cancel", headers={"Authorization": f"Bearer {API_TOKEN}"})
        assert ok.status_code == 404, ok.text  # past the check: the task does not exist


def test_the_loopback_dev_mode_is_open_and_says_so(stack: Stack) -> None:
    r = httpx.post(stack.planner.url + "/tasks/any/cancel", timeout=30)
    assert r.status_code == 404, r.text
    assert "dev mode: no token and HTTP on loopback" in stack.planner.proc.log()
    assert "dev mode" not in stack.guarded.proc.log()


@pytest.mark.parametrize("path", ["/tasks", "/tasks/any/answer"])
def test_a_lone_surrogate_in_a_body_is_a_422_that_says_why(stack: Stack, path: str) -> None:
    field = b"instruction" if path == "/tasks" else b"answer"
    body = b'{"' + field + b'": ' + LONE_SURROGATE + b"}"
    for svc, auth in ((stack.planner, {}), (stack.guarded, {"Authorization": f"Bearer {API_TOKEN}"})):
        r = httpx.post(svc.url + path, content=body, headers={**JSON, **auth}, timeout=30)
        assert r.status_code == 422, r.text
        assert "unicode" in r.text and "\\ud800" in r.text


def test_a_stream_that_cannot_be_served_is_refused_before_it_starts(stack: Stack) -> None:
    r = httpx.get(stack.planner.url + "/tasks/nope/events", timeout=10)
    assert r.status_code == 404 and r.headers["content-type"] == "application/json" and "nope" in r.text
    for header in (b"abc", b"\xb2", b"-1", b"99999999999999999999"):  # \xb2 is "²": isdigit() but not int()
        r = httpx.get(stack.mapstore.url + "/events", headers={"Last-Event-ID": header}, timeout=10)
        assert r.status_code == 422 and "Last-Event-ID" in r.text, (header, r.text)
    for since in (10**30, -1):
        r = httpx.get(stack.mapstore.url + "/events", params={"since": since}, timeout=10)
        assert r.status_code == 422 and "since" in r.text, (since, r.text)


def test_a_task_stream_with_a_bad_resume_point_is_a_422_and_a_good_one_streams(stack: Stack) -> None:
    created = httpx.post(stack.planner.url + "/tasks", json={"instruction": "bring me the bottle"}, timeout=30)
    assert created.status_code == 202, created.text
    events = f"{stack.planner.url}/tasks/{created.json()['id']}/events"
    for header in (b"abc", b"\xb2", b"99999999999999999999"):
        r = httpx.get(events, headers={"Last-Event-ID": header}, timeout=10)
        assert r.status_code == 422 and "Last-Event-ID" in r.text, (header, r.text)
    r = httpx.get(events, params={"after": 10**30}, timeout=10)
    assert r.status_code == 422 and "after" in r.text
    with httpx.stream("GET", events, headers={"Last-Event-ID": "0"}, timeout=10) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        assert any(line.startswith("event: created") for line in r.iter_lines())


def raw_post(url: str, path: str, head: bytes, chunks: list[bytes]) -> bytes:
    """POST by hand: the status line the server answers after ``head`` and as many ``chunks`` as it takes."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=30) as s:
        s.sendall(f"POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n".encode() + head)
        for chunk in chunks:
            try:
                s.sendall(chunk)
            except (BrokenPipeError, ConnectionResetError):
                break  # the server answered and closed: the rest was never read
        return s.recv(4096).split(b"\r\n", 1)[0]


def test_a_50_mb_body_is_refused_with_413_before_it_is_read(stack: Stack) -> None:
    too_large = b"HTTP/1.1 413 Request Entity Too Large"
    declared = b"Content-Length: 50000000\r\n\r\n"
    for url, path in ((stack.planner.url, "/tasks"), (stack.mapstore.url, "/admin/world?world=office")):
        head = f"Authorization: Bearer {ADMIN_TOKEN}\r\n".encode() + declared
        assert raw_post(url, path, head, [b"x" * 100_000]) == too_large, url
    # Chunked, so no length is declared: refused once the first 64 KiB have streamed in, not after 50 MB.
    chunked = b"Transfer-Encoding: chunked\r\n\r\n"
    chunk = b"%x\r\n" % 50_000 + b"x" * 50_000 + b"\r\n"
    assert raw_post(stack.planner.url, "/tasks", chunked, [chunk] * 1000) == too_large
    auth = f"Authorization: Bearer {API_TOKEN}\r\n".encode()
    assert raw_post(stack.guarded.url, "/tasks", auth + chunked, [chunk] * 1000) == too_large
    assert httpx.get(stack.planner.url + "/healthz", timeout=10).status_code == 200


@pytest.mark.parametrize("world", ["/etc/passwd", "../../../../etc/passwd", "apartment/../../x", "~root", ""])
def test_a_world_name_never_reaches_a_host_path(stack: Stack, world: str) -> None:
    auth = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
    r = httpx.post(stack.mapstore.url + "/admin/world", params={"world": world}, headers=auth, timeout=10)
    assert r.status_code == 422, r.text
    assert "root:" not in r.text


def test_an_unknown_world_name_is_a_404_listing_the_worlds(stack: Stack) -> None:
    auth = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
    r = httpx.post(stack.mapstore.url + "/admin/world", params={"world": "atlantis"}, headers=auth, timeout=10)
    assert r.status_code == 404 and "atlantis" in r.text and "apartment" in r.text


def rejected(url: str, route: str, status: int) -> float:
    """``timesight_http_rejected_total`` for one route and status, from the service's /metrics."""
    text = httpx.get(url + "/metrics", timeout=10, follow_redirects=True).text
    line = f'timesight_http_rejected_total{{route="{route}",status="{status}"}} '
    values = [float(s.removeprefix(line)) for s in text.splitlines() if s.startswith(line)]
    return values[0] if values else 0.0


@pytest.mark.parametrize(
    ("service", "path", "route", "status"),
    [
        ("mapstore", "/events?since=-5", "/events", 422),
        ("planner", "/tasks/nope/events", "/tasks/{task_id}/events", 404),
        ("guarded", "/tasks/x/cancel", "/tasks/{task_id}/cancel", 401),
    ],
)
def test_every_rejection_is_counted_and_logged_once_a_minute(
    stack: Stack, service: str, path: str, route: str, status: int
) -> None:
    svc = {"mapstore": stack.mapstore, "planner": stack.planner, "guarded": stack.guarded}[service]
    before = rejected(svc.url, route, status)
    method = "POST" if path.endswith("cancel") else "GET"
    for _ in range(20):
        assert httpx.request(method, svc.url + path, timeout=10).status_code == status
    assert rejected(svc.url, route, status) == before + 20
    lines = [line for line in svc.proc.log().splitlines() if f"HTTP {status} on {method} {route}:" in line]
    assert len(lines) == 1, lines


def test_no_hostile_request_of_this_module_was_a_server_error(stack: Stack) -> None:
    for svc in (stack.mapstore, stack.planner, stack.guarded):
        text = httpx.get(svc.url + "/metrics", timeout=10).text
        assert 'timesight_http_rejected_total{route="/tasks",status="413"}' in text or svc is stack.mapstore
        errors = [
            line
            for line in text.splitlines()
            if line.startswith("timesight_http_rejected_total") and 'status="5' in line
        ]
        log = svc.proc.log()
        assert not errors, (errors, [line for line in log.splitlines() if "HTTP 5" in line])
        assert "Traceback" not in log, log[-3000:]
