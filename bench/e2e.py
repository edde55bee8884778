"""End-to-end benchmark: task success and time to success of the whole stack while someone moves the target.

Four arms, each the real stack (router, simulator, perception with the shipped model, mapstore,
planner: separate processes over one Zenoh router) differing only in settings:

| arm | mapstore filter | planner |
| --- | --- | --- |
| robust_replan | robust (default) | replanning (max_replans 3, default) |
| paper_replan | ``TIMESIGHT_MAPSTORE__CORE__FILTER_MODE=paper`` | replanning |
| none_replan | ``TIMESIGHT_MAPSTORE__CORE__FILTER_MODE=none`` | replanning |
| robust_noreplan | robust | ``TIMESIGHT_PLANNER__MAX_REPLANS=0`` |

For each world (apartment, office, hospital) and arm the stack is started once and the robot
surveys the world (``services.demo.viewpoints``: navigate, look at, ``--dwell`` s for frames to
reach the map). Then the world's episodes run in sequence. ``--jobs`` (2) stacks run at once, each
with its own robot id on the one router; a world's first arm chooses the targets after its survey,
and that world's other arms wait for them. One stack keeps about 0.8 of the host's 2 cores busy
(``ps`` CPU times during a survey: perception 0.39 core, the simulator 0.32, planner 0.05, mapstore
0.03), so two fit.

Each episode resets the simulator (``op=reset``, the episode's seed: the world as written, the
robot at its start; the map is *not* reset and has to adapt), posts "bring me the <colour> <label>
from the <room>" and, as soon as the task's first step is active, moves the target to a random
support of another piece of furniture (``op=move`` with x, y, z drawn by the simulator's own
placement rule, restricted to other furniture and to spots the robot can reach: ``Reach``; 2-6 % of
the shipped worlds' support area is not, mostly the far edges of beds, desks and sofas against a
wall). The episode's seed fixes where it goes, so every
arm sees the same episodes. An episode ends when the task does (succeeded / failed / cancelled /
needs_clarification) or after ``--episode-timeout`` s (then it is cancelled: ``timeout``); a target
not in that arm's map is searched for from the start (a 422, a failure with its reason, only when the
planner cannot search). Success is checked against
the simulator: a task the planner calls succeeded whose handed-over object is not the target
counts as ``wrong_object``. Time to success is wall seconds from POST /tasks to the end of the task.

Targets: per world, ground-truth objects that the instruction names alone (unique colour + label
+ room in the simulator's truth) and that the map holds after the survey (a mapped object of that
label, colour and room within ``MATCH_M`` of it), in a seeded order. The map consulted is that of
the world's first arm (robust_replan by default) — this favours that arm slightly, since another
arm's map may lack a target by chance; each record says whether its arm's map held the target when
the task was posted (``mapped``), and ``common`` success rates count only episodes whose target
every arm's map held. When the map holds too few candidates, ground-truth candidates that it does
not hold fill the rest (every arm then searches for them). So the tasks depend on the model: one that
maps more objects is given targets another would not have been. ``--targets-from E2E_JSON`` replays an
earlier result's episodes instead (each world's targets and seeds, in order; --episodes and --seed are
ignored), so that two models are compared on the same tasks; ``--model M.onnx`` gives perception another
model than the shipped one (a candidate, say), with no copy into the checkout.

The simulator runs ``--time-scale`` times faster than real time with a 320x240 camera
(fx = fy = 262.5, the default 640x480/525 camera scaled; perception resizes to the model's input,
384x480 for the shipped model, so the model sees these frames upsampled). Logs of every service go to a
temporary folder (printed); every child is stopped at the end, on an exception and on Ctrl-C.

A search of every support (14-28 looks) takes 20-45 s, most of it the robot driving (a look takes about
0.6 s, both views; a GOTO 0.2-3.8 s at the default time scale of 10); ``--episode-timeout`` (60 s) bounds
each task. The run's wall time is recorded in the JSON.

    .venv/bin/python bench/e2e.py                     # the default: 30 episodes, 10 per world
    .venv/bin/python bench/e2e.py --episodes 6        # 2 per world, every arm
    .venv/bin/python bench/e2e.py --arms robust_replan --worlds office --episodes 2
    .venv/bin/python bench/e2e.py --arms robust_replan --targets-from old.json --out new.json
    .venv/bin/python bench/e2e.py --arms robust_replan --targets-from old.json --model cand.onnx --out cand.json

Writes bench/results/e2e.json (arms.<arm>.success_rate, time_to_success_s, episodes, per-episode
records, wall time, settings) and bench/results/e2e.png. A failed episode's record holds ``seen_there``:
the map's objects where the target was put, each marked ``new`` when first seen during the episode;
``arms.<arm>.failed_with_new_object_at_target`` counts failures by whether a new object there had the
target's label (``same_label``: read in another colour), only other labels (``other_label``: the model
named it something else), or there was none (``nothing_new``: not detected); ``named_by_planner`` counts
those whose explanation named a new object there (a failed search lists what it saw in the instruction's
colour under another name).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import signal
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.demo import SERVICES, Robot, viewpoints  # noqa: E402
from services.planner.skill_planner import Geometry  # noqa: E402
from services.robotsim.bridge import SIM_CONTROL  # noqa: E402
from services.robotsim.navigation import OccupancyGrid  # noqa: E402
from services.robotsim.settings import RobotSettings  # noqa: E402
from services.robotsim.shapes import object_centre_height, object_extent  # noqa: E402
from services.supervisor import Supervisor, free_port, wait_for_port  # noqa: E402
from shared.bus import Bus, BusError  # noqa: E402
from shared.config import CommonSettings, ZenohSettings  # noqa: E402
from shared.messages import GroundTruth, Target, TruthObject  # noqa: E402
from shared.vocabulary import OBJECT_CLASSES  # noqa: E402
from shared.world import World, load_world  # noqa: E402

RESULTS = Path(__file__).parent / "results"
WORLDS = ("apartment", "office", "hospital")
MODEL = ROOT / "services" / "perception" / "models" / "scene_graph.onnx"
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
ENDED = ("succeeded", "failed", "cancelled", "needs_clarification")
MATCH_M = 0.5  # a mapped object this close to a truth object of its label, colour and room is that object
SEEN_THERE_M = 0.35  # after a failure, map objects this close to where the target was put are recorded ...
SEEN_THERE_DZ_M = 0.4  # ... and within this height of it


class StackError(RuntimeError):
    """A service did not start or died; the message holds the tail of its log."""


class Interrupted(Exception):
    """The run is stopping (Ctrl-C, or another stack failed): a job ends at its next check."""


STOP = threading.Event()


@dataclass(frozen=True)
class Candidate:
    """A target: the object's id and the instruction that names it alone."""

    id: str
    label: str
    colour: str
    room: str
    instruction: str


def say(text: str) -> None:
    print(text, flush=True)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.exists() else ""


# ------------------------------------------------------------------ the stack of one (arm, world)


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
    map_port, planner_port = free_port(), free_port()
    map_url, planner_url = f"http://127.0.0.1:{map_port}", f"http://127.0.0.1:{planner_port}"
    common = ["--connect", endpoint, "--robot", robot]
    with Supervisor(log_dir, env=env) as sup:
        sup.start("sim", ["sim", *common, "--world", world, "--seed", str(args.seed),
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


# ------------------------------------------------------------------ targets


def candidates(world: World, truth: GroundTruth) -> list[Candidate]:
    """Graspable truth objects that "the <colour> <label> from the <room>" names alone."""
    rooms = {r.id: r.name for r in world.room_specs}
    key = lambda o: (o.label, o.attributes.get("colour", ""), o.room)  # noqa: E731
    counts: dict[tuple[str, str, str | None], int] = {}
    for o in truth.objects:
        counts[key(o)] = counts.get(key(o), 0) + 1
    out = []
    for o in sorted(truth.objects, key=lambda o: o.id):
        colour = o.attributes.get("colour", "")
        if o.held or o.room is None or o.label not in OBJECT_CLASSES or not colour or counts[key(o)] > 1:
            continue
        phrase = f"bring me the {colour} {o.label} from the {rooms[o.room]}"
        out.append(Candidate(o.id, o.label, colour, o.room, phrase))
    return out


def mapped(objects: list[dict[str, Any]], truth: TruthObject) -> bool:
    """Whether the map holds ``truth``: an object of its label, colour and room near it, not missing."""
    colour = truth.attributes.get("colour")
    for m in objects:
        if m["label"] != truth.label or m.get("attributes", {}).get("colour") != colour or m.get("room") != truth.room:
            continue
        if m.get("state") == "missing":
            continue
        if math.dist(m["position"][:2], truth.position[:2]) <= MATCH_M:
            return True
    return False


def choose_targets(
    world: World, truth: GroundTruth, objects: list[dict[str, Any]], n: int, seed: int
) -> list[Candidate]:
    """``n`` targets: candidates the map holds in a seeded order, then (if too few) the others, repeating if needed."""
    by_id = {o.id: o for o in truth.objects}
    cands = candidates(world, truth)
    rng = np.random.default_rng(seed)
    order = [cands[i] for i in rng.permutation(len(cands))]
    held = [c for c in order if mapped(objects, by_id[c.id])]
    rest = [c for c in order if c not in held]
    pool = held + rest
    if not pool:
        return []
    return [pool[k % len(pool)] for k in range(n)]


def replayed_episodes(path: Path, worlds: list[str]) -> dict[str, list[tuple[str, int]]]:
    """Each world's episodes in an earlier run's result (``--targets-from``): (target id, seed), in order.

    SystemExit with the reason when the file is not an e2e result, lacks one of ``worlds`` or names an
    object that world does not have.
    """
    try:
        try:
            result = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"not JSON ({e})") from None
        chooser = result["targets_chosen_from_map_of"]
        out = {}
        for w in worlds:
            if w not in chooser:
                raise ValueError(f"it has no episodes in {w}")
            records = [r for r in result["arms"][chooser[w]]["records"] if r["world"] == w]
            out[w] = [(r["target"], r["seed"]) for r in sorted(records, key=lambda r: r["index"])]
            unknown = {i for i, _ in out[w]} - {o.id for o in load_world(w).objects}
            if unknown:
                raise ValueError(f"{w} has no object {sorted(unknown)}")
    except (OSError, ValueError, TypeError) as e:
        raise SystemExit(f"--targets-from {path}: {e}") from None
    except KeyError as e:
        raise SystemExit(f"--targets-from {path}: not an e2e result (no {e})") from None
    return out


def furniture_under(world: World, obj: TruthObject) -> str | None:
    """The furniture whose support surface the object stands on (None: the floor, or held)."""
    base = [obj.position[0], obj.position[1], obj.position[2] - object_centre_height(obj.label)]
    for sup in world.supports():
        if abs(base[2] - sup.centre[2]) < 0.03 and bool(sup.contains(base[:2])):
            return sup.furniture
    return None


class Reach:
    """Where the robot can act: a spot is reachable when a floor cell within the planner's reach of it
    keeps the planner's clearance and is connected to the robot's start through cells the simulated
    robot can drive (its own occupancy grid)."""

    def __init__(self, world: World) -> None:
        grid = OccupancyGrid(world, RobotSettings().radius_m)
        planner = Geometry()
        self.reach_m = planner.reach_m
        _, components = cv2.connectedComponents(grid.free.astype(np.uint8))
        start = grid.cell(world.robot.pose[:2])
        stand = (components == components[start[1], start[0]]) & (grid.clearance_m >= planner.clearance_m)
        rows, cols = np.nonzero(stand)
        self.x = grid.origin[0] + (cols + 0.5) * grid.resolution_m  # centres of the cells it can stand on
        self.y = grid.origin[1] + (rows + 0.5) * grid.resolution_m

    def reachable(self, xy: Sequence[float] | np.ndarray) -> bool:
        return bool(np.any(np.hypot(self.x - xy[0], self.y - xy[1]) <= self.reach_m))


@functools.cache
def reach_of(world_name: str) -> Reach:
    return Reach(load_world(world_name))


def destination(world: World, truth: GroundTruth, obj: TruthObject, rng: np.random.Generator) -> list[float] | None:
    """A random free spot (base centre, map frame) on a support of other furniture than the object's own.

    The same rule as the simulator's random placement (a support drawn at random, a point on it clear of
    the edge by half the object, 12 cm from other objects), restricted to other furniture so the move is
    a real one, and to spots the robot can reach (:class:`Reach`: a target in the 0.45 m gap between the
    office's kitchenette counter and table is one no planner can fetch). None when no spot is found in 50
    draws."""
    own = furniture_under(world, obj)
    supports = [s for s in world.supports() if s.furniture != own]
    ex, ey, _ = object_extent(obj.label)
    margin = max(ex, ey) / 2
    bases = [(o.position[0], o.position[1], o.position[2] - object_centre_height(o.label)) for o in truth.objects]
    for _ in range(50 if supports else 0):
        sup = supports[int(rng.integers(len(supports)))]
        hu, hv = sup.half[0] - margin, sup.half[1] - margin
        if hu <= 0 or hv <= 0:
            continue
        xy = sup.to_map(rng.uniform([-hu, -hv], [hu, hv]))
        crowded = any(abs(b[2] - sup.centre[2]) < 0.02 and math.hypot(b[0] - xy[0], b[1] - xy[1]) < 0.12 for b in bases)
        if not crowded and reach_of(world.name).reachable(xy):
            return [float(xy[0]), float(xy[1]), float(sup.centre[2])]
    return None


# ------------------------------------------------------------------ one episode


def episode(s: Stack, world: World, target: Candidate, seed: int, timeout_s: float, scale: float) -> dict[str, Any]:
    """Reset, post the instruction, move the target once the first step is active, follow to the end."""
    truth = s.control(op="reset", seed=str(seed))
    obj = next(o for o in truth.objects if o.id == target.id)
    record: dict[str, Any] = {
        "target": target.id,
        "label": target.label,
        "instruction": target.instruction,
        "seed": seed,
        "from": {"furniture": furniture_under(world, obj), "room": obj.room},
    }
    to = destination(world, truth, obj, np.random.default_rng([seed, 7]))
    time.sleep(0.5)  # the reset pose reaches the planner (RobotState at 10 Hz)
    record["mapped"] = mapped(s.objects(), obj)
    t0 = time.monotonic()
    r = s.http.post(f"{s.planner_url}/tasks", json={"instruction": target.instruction})
    if r.status_code != 202:
        detail = r.json().get("detail") if r.headers.get("content-type", "").startswith("application/json") else r.text
        reason = detail.get("reason") if isinstance(detail, dict) else str(detail)
        return record | {"state": f"refused_{r.status_code}", "seconds": time.monotonic() - t0, "plans": 0,
                         "goals": 0, "failed_goals": 0, "error": reason, "explanations": [], "moved": None}  # fmt: skip
    task_id = r.json()["id"]
    moved: dict[str, Any] | None = None
    task: dict[str, Any] = r.json()
    deadline = t0 + timeout_s
    while task["state"] not in ENDED and time.monotonic() < deadline:
        s.check()
        time.sleep(0.2)
        task = s.http.get(f"{s.planner_url}/tasks/{task_id}").json()
        if moved is None and any(st["status"] != "pending" for st in task["steps"]):
            moved = disturb(s, world, target.id, to)
            moved["after_s"] = time.monotonic() - t0
    state = task["state"]
    if state not in ENDED:
        state = "timeout"
        s.http.post(f"{s.planner_url}/tasks/{task_id}/cancel")
        end = time.monotonic() + 15
        while time.monotonic() < end and s.http.get(f"{s.planner_url}/tasks/{task_id}").json()["state"] not in ENDED:
            time.sleep(0.2)
        task = s.http.get(f"{s.planner_url}/tasks/{task_id}").json()
    seconds = time.monotonic() - t0
    # The planner's "succeeded" means the handover went through; the simulator says whether it was the target.
    handed = [o.id for o in s.control(op="truth").objects if o.attributes.get("holder") == "user"]
    if state == "succeeded" and target.id not in handed:
        state = "wrong_object"
    explanations = [
        {"reason": e.get("reason"), "text": e.get("text"), "objects": e.get("objects", [])}
        for e in task["explanations"]
    ]
    if state != "succeeded" and moved is not None:
        record["seen_there"] = seen_there(s.objects(), moved["position"], seconds, scale)
    return record | {
        "state": state,
        "seconds": seconds,
        "task": task_id,
        "planner_state": task["state"],
        "handed_over": handed,
        "plans": task["plans"],
        "goals": sum(1 for st in task["steps"] if st.get("goal") is not None),
        "failed_goals": sum(1 for st in task["steps"] if st["status"] == "failed"),
        "error": task.get("error") or task.get("question"),
        "explanations": explanations,
        "stand_ins": task.get("stand_ins", []),
        "picked_stand_in": any(
            st["skill"] == "PICK" and st["status"] == "succeeded" and st["target"] in task.get("stand_ins", [])
            for st in task["steps"]
        ),
        "steps": [
            f"{st['plan']}.{st['index'] + 1} {st['skill']} {st['target']}: {st['status']}"
            + (f" ({st['reason']})" if st.get("reason") else "")
            for st in task["steps"]
        ],
        "moved": moved,
    }


def seen_there(objects: list[dict[str, Any]], where: list[float], seconds: float, scale: float) -> list[dict[str, Any]]:
    """After a failed episode: the map's objects (not furniture) where the target was put, and whether each
    was first seen during the episode (``new``; the map's clock is the simulator's, ``scale`` times wall
    time). A new object there of another label or colour is the target seen as something else."""
    now = max((o["last_seen_ns"] for o in objects), default=0)
    out = []
    for o in objects:
        if o["label"] not in OBJECT_CLASSES or o.get("state") == "held":
            continue
        if math.dist(o["position"][:2], where[:2]) > SEEN_THERE_M or abs(o["position"][2] - where[2]) > SEEN_THERE_DZ_M:
            continue
        new = (now - o["first_seen_ns"]) / 1e9 <= (seconds + 1.0) * scale
        out.append({"id": o["id"], "label": o["label"], "colour": o.get("attributes", {}).get("colour"),
                    "state": o.get("state"), "new": new})  # fmt: skip
    return out


def disturb(s: Stack, world: World, oid: str, to: list[float] | None) -> dict[str, Any]:
    """Move ``oid`` to ``to`` in one step (op=move; the simulator's own random support when None)."""
    xyz = {"x": f"{to[0]:.4f}", "y": f"{to[1]:.4f}", "z": f"{to[2]:.4f}"} if to is not None else {}
    truth = s.control(op="move", id=oid, **xyz)
    obj = next(o for o in truth.objects if o.id == oid)
    return {"furniture": furniture_under(world, obj), "room": obj.room, "position": [round(v, 3) for v in obj.position]}


# ------------------------------------------------------------------ summary, plot


def summarise(records: list[dict[str, Any]], common: set[tuple[str, int]]) -> dict[str, Any]:
    n = len(records)
    won = [r for r in records if r["state"] == "succeeded"]
    times = [r["seconds"] for r in won]
    both = [r for r in records if (r["world"], r["index"]) in common]
    picked = [r for r in records if "picked_stand_in" in r]  # (refused episodes have no steps)
    states: dict[str, int] = {}
    for r in records:
        states[r["state"]] = states.get(r["state"], 0) + 1
    return {
        "episodes": n,
        "succeeded": len(won),
        "success_rate": len(won) / n if n else 0.0,
        "common_episodes": len(both),
        "common_success_rate": (sum(r["state"] == "succeeded" for r in both) / len(both)) if both else None,
        "mapped_rate": sum(bool(r.get("mapped")) for r in records) / n if n else 0.0,
        "time_to_success_s": {
            "mean": statistics.fmean(times) if times else None,
            "median": statistics.median(times) if times else None,
            "max": max(times) if times else None,
        },
        "seconds_per_episode": statistics.fmean(r["seconds"] for r in records) if records else None,
        "plans_mean": statistics.fmean(r["plans"] for r in records) if records else None,
        "goals_mean": statistics.fmean(r["goals"] for r in records) if records else None,
        "states": states,
        "failure_reasons": failure_reasons(records),
        "failed_with_new_object_at_target": seen_as(records),
        # sightings tried as the target after a failed search (services/planner/executor.py, stand_ins)
        "stand_ins": {
            "episodes_tried": sum(bool(r.get("stand_ins")) for r in records),
            "tried": sum(len(r.get("stand_ins", [])) for r in records),
            "succeeded_with_one": sum(r["state"] == "succeeded" and r["picked_stand_in"] for r in picked),
            "wrong_object_with_one": sum(r["state"] == "wrong_object" and r["picked_stand_in"] for r in picked),
        },
        "per_world": {
            w: sum(r["state"] == "succeeded" for r in records if r["world"] == w)
            / max(1, sum(r["world"] == w for r in records))
            for w in sorted({r["world"] for r in records})
        },
    }


def seen_as(records: list[dict[str, Any]]) -> dict[str, int]:
    """Failed episodes with a target that was moved, by what the map first saw during the episode where the
    target was put (``seen_there``): the target's label (in another colour), only other labels, or nothing;
    and ``named_by_planner``: those whose failure explanation named one of the new objects there (the planner's
    "under another name" sightings, services/planner/executor.py)."""
    out = {"same_label": 0, "other_label": 0, "nothing_new": 0, "named_by_planner": 0}
    for r in records:
        if "seen_there" not in r:
            continue
        new = [o for o in r["seen_there"] if o["new"]]
        named = set(r["explanations"][-1].get("objects", [])) if r["explanations"] else set()
        out["named_by_planner"] += any(o["id"] in named for o in new)
        label = r["label"]
        if any(o["label"] == label for o in new):
            out["same_label"] += 1
        elif new:
            out["other_label"] += 1
        else:
            out["nothing_new"] += 1
    return out


def failure_reasons(records: list[dict[str, Any]]) -> dict[str, int]:
    """Failed episodes by why: the task's error with names cut off, else its last explanation's reason."""
    out: dict[str, int] = {}
    for r in records:
        if r["state"] == "succeeded":
            continue
        error = r.get("error") or ""
        if error.startswith("no object matching"):
            why = "not in the map: " + ("refused" if r["state"].startswith("refused") else "after a replan")
        elif "approach pose" in error or "free pose" in error:
            why = "no approach pose"
        elif error.startswith("gave up after"):
            why = "gave up: " + (r["explanations"][-1]["reason"] if r["explanations"] else "?")
        else:
            why = r["state"] + (": " + r["explanations"][-1]["reason"] if r["explanations"] else "")
        out[why] = out.get(why, 0) + 1
    return out


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = list(result["arms"])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.2))
    # outcome shares stacked per arm, success at the bottom: the bar's lowest segment is the success rate
    outcomes = ["succeeded", "failed", "refused_422", "timeout", "wrong_object", "needs_clarification"]
    seen = {st for a in arms for st in result["arms"][a]["states"]}
    outcomes = [o for o in outcomes if o in seen or o == "succeeded"] + sorted(seen - set(outcomes) - {"succeeded"})
    colours = {"succeeded": "C2", "failed": "C3", "refused_422": "C7", "timeout": "C1", "wrong_object": "C4",
               "needs_clarification": "C9"}  # fmt: skip
    bottom = np.zeros(len(arms))
    for o in outcomes:
        share = np.array([result["arms"][a]["states"].get(o, 0) / max(1, result["arms"][a]["episodes"]) for a in arms])
        alpha = 1.0 if o == "succeeded" else 0.35
        ax.bar(
            range(len(arms)), share, bottom=bottom, color=colours.get(o, "C5"), alpha=alpha, label=o.replace("_", " ")
        )
        bottom += share
    for i, a in enumerate(arms):
        x = result["arms"][a]
        ax.text(i, x["success_rate"] / 2 if x["success_rate"] > 0.08 else 0.02, f"{x['success_rate']:.0%}\n"
                f"{x['succeeded']}/{x['episodes']}", ha="center", va="center" if x["success_rate"] > 0.08 else "bottom",
                fontsize=9)  # fmt: skip
    ax.axhline(0.9, color="black", linestyle="--", linewidth=1, label="target 90 %")
    ax.set_xticks(range(len(arms)), [a.replace("_", "\n") for a in arms])
    ax.set_ylim(0, 1.0)
    ax.set_ylabel("share of episodes (green: task success rate)")
    ax.set_title(f"{result['episodes']} episodes per arm, target moved at the first step", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    data = [[r["seconds"] for r in result["arms"][a]["records"] if r["state"] == "succeeded"] for a in arms]
    bx.boxplot([d if d else [math.nan] for d in data], showfliers=False)
    for i, d in enumerate(data, 1):
        jitter = np.random.default_rng(i).uniform(-0.12, 0.12, len(d))
        bx.scatter(np.full(len(d), i) + jitter, d, s=14, alpha=0.7, color="C2")
        if not d:
            bx.text(i, 0.5, "no success", ha="center", fontsize=8, transform=bx.get_xaxis_transform())
    bx.set_ylim(bottom=0, top=max([v for d in data for v in d], default=10.0) * 1.15)
    bx.set_xticks(range(1, len(arms) + 1), [a.replace("_", "\n") for a in arms])
    bx.set_ylabel("wall seconds to success")
    bx.set_title(f"time to success (sim at {result['settings']['time_scale']:g}x real time)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ main


def split(n: int, worlds: list[str]) -> dict[str, int]:
    """``n`` episodes over the worlds as evenly as possible, the first worlds taking the remainder."""
    return {w: n // len(worlds) + (i < n % len(worlds)) for i, w in enumerate(worlds)}


@dataclass(frozen=True)
class Job:
    """One stack: an arm in a world, with its own robot id (a fresh key space: nothing lingers)."""

    arm: str
    world: str
    world_index: int
    robot: str
    chooses_targets: bool  # the world's first arm surveys, then picks the targets every arm gets


class Targets:
    """Each world's episodes (target, seed), chosen by its first arm's job and awaited by the others."""

    def __init__(self, worlds: list[str]) -> None:
        self._ready = {w: threading.Event() for w in worlds}
        self._targets: dict[str, list[tuple[Candidate, int]] | None] = {}

    def put(self, world: str, targets: list[tuple[Candidate, int]] | None) -> None:
        self._targets[world] = targets
        self._ready[world].set()

    def ready(self, world: str) -> bool:
        return self._ready[world].is_set()

    def get(self, world: str) -> list[tuple[Candidate, int]]:
        while not self._ready[world].wait(0.2):
            if STOP.is_set():
                raise Interrupted
        targets = self._targets[world]
        if targets is None:
            raise StackError(f"{world}: the arm that chooses the targets failed")
        return targets


def run_job(job: Job, endpoint: str, log_dir: Path, args: argparse.Namespace, per_world: dict[str, int],
            targets: Targets, replay: dict[str, list[tuple[str, int]]] | None,
            ) -> tuple[dict[str, Any], list[dict[str, Any]]]:  # fmt: skip
    """Start the stack, survey, (choose the targets, or take ``replay``'s,) run the episodes: (survey, records)."""
    world = load_world(job.world)
    t0 = time.monotonic()
    try:
        with stack(job.arm, job.world, endpoint, log_dir / f"{job.arm}-{job.world}", args, job.robot) as s:
            started = time.monotonic() - t0
            n_objects = survey(s, world, args.dwell)
            truth = s.control(op="truth")
            objects = s.objects()
            nameable = candidates(world, truth)
            if job.chooses_targets and replay is not None:
                named = {c.id: c for c in nameable}
                if missing := [i for i, _ in replay[job.world] if i not in named]:
                    raise StackError(f"{job.world}: no instruction names {missing} (from --targets-from) alone")
                targets.put(job.world, [(named[i], seed) for i, seed in replay[job.world]])
            elif job.chooses_targets:
                chosen = choose_targets(world, truth, objects, per_world[job.world], args.seed * 100 + job.world_index)
                seed0 = args.seed * 1000 + job.world_index * 100
                targets.put(job.world, [(c, seed0 + k) for k, c in enumerate(chosen)])
            by_id = {o.id: o for o in truth.objects}
            held = sum(mapped(objects, by_id[c.id]) for c in nameable)
            info = {"arm": job.arm, "world": job.world, "start_s": round(started, 1),
                    "survey_s": round(time.monotonic() - t0 - started, 1), "objects_mapped": n_objects,
                    "candidates": len(nameable), "candidates_mapped": held}  # fmt: skip
            say(f"{job.arm} in {job.world}: stack up in {started:.0f} s, survey {info['survey_s']:.0f} s, "
                f"{n_objects} objects mapped ({held}/{info['candidates']} nameable targets)")  # fmt: skip
            records: list[dict[str, Any]] = []
            for k, (target, seed) in enumerate(targets.get(job.world)):
                try:
                    rec = episode(s, world, target, seed, args.episode_timeout, args.time_scale)
                except (StackError, BusError, httpx.HTTPError) as e:
                    rec = {"target": target.id, "instruction": target.instruction, "seed": seed, "state": "error",
                           "seconds": 0.0, "plans": 0, "goals": 0, "failed_goals": 0, "error": str(e)[-2000:],
                           "explanations": [], "moved": None, "mapped": False}  # fmt: skip
                rec = {"arm": job.arm, "world": job.world, "index": k, **rec}
                records.append(rec)
                why = ""
                if rec["state"] != "succeeded":
                    last = rec["explanations"][-1]["reason"] if rec["explanations"] else ""
                    why = f"  [{(rec.get('error') or last or '')[:110]}]"
                say(f"  {job.arm:<16} {job.world:<10} {target.id:<22} {rec['state']:<20} "
                    f"{rec['seconds']:6.1f} s  plans {rec['plans']}{why}")  # fmt: skip
                if rec["state"] == "error":
                    say(f"    {rec['error']}")
                    break
            return info, records
    finally:
        if job.chooses_targets and not targets.ready(job.world):
            targets.put(job.world, None)  # the others must not wait for a stack that failed


def run(args: argparse.Namespace, log_dir: Path) -> dict[str, Any]:
    arms = args.arms
    replay = replayed_episodes(args.targets_from, args.worlds) if args.targets_from else None
    per_world = {w: len(replay[w]) for w in args.worlds} if replay else split(args.episodes, args.worlds)
    worlds = [w for w in args.worlds if per_world[w] > 0]
    # the first arm of every world first: its survey chooses the targets the other arms wait for
    jobs = [Job(arm, w, args.worlds.index(w), f"e2e{n}", arm == arms[0])
            for n, (arm, w) in enumerate(((a, w) for a in arms for w in worlds), 1)]  # fmt: skip
    targets = Targets(worlds)
    model_before = sha256(args.model)
    t_start = time.monotonic()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    done: dict[Job, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    with Supervisor(log_dir) as outer:
        router = outer.start("router", ["router", "--listen", endpoint])
        if not wait_for_port(port, 30):
            raise StackError(f"the router did not start:\n{router.tail()}")
        pool = ThreadPoolExecutor(max_workers=args.jobs, thread_name_prefix="e2e-stack")
        try:
            futures = {pool.submit(run_job, job, endpoint, log_dir, args, per_world, targets, replay): job
                       for job in jobs}  # fmt: skip
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for f in finished:
                    done[futures[f]] = f.result()  # a StackError ends the run
        finally:
            STOP.set()  # on an error or Ctrl-C: every running job stops at its next check
            pool.shutdown(wait=True, cancel_futures=True)
    surveys = [done[j][0] for j in jobs if j in done]
    records: dict[str, list[dict[str, Any]]] = {a: [] for a in arms}
    for j in jobs:
        if j in done:
            records[j.arm] += done[j][1]
    targets_by = dict.fromkeys(worlds, arms[0])
    wall = time.monotonic() - t_start
    n_eps = {a: len(r) for a, r in records.items()}
    # episodes whose target every arm's map held when the task was posted
    keys = {(r["world"], r["index"]) for rs in records.values() for r in rs}
    common = {k for k in keys if all(any((r["world"], r["index"]) == k and r.get("mapped") for r in rs)
                                     for rs in records.values())}  # fmt: skip
    return {
        "episodes": sum(per_world[w] for w in worlds),
        "episodes_per_world": per_world,
        "wall_s": wall,
        "seconds_per_episode": wall / max(1, sum(n_eps.values())),
        "arms": {a: summarise(records[a], common) | {"records": records[a]} for a in arms},
        "surveys": surveys,
        "targets_chosen_from_map_of": targets_by,
        "settings": {
            "worlds": worlds,
            "arms": {a: ARMS[a] for a in arms},
            "time_scale": args.time_scale,
            "sim_env": SIM_ENV,
            "dwell_s": args.dwell,
            "episode_timeout_s": args.episode_timeout,
            "seed": None if args.targets_from else args.seed,  # a replay takes its seeds from the file
            "targets_from": str(args.targets_from) if args.targets_from else None,
            "model": str(args.model.relative_to(ROOT) if args.model.is_relative_to(ROOT) else args.model),
            "model_sha256_16": model_before,
            "model_changed_during_run": sha256(args.model) != model_before,
            "logs": str(log_dir),
        },
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--episodes", type=int, default=30, help="episodes in all, split over the worlds; each runs under every arm"
    )
    ap.add_argument("--arms", nargs="+", choices=list(ARMS), default=list(ARMS))
    ap.add_argument("--model", type=Path, default=MODEL, help="perception's ONNX model (default: the shipped one)")
    ap.add_argument("--worlds", nargs="+", choices=list(WORLDS), default=list(WORLDS))
    ap.add_argument("--time-scale", type=float, default=10.0, help="simulated seconds per wall second")
    ap.add_argument("--dwell", type=float, default=1.0, help="wall seconds at each survey viewpoint")
    ap.add_argument("--episode-timeout", type=float, default=60.0, help="wall seconds before a task is cancelled")
    ap.add_argument("--start-timeout", type=float, default=90.0, help="wall seconds for the services to come up")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--targets-from", type=Path, metavar="E2E_JSON",
                    help="replay an earlier result's episodes (targets and seeds, per world) instead of choosing "
                         "targets from this run's map, to compare two models on the same tasks; --episodes and "
                         "--seed are then ignored")  # fmt: skip
    ap.add_argument("--jobs", type=int, choices=range(1, 9), default=2, metavar="1-8",
                    help="stacks run at once (each uses about one core)")  # fmt: skip
    ap.add_argument("--logs", type=Path, help="folder for the services' logs and databases (default: temporary)")
    ap.add_argument("--out", type=Path, default=RESULTS / "e2e.json")
    args = ap.parse_args()
    args.model = args.model.resolve()  # the services run in their own working directory
    if not args.model.is_file():
        ap.error(f"--model {args.model}: no such file")
    log_dir = args.logs or Path(tempfile.mkdtemp(prefix="timesight-e2e-"))
    episodes = f"the episodes of {args.targets_from}" if args.targets_from else f"{args.episodes} episodes"
    say(f"e2e benchmark: {episodes} x {len(args.arms)} arms over {', '.join(args.worlds)}; logs in {log_dir}")

    def terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminate)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even when started with SIGINT ignored (nohup, &)
    try:
        result = run(args, log_dir)
    except (KeyboardInterrupt, Interrupted):
        say(f"interrupted; every service stopped; logs in {log_dir}")
        return 130
    except StackError as e:
        say(f"a service failed: {e}\nlogs in {log_dir}")
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    plot(result, args.out.with_suffix(".png"))
    say(f"\n{'arm':<16} {'success':>9} {'common':>8} {'mapped':>7} {'t_succ mean':>11} {'median':>7} "
        f"{'plans':>6} {'goals':>6}  states")  # fmt: skip
    for arm, x in result["arms"].items():
        t = x["time_to_success_s"]
        fmt = lambda v: f"{v:.1f}" if v is not None else "-"  # noqa: E731
        common = "-" if x["common_success_rate"] is None else f"{x['common_success_rate']:.0%}"
        say(f"{arm:<16} {x['succeeded']:>3}/{x['episodes']:<3} {x['success_rate']:>4.0%} {common:>5} "
            f"{x['mapped_rate']:>7.0%} {fmt(t['mean']):>11} {fmt(t['median']):>7} {x['plans_mean']:>6.2f} "
            f"{x['goals_mean']:>6.1f}  {x['states']}")  # fmt: skip
    for arm, x in result["arms"].items():
        say(f"  {arm} failures: {x['failure_reasons']}")
        say(f"  {arm} failed, where the target was put the map first saw: {x['failed_with_new_object_at_target']}")
    say(f"wall {result['wall_s'] / 60:.1f} min ({result['seconds_per_episode']:.1f} s per arm-episode); "
        f"wrote {args.out} and {args.out.with_suffix('.png')}; logs in {log_dir}")  # fmt: skip
    if result["settings"]["model_changed_during_run"]:
        say("WARNING: the shipped model changed during the run (the training job shipped a new one)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
