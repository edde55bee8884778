"""The e2e benchmark's stack of one (arm, world): sim, perception, mapstore and planner started, surveyed, stopped."""

from __future__ import annotations

import argparse
import hashlib
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx

from bench.stack_errors import Interrupted, StackError
from services.demo import SERVICES, Robot, viewpoints
from services.robotsim.bridge import SIM_CONTROL
from services.supervisor import Supervisor, free_port, wait_for_port
from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.messages import GroundTruth, Target
from shared.world import World

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "services" / "perception" / "models" / "scene_graph.onnx"
DISTURBED = ROOT / "services" / "robotsim" / "scenarios" / "disturbed.toml"  # --disturbed: the regime
ARMS: dict[str, dict[str, str]] = {
    "robust_replan": {},
    "paper_replan": {"TIMESIGHT_MAPSTORE__CORE__FILTER_MODE": "paper"},
    "none_replan": {"TIMESIGHT_MAPSTORE__CORE__FILTER_MODE": "none"},
    "robust_noreplan": {"TIMESIGHT_PLANNER__MAX_REPLANS": "0"},
}
# The default 640x480 camera (fx = fy = 525) at half the size; perception resizes to the model's input.
SIM_ENV = {
    "TIMESIGHT_SIM__CAMERA__WIDTH": "320",
    "TIMESIGHT_SIM__CAMERA__HEIGHT": "240",
    "TIMESIGHT_SIM__CAMERA__FX": "262.5",
    "TIMESIGHT_SIM__CAMERA__FY": "262.5",
}


STOP = threading.Event()


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.exists() else ""


class Stack:
    """Sim, perception, mapstore and planner for one arm in one world, with the bench's own bus session."""

    def __init__(self, sup: Supervisor, bus: Bus, map_url: str, planner_url: str) -> None:
        self.sup = sup
        self.bus = bus
        self.robot = Robot(bus)
        self.http = httpx.Client(timeout=15)
        self.map_url = map_url
        self.planner_url = planner_url

    def check(self) -> None:
        """Raise StackError naming any service that has exited; Interrupted when the run is stopping."""
        if STOP.is_set():
            raise Interrupted
        dead = self.sup.dead()
        if dead:
            raise StackError("; ".join(f"{c.name} exited with {c.popen.returncode}:\n{c.tail()}" for c in dead))

    def control(self, **params: str) -> GroundTruth:
        return self.bus.query(SIM_CONTROL, params, timeout_s=10)

    def objects(self) -> list[dict[str, Any]]:
        r = self.http.get(f"{self.map_url}/objects")
        r.raise_for_status()
        return list(r.json())


@contextmanager
def stack(arm: str, world: str, endpoint: str, log_dir: Path, args: argparse.Namespace, robot: str) -> Iterator[Stack]:
    """Start the four services for ``arm`` in ``world`` and wait for them; stop them all on exit."""
    env = {**SIM_ENV, **ARMS[arm]}
    regime = ["--config", str(DISTURBED)] if args.disturbed else []
    map_port, planner_port = free_port(), free_port()
    map_url, planner_url = f"http://127.0.0.1:{map_port}", f"http://127.0.0.1:{planner_port}"
    common = ["--connect", endpoint, "--robot", robot]
    with Supervisor(log_dir, env=env) as sup:
        sup.start("sim", ["sim", *common, *regime, "--world", world, "--seed", str(args.seed),
                          "--time-scale", str(args.time_scale)])  # fmt: skip
        sup.start("perception", ["perception", *common, "--model", str(args.model)])
        sup.start("mapstore", ["mapstore", *common, "--world", world, "--port", str(map_port),
                               "--database", str(log_dir / "map.sqlite")])  # fmt: skip
        sup.start("planner", ["planner", *common, "--world", world, "--port", str(planner_port),
                              "--map-url", map_url, "--database", str(log_dir / "planner.sqlite3")])  # fmt: skip
        settings = CommonSettings(robot=robot, zenoh=ZenohSettings(mode="client", connect=[endpoint]))
        with Bus.open(settings) as bus:
            missing = set(SERVICES)
            deadline = time.monotonic() + args.start_timeout
            while missing and time.monotonic() < deadline and not sup.dead():
                missing = bus.wait_for_services(set(SERVICES), 1.0)
            ports_up = all(wait_for_port(p, max(1.0, deadline - time.monotonic())) for p in (map_port, planner_port))
            if missing or sup.dead() or not ports_up:
                # a child that exited is the cause; otherwise those that never came up
                problems = [f"{c.name} exited with {c.popen.returncode}" for c in sup.dead()]
                bad = {c.name for c in sup.dead()}
                if not problems:
                    problems = [f"{name} never declared itself alive" for name in sorted(missing)]
                    problems += [] if ports_up else ["the mapstore or planner HTTP port did not open"]
                    bad = missing or {"mapstore", "planner"}
                tails = "\n".join(f"--- {c.name} ({c.log_path}):\n{c.tail()}" for c in sup.children if c.name in bad)
                raise StackError(f"{arm}/{world}: {'; '.join(problems)}\n{tails}")
            s = Stack(sup, bus, map_url, planner_url)
            try:
                yield s
            finally:
                s.http.close()


def survey(s: Stack, world: World, dwell_s: float) -> int:
    """Look at every surveyed piece of furniture; returns how many objects the map then holds."""
    for v in viewpoints(world):
        s.check()
        went = s.robot.run("navigate", Target(x=v.x, y=v.y, yaw=v.yaw), timeout_s=60)
        if went is None or went.status != "succeeded":
            continue
        s.robot.run("look_at", Target(x=v.look[0], y=v.look[1], z=v.look[2]), timeout_s=20)
        time.sleep(dwell_s)  # frames through perception and into the map (wall clock: perception's pace)
    return len(s.objects())
