"""The whole stack for end-to-end tests: simulator, perception with the shipped model, mapstore, planner.

Every service is a real process on a real router (the ``spawn`` fixture); the test talks to them as a
user would: HTTP to the mapstore and planner, Zenoh to the simulator's control queryable (to play the
person who moves things) and to the robot's action keys (to survey the room before a task).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from services.demo import Robot, Viewpoint, viewpoints
from services.robotsim.bridge import SIM_CONTROL
from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.messages import GroundTruth, Target
from shared.world import load_world
from tests.conftest import Proc, free_port, wait_for_port

SERVICES = {"sim", "perception", "mapstore", "planner"}
TERMINAL = {"succeeded", "failed", "cancelled", "needs_clarification"}


class Stack:
    def __init__(self, spawn: Callable[..., Proc], router: str, tmp: Path, world: str = "apartment") -> None:
        self.spawn, self.router, self.tmp = spawn, router, tmp
        self.world = load_world(world)
        self.map_port, planner_port = free_port(), free_port()
        self.map_url, self.planner_url = f"http://127.0.0.1:{self.map_port}", f"http://127.0.0.1:{planner_port}"
        common = ["--connect", router]
        self.procs: dict[str, Proc] = {
            "sim": spawn(["sim", *common, "--world", world, "--seed", "3", "--time-scale", "2"]),
            "perception": spawn(["perception", *common]),
        }
        self.start_mapstore()
        self.procs["planner"] = spawn(
            ["planner", *common, "--world", world, "--port", str(planner_port), "--map-url", self.map_url,
             "--database", str(tmp / "planner.sqlite3")]
        )  # fmt: skip
        self.bus = Bus.open(CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router])))
        missing = self.bus.wait_for_services(SERVICES, 120)
        if missing:
            logs = "\n".join(f"--- {n}\n{p.log()[-3000:]}" for n, p in self.procs.items())
            self.bus.close()
            raise RuntimeError(f"{sorted(missing)} did not come up\n{logs}")
        self.robot = Robot(self.bus)
        self.http = httpx.Client(timeout=10)

    def start_mapstore(self) -> None:
        self.procs["mapstore"] = self.spawn(
            ["mapstore", "--connect", self.router, "--world", self.world.name, "--port", str(self.map_port),
             "--database", str(self.tmp / "map.sqlite")]
        )  # fmt: skip
        wait_for_port(self.map_port, 60)

    def close(self) -> None:
        self.http.close()
        self.bus.close()

    # ------------------------------------------------------------------ as a user
    def survey(self, furniture: set[str], settle_s: float = 2.0) -> list[Viewpoint]:
        """Drive to a spot before each named piece of furniture, look at it and let the map fill."""
        views = [v for v in viewpoints(self.world) if v.furniture in furniture]
        for v in views:
            went = self.robot.run("navigate", Target(x=v.x, y=v.y, yaw=v.yaw))
            assert went is not None and went.status == "succeeded", (v, went)
            self.robot.run("look_at", Target(x=v.look[0], y=v.look[1], z=v.look[2]), timeout_s=30)
            time.sleep(settle_s)
        return views

    def objects(self, **params: str) -> list[dict[str, Any]]:
        return self.http.get(f"{self.map_url}/objects", params=params).json()  # type: ignore[no-any-return]

    def post_task(self, instruction: str) -> httpx.Response:
        return self.http.post(f"{self.planner_url}/tasks", json={"instruction": instruction})

    def task(self, task_id: str) -> dict[str, Any]:
        return self.http.get(f"{self.planner_url}/tasks/{task_id}").json()  # type: ignore[no-any-return]

    def wait_task(
        self, task_id: str, until: Callable[[dict[str, Any]], bool], timeout_s: float = 240
    ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            task = self.task(task_id)
            if until(task):
                return task
            time.sleep(0.3)
        raise AssertionError(f"task never reached the condition in {timeout_s} s: {self.task(task_id)}")

    def control(self, op: str, **params: object) -> GroundTruth:
        """The simulator's control queryable: a person moving, removing or adding things."""
        return self.bus.query(SIM_CONTROL, {"op": op, **{k: str(v) for k, v in params.items()}}, timeout_s=10)

    def logs(self) -> str:
        return "\n".join(f"--- {n}\n{p.log()[-4000:]}" for n, p in self.procs.items())


def ended(task: dict[str, Any]) -> bool:
    return task["state"] in TERMINAL


def running_a_step(task: dict[str, Any]) -> bool:
    return any(s["status"] == "active" for s in task["steps"]) or ended(task)
