"""``timesight demo``: the whole stack comes up, and Ctrl-C leaves no process behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = [pytest.mark.e2e, pytest.mark.integration, pytest.mark.slow]


def children(pid: int) -> set[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return {int(p) for p in out.stdout.split()}


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().split()[2] != "Z"


def test_demo_brings_the_stack_up_and_ctrl_c_stops_every_process(tmp_path: Path) -> None:
    demo = subprocess.Popen(
        [sys.executable, "-m", "services", "demo", "--status-only", "--keep", "--logs", str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    try:
        assert demo.stdout is not None
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            line = demo.stdout.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("running; Ctrl-C"):
                break
        text = "".join(lines)
        assert "running; Ctrl-C" in text, text + "".join(p.read_text() for p in tmp_path.glob("*.log"))
        for name in ("sim", "perception", "mapstore", "planner"):
            assert f"{name:<11} up" in text
        kids = children(demo.pid)
        assert len(kids) == 5, kids  # router + four services
        demo.send_signal(signal.SIGINT)
        assert demo.wait(30) == 0
        deadline = time.monotonic() + 10
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(k) for k in kids), "a child process outlived the demo"
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait(10)
        if demo.stdout:
            demo.stdout.close()
