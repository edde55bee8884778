"""Planner test fixtures: one Zenoh router per module for the in-process executor tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import Proc, free_port, wait_for_port


@pytest.fixture(scope="module")
def module_router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real ``timesight router`` on a free loopback port, shared by one module's tests."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log: Path = tmp_path_factory.mktemp("router") / "router.log"
    proc = Proc(["router", "--listen", endpoint], log)
    try:
        wait_for_port(port, 30)
    except TimeoutError:
        proc.stop()
        raise RuntimeError(f"router did not start:\n{proc.log()}") from None
    yield endpoint
    proc.stop()
