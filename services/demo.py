"""``timesight demo``: the whole stack as separate processes, a survey of the world, then one task.

Starts a router, the simulated robot (``--world``), perception with the shipped model, the mapstore and
the planner; waits for every liveliness token; drives the robot to look at each table, counter, shelf
and desk so the map fills up; then hands ``--instruction`` to the planner and follows it (steps,
replans, explanations) to the end. Exits 0 when the task succeeds, 1 with the explanation otherwise.
Ctrl-C stops every child process; none is left behind.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import httpx

from services.supervisor import Supervisor, free_port, wait_for_port
from shared.bus import Bus, Inbox
from shared.config import CommonSettings, ZenohSettings
from shared.lifecycle import setup_logging, stop_on_signals
from shared.messages import ActionGoal, ActionResult, Target
from shared.topics import ACTION_GOAL, ACTION_RESULT
from shared.world import World, load_world

SERVICES = ("sim", "perception", "mapstore", "planner")
SURVEYED = ("table", "counter", "shelf", "desk", "cabinet")
log = logging.getLogger("timesight.demo")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", default="apartment", help="world to simulate (apartment, office, hospital)")
    parser.add_argument("--instruction", default="bring me the blue bottle from the kitchen", help="task to run")
    parser.add_argument("--robot", default="r1", help="robot id")
    parser.add_argument("--seed", type=int, default=1, help="seed of the simulated people and sensor")
    parser.add_argument("--time-scale", type=float, default=2.0, help="simulated seconds per wall second")
    parser.add_argument("--logs", type=Path, help="folder for the services' logs and databases (default: temporary)")
    parser.add_argument("--keep", action="store_true", help="keep the stack running after the task, until Ctrl-C")
    parser.add_argument("--status-only", action="store_true", help="start the stack and report, without a task")
    parser.add_argument("--timeout", type=float, default=90.0, help="seconds to wait for the services")
    parser.add_argument("--task-timeout", type=float, default=600.0, help="seconds to let the task run")


@dataclass(frozen=True)
class Viewpoint:
    """Where the robot stands (x, y, yaw) and what it looks at (map frame)."""

    furniture: str
    x: float
    y: float
    yaw: float
    look: tuple[float, float, float]


def viewpoints(world: World, distance_m: float = 1.1) -> list[Viewpoint]:
    """One free standing spot in front of each surveyed piece of furniture, facing it."""
    from services.robotsim.navigation import OccupancyGrid

    grid = OccupancyGrid(world)
    out = []
    for f in world.furniture:
        if f.label not in SURVEYED:
            continue
        top = max(s.centre[2] for s in f.supports())
        room = next((r for r in world.room_specs if r.id == world.room_of(f.position)), None)
        if room is None:
            continue
        cx = sum(p[0] for p in room.polygon) / len(room.polygon)
        cy = sum(p[1] for p in room.polygon) / len(room.polygon)
        dx, dy = cx - f.position[0], cy - f.position[1]
        norm = math.hypot(dx, dy) or 1.0
        reach = distance_m + 0.5 * max(f.size[0], f.size[1])
        spot = grid.nearest_free((f.position[0] + dx / norm * reach, f.position[1] + dy / norm * reach), 1.0)
        if spot is None:
            continue
        yaw = math.atan2(f.position[1] - spot[1], f.position[0] - spot[0])
        out.append(Viewpoint(f.id, spot[0], spot[1], yaw, (f.position[0], f.position[1], top)))
    return out


class Robot:
    """Sends ActionGoals and waits for their results (the demo's own little action client)."""

    def __init__(self, bus: Bus) -> None:
        self.goals = bus.publisher(ACTION_GOAL)
        self.results: Inbox[ActionResult] = bus.inbox(ACTION_RESULT)

    def run(self, action: str, target: Target, timeout_s: float = 120.0) -> ActionResult | None:
        goal_id = f"demo-{uuid.uuid4().hex[:8]}"
        self.goals.put(ActionGoal(goal_id=goal_id, action=action, target=target, timeout_s=timeout_s))  # type: ignore[arg-type]
        deadline = time.monotonic() + timeout_s + 5
        while time.monotonic() < deadline:
            result = self.results.get(timeout=1.0)
            if result is not None and result.goal_id == goal_id:
                return result
        return None


def main(args: argparse.Namespace) -> int:
    setup_logging("warning")
    stop = stop_on_signals()
    world = load_world(args.world)
    log_dir = args.logs or Path(tempfile.mkdtemp(prefix="timesight-demo-"))
    port, map_port, planner_port = free_port(), free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    map_url, planner_url = f"http://127.0.0.1:{map_port}", f"http://127.0.0.1:{planner_port}"
    common = ["--connect", endpoint, "--robot", args.robot]
    say(f"timesight demo: world {args.world}, robot {args.robot}, logs and databases in {log_dir}")
    with Supervisor(log_dir) as sup:
        sup.start("router", ["router", "--listen", endpoint])
        if not wait_for_port(port, 30):
            return fail(f"the router did not start; see {log_dir / 'router.log'}")
        sup.start("sim", ["sim", *common, "--world", args.world, "--seed", str(args.seed),
                          "--time-scale", str(args.time_scale)])  # fmt: skip
        sup.start("perception", ["perception", *common])
        sup.start("mapstore", ["mapstore", *common, "--world", args.world, "--port", str(map_port),
                               "--database", str(log_dir / "map.sqlite")])  # fmt: skip
        sup.start("planner", ["planner", *common, "--world", args.world, "--port", str(planner_port),
                              "--map-url", map_url, "--database", str(log_dir / "planner.sqlite3")])  # fmt: skip
        settings = CommonSettings(robot=args.robot, zenoh=ZenohSettings(mode="client", connect=[endpoint]))
        with Bus.open(settings) as bus:
            missing = set(SERVICES)
            deadline = time.monotonic() + args.timeout
            while missing and time.monotonic() < deadline and not stop.is_set() and not sup.dead():
                missing = bus.wait_for_services(set(SERVICES), 1.0)
            for name in SERVICES:
                say(f"  {name:<11} {'up' if name not in missing else 'NOT UP'}")
            for child in sup.dead():
                say(f"\n{child.name} exited with {child.popen.returncode}:\n{child.tail()}")
            if missing:
                return fail(f"{', '.join(sorted(missing))} did not come up; logs in {log_dir}")
            say(f"viewer: {map_url}/   tasks: {planner_url}/tasks")
            code = 0 if args.status_only else run_demo(args, world, Robot(bus), map_url, planner_url, stop)
            if args.keep and not stop.is_set():
                say("running; Ctrl-C stops every process")
                while not stop.is_set() and not sup.dead():
                    stop.wait(1.0)
            return code


def run_demo(args: argparse.Namespace, world: World, robot: Robot, map_url: str, planner_url: str, stop: object) -> int:
    http = httpx.Client(timeout=10)
    views = viewpoints(world)
    say(f"\nsurveying {len(views)} pieces of furniture")
    for i, v in enumerate(views, 1):
        if stop.is_set():  # type: ignore[attr-defined]
            return 130
        went = robot.run("navigate", Target(x=v.x, y=v.y, yaw=v.yaw))
        if went is None or went.status != "succeeded":
            say(f"  [{i}/{len(views)}] could not reach {v.furniture}: {went.reason if went else 'no answer'}")
            continue
        robot.run("look_at", Target(x=v.look[0], y=v.look[1], z=v.look[2]), timeout_s=30)
        time.sleep(1.5)  # let a few frames through perception and into the map
        objects = http.get(f"{map_url}/objects").json()
        say(f"  [{i}/{len(views)}] looked at {v.furniture}: {len(objects)} objects mapped")
    say(f"\ninstruction: {args.instruction!r}")
    r = http.post(f"{planner_url}/tasks", json={"instruction": args.instruction})
    if r.status_code != 202:
        return fail(f"the planner refused the instruction ({r.status_code}): {r.text}")
    task_id = r.json()["id"]
    return follow(http, planner_url, task_id, args.task_timeout, stop)


def follow(http: httpx.Client, planner_url: str, task_id: str, timeout_s: float, stop: object) -> int:
    """Print the task's progress until it ends; 0 when it succeeded."""
    seen_steps: set[tuple[int, int, str]] = set()
    explained = 0
    state = ""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():  # type: ignore[attr-defined]
        task = http.get(f"{planner_url}/tasks/{task_id}").json()
        if task["state"] != state:
            state = task["state"]
            say(f"  task {state}" + (f" (plan {task['plans']})" if task.get("plans", 1) > 1 else ""))
        for s in task["steps"]:
            key = (s["plan"], s["index"], s["status"])
            if key not in seen_steps and s["status"] != "pending":
                seen_steps.add(key)
                detail = f" — {s['reason']}" if s.get("reason") else ""
                say(f"    step {s['index'] + 1} {s['skill']} {s['target']}: {s['status']}{detail}")
        for e in task["explanations"][explained:]:
            say(f"    explanation: {e.get('text') or e}")
        explained = len(task["explanations"])
        if state in ("succeeded", "failed", "cancelled", "needs_clarification"):
            break
        time.sleep(0.5)
    if state == "succeeded":
        say("\ndone: the task succeeded")
        return 0
    why = task.get("error") or task.get("question") or (task["explanations"][-1] if task["explanations"] else state)
    return fail(f"the task ended {state or 'without an answer'}: {why}")


def say(text: str) -> None:
    print(text, flush=True)


def fail(text: str) -> int:
    print(f"\ntimesight demo: {text}", file=sys.stderr, flush=True)
    return 1
