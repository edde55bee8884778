"""The e2e benchmark's episodes: targets sampled from the world's ground truth, the disturbance, the outcome."""

from __future__ import annotations

import functools
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bench.e2e_stack import Stack
from services.planner.skill_planner import Geometry
from services.robotsim.navigation import OccupancyGrid
from services.robotsim.settings import RobotSettings
from services.robotsim.shapes import object_centre_height, object_extent
from shared.messages import GroundTruth, TruthObject
from shared.vocabulary import OBJECT_CLASSES
from shared.world import World, load_world

ENDED = ("succeeded", "failed", "cancelled", "needs_clarification")
MATCH_M = 0.5  # a mapped object this close to a truth object of its label, colour and room is that object
SEEN_THERE_M = 0.35  # after a failure, map objects this close to where the target was put are recorded ...
SEEN_THERE_DZ_M = 0.4  # ... and within this height of it


@dataclass(frozen=True)
class Candidate:
    """A target: the object's id and the instruction that names it alone."""

    id: str
    label: str
    colour: str
    room: str
    instruction: str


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


def sample_targets(world: World, truth: GroundTruth, n: int, seed: int) -> list[tuple[Candidate, int]]:
    """``n`` episodes (target, episode seed) drawn from the ground truth, whether the map holds the object
    or not: the nameable candidates in a seeded order, repeated when there are fewer than ``n``. The same
    ``seed`` gives every arm the same episodes."""
    cands = candidates(world, truth)
    if not cands:
        return []
    order = [cands[i] for i in np.random.default_rng(seed).permutation(len(cands))]
    return [(order[k % len(order)], seed * 100 + k) for k in range(n)]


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
        if not result["arms"]:
            raise ValueError("it has no arms")
        first = next(iter(result["arms"].values()))  # every arm ran the same episodes
        out = {}
        for w in worlds:
            records = [r for r in first["records"] if r["world"] == w]
            if not records:
                raise ValueError(f"it has no episodes in {w}")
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
        "from": {"furniture": furniture_under(world, obj), "room": obj.room,
                 "position": [round(v, 3) for v in obj.position]},
    }  # fmt: skip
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
        {"reason": e.get("reason"), "text": e.get("text"), "objects": e.get("objects", []), "hint": e.get("hint")}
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
        "error": task.get("error"),
        "question": task.get("question"),
        "explanations": explanations,
        "acted_on": acted_on(task, s.objects()),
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


def acted_on(task: dict[str, Any], objects: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The map objects the task's PICK steps were sent to, in order, with how each ended and where the map
    has the object now (None: gone from the map); what a failure's cause is read from."""
    where = {o["id"]: o["position"] for o in objects}
    out = []
    for st in task["steps"]:
        if st["skill"] == "PICK" and st["status"] in ("succeeded", "failed"):
            aim = (st.get("goal") or {}).get("target") or {}
            out.append({"id": st["target"], "status": st["status"], "reason": st.get("reason") or "",
                        "goal_xy": [aim.get("x"), aim.get("y")] if aim else None,
                        "now": where.get(st["target"])})  # fmt: skip
    return out
