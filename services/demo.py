"""``timesight demo``: the whole stack as separate processes, a survey of the world, then one task.

Starts a router, the simulated robot (``--world``), perception with the shipped model (or ``--model``), the
mapstore and the planner; waits for every liveliness token; drives the robot to look at each table, counter, shelf
and desk so the map fills up; then hands ``--instruction`` to the planner and follows it (steps,
replans, explanations) to the end. As the robot sets off, a person moves the target along its table
or shelf (``--no-move`` to leave it; ``--scenario busy`` for people moving things all along), so the
map has to notice and the planner to replan. Exits 0 when the task succeeds, 1 with the explanation
otherwise. Ctrl-C stops every child process; none is left behind.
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
import numpy as np

from services.robotsim.bridge import SIM_CONTROL
from services.supervisor import Supervisor, free_port, wait_for_port
from shared.bus import Bus, Inbox
from shared.config import CommonSettings, ZenohSettings
from shared.lifecycle import setup_logging, stop_on_signals
from shared.messages import ActionGoal, ActionResult, Target
from shared.topics import ACTION_GOAL, ACTION_RESULT
from shared.world import World, load_world

SERVICES = ("sim", "perception", "mapstore", "planner")
SCENARIOS = Path(__file__).resolve().parent / "robotsim" / "scenarios"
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
    parser.add_argument(
        "--model", type=Path, help="ONNX detector for perception: YOLO-seg or Mask R-CNN export (docs/DETECTORS.md)"
    )
    parser.add_argument("--task-timeout", type=float, default=600.0, help="seconds to let the task run")
    parser.add_argument("--no-move", action="store_true", help="nobody moves the target while the task runs")
    parser.add_argument(
        "--scenario", help="people in the simulator: calm, busy, moving_target (services/robotsim/scenarios/)"
    )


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
        self.bus = bus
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
        scenario = ["--config", str(SCENARIOS / f"{args.scenario}.toml")] if args.scenario else []
        sup.start("sim", ["sim", *common, *scenario, "--world", args.world, "--seed", str(args.seed),
                          "--time-scale", str(args.time_scale)])  # fmt: skip
        sup.start("perception", ["perception", *common, *(["--model", str(args.model)] if args.model else [])])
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
    person = None if args.no_move else Person(robot.bus, world, http, map_url)
    return follow(http, planner_url, task_id, args.task_timeout, stop, person)


class Person:
    """Someone who moves the task's target along its table or shelf just as the robot sets off."""

    def __init__(self, bus: Bus, world: World, http: httpx.Client, map_url: str) -> None:
        self.bus, self.world, self.http, self.map_url = bus, world, http, map_url
        self.done = False

    def act(self, task: dict[str, object]) -> None:
        steps = task["steps"]
        if self.done or not isinstance(steps, list) or not any(s["status"] == "active" for s in steps):
            return
        self.done = True
        pick = next((s for s in steps if s["skill"] == "PICK"), None)
        if pick is None:
            return
        mapped = self.http.get(f"{self.map_url}/objects/{pick['target']}")
        if mapped.status_code != 200:
            return
        obj = mapped.json()
        truth = self.bus.query(SIM_CONTROL, {"op": "truth"}, timeout_s=10)
        near = [o for o in truth.objects if o.label == obj["label"] and not o.held]
        if not near:
            return
        target = min(near, key=lambda o: math.dist(o.position[:2], obj["position"][:2]))
        spot = self._spot(target.position)
        if spot is None:
            return
        self.bus.query(SIM_CONTROL, {"op": "move", "id": target.id, "x": f"{spot[0]:.3f}", "y": f"{spot[1]:.3f}",
                                     "z": f"{spot[2]:.3f}"}, timeout_s=10)  # fmt: skip
        say(f"    (a person moves the {obj['label']} {math.dist(spot[:2], target.position[:2]):.2f} m along its "
            f"{self.world.furniture_by_id()[spot[3]].label})")  # fmt: skip

    def _spot(self, position: list[float]) -> tuple[float, float, float, str] | None:
        """The free point of the object's own support farthest from it (at most 0.5 m, 8 cm in from the edge)."""
        xy = np.asarray(position[:2])
        under = [s for s in self.world.supports() if bool(s.contains(xy)) and abs(s.centre[2] - position[2]) < 0.3]
        if not under:
            return None
        sup = min(under, key=lambda s: abs(s.centre[2] - position[2]))
        u, v = np.meshgrid(np.linspace(-sup.half[0] + 0.08, sup.half[0] - 0.08, 15),
                           np.linspace(-sup.half[1] + 0.08, sup.half[1] - 0.08, 7))  # fmt: skip
        cand = sup.to_map(np.stack([u.ravel(), v.ravel()], -1))
        d = np.linalg.norm(cand - xy, axis=1)
        ok = d <= 0.5
        if not ok.any():
            return None
        k = int(np.argmax(np.where(ok, d, -1.0)))
        return float(cand[k, 0]), float(cand[k, 1]), float(sup.centre[2]), sup.furniture


def follow(
    http: httpx.Client, planner_url: str, task_id: str, timeout_s: float, stop: object, person: Person | None = None
) -> int:
    """Print the task's progress until it ends; 0 when it succeeded."""
    seen_steps: set[tuple[int, int, str]] = set()
    explained = 0
    state = ""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():  # type: ignore[attr-defined]
        task = http.get(f"{planner_url}/tasks/{task_id}").json()
        if person is not None:
            person.act(task)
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
