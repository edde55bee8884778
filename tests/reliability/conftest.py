"""Reliability fixtures: one router, a map store and two planners (dev mode and with a token) per module."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from tests.conftest import Proc, free_port, wait_for_port

ADMIN_TOKEN = "adm-7f3c9e1b"
API_TOKEN = "api-52d8a04c"


@dataclass
class Service:
    proc: Proc
    url: str


def wait_ready(service: Service, path: str, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert service.proc.popen.poll() is None, service.proc.log()
        try:
            if httpx.get(service.url + path, timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise TimeoutError(service.proc.log())


@dataclass
class Stack:
    router: str
    mapstore: Service
    planner: Service  # no token, loopback: dev mode
    guarded: Service  # with API_TOKEN


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """A real router, map store and two planners on loopback, stopped at the end of the module."""
    tmp: Path = tmp_path_factory.mktemp("reliability")
    procs: list[Proc] = []

    def start(name: str, args: list[str], env: dict[str, str] | None = None) -> Proc:
        procs.append(Proc(args, tmp / f"{name}.log", env))
        return procs[-1]

    try:
        port = free_port()
        router = f"tcp/127.0.0.1:{port}"
        start("router", ["router", "--listen", router])
        wait_for_port(port, 60)
        map_port, planner_port, guarded_port = free_port(), free_port(), free_port()
        mapstore = Service(
            start("mapstore", ["mapstore", "--connect", router, "--port", str(map_port),
                               "--database", str(tmp / "map.sqlite")],
                  {"TIMESIGHT_MAPSTORE__ADMIN_TOKEN": ADMIN_TOKEN}),
            f"http://127.0.0.1:{map_port}",
        )  # fmt: skip
        common = ["planner", "--connect", router, "--map-url", mapstore.url, "--world", "apartment"]
        planner = Service(
            start("planner", [*common, "--port", str(planner_port), "--database", str(tmp / "p.sqlite3")]),
            f"http://127.0.0.1:{planner_port}",
        )
        guarded = Service(
            start("guarded", [*common, "--port", str(guarded_port), "--database", str(tmp / "g.sqlite3")],
                  {"TIMESIGHT_PLANNER__TOKEN": API_TOKEN}),
            f"http://127.0.0.1:{guarded_port}",
        )  # fmt: skip
        wait_ready(mapstore, "/readyz")
        wait_ready(planner, "/healthz")
        wait_ready(guarded, "/healthz")
        yield Stack(router, mapstore, planner, guarded)
    finally:
        for p in reversed(procs):
            p.stop()
