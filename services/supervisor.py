"""Start a set of timesight services as child processes, and make sure none is left behind."""

from __future__ import annotations

import logging
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

log = logging.getLogger("timesight.supervisor")


# Ports handed out for services to bind later come from below Linux's ephemeral range (32768-60999): a
# port the kernel picked for ``bind(0)`` is the kind every Zenoh peer listening on ``tcp/...:0`` also gets,
# and one of them could take it before the service binds (seen as "address already in use").
_PORTS = random.Random()
_GIVEN: set[int] = set()  # never hand out the same port twice in one process


def free_port(host: str = "127.0.0.1", low: int = 20000, high: int = 32000) -> int:
    """A TCP port on ``host`` that is free now, outside the ephemeral range."""
    for _ in range(200):
        port = _PORTS.randrange(low, high)
        if port in _GIVEN:
            continue
        with socket.socket() as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            _GIVEN.add(port)
            return port
    raise OSError(f"no free port in {low}-{high} on {host}")


def wait_for_port(port: int, timeout_s: float, host: str = "127.0.0.1") -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.05)
    return False


@dataclass
class Child:
    name: str
    args: list[str]
    log_path: Path
    popen: subprocess.Popen[bytes]
    log_file: IO[bytes] = field(repr=False)

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, lines: int = 20) -> str:
        self.log_file.flush()
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])


class Supervisor:
    """Children run ``python -m services ...`` in their own process groups, logging to ``log_dir``.

    Use as a context manager: leaving it (normally, by exception or Ctrl-C) stops every child with
    SIGTERM, then SIGKILL after ``grace_s``.
    """

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None, grace_s: float = 5.0) -> None:
        self.log_dir = log_dir
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.grace_s = grace_s
        self.children: list[Child] = []
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, args: Sequence[str]) -> Child:
        log_path = self.log_dir / f"{name}.log"
        log_file = open(log_path, "ab")  # noqa: SIM115 - owned by the Child, closed in stop_all()
        popen = subprocess.Popen(
            [sys.executable, "-m", "services", *args],
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=self.env,
            start_new_session=True,
        )
        child = Child(name, list(args), log_path, popen, log_file)
        self.children.append(child)
        log.info("started %s (pid %d): timesight %s", name, popen.pid, " ".join(args))
        return child

    def stop(self, child: Child, kill: bool = False) -> None:
        if child.alive():
            os.killpg(child.popen.pid, signal.SIGKILL if kill else signal.SIGTERM)
            try:
                child.popen.wait(self.grace_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s; killing it", child.name, self.grace_s)
                os.killpg(child.popen.pid, signal.SIGKILL)
                child.popen.wait(self.grace_s)
        child.log_file.close()

    def stop_all(self) -> None:
        for child in reversed(self.children):
            self.stop(child)
        self.children.clear()

    def dead(self) -> list[Child]:
        return [c for c in self.children if not c.alive()]

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()
