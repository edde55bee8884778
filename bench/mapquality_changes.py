"""The scripted changes of a map-quality run: what to hide, move and remove, doing it, and what the map made of it."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from bench.mapquality_run import MAX_RANGE_M, FrameRecord, Run, in_view
from bench.mapquality_score import MATCH_M
from services.demo import Viewpoint
from services.robotsim.navigation import OccupancyGrid
from services.robotsim.robot import RobotPose, T_map_camera, head_angles_to
from services.robotsim.settings import CameraSettings
from services.robotsim.shapes import object_centre_height
from services.robotsim.truth_detections import TruthCamera
from shared.geometry import invert, transform_points
from shared.messages import GroundTruth, MapEvent, MapObject, TruthObject
from shared.world import World


def support_of(world: World, position: list[float] | tuple[float, float, float], centre_z: float) -> str | None:
    """The furniture an object stands on (its base ``centre_z`` below its centre), or None on the floor."""
    base_z = position[2] - centre_z
    for s in world.supports():
        if abs(s.centre[2] - base_z) < 0.03 and bool(s.contains(np.asarray(position[:2]))):
            return s.furniture
    return None


def free_spot(
    world: World, furniture: str, label: str, truth: GroundTruth, rng: np.random.Generator, margin_m: float = 0.1
) -> tuple[float, float, float] | None:
    """A random point on the top of ``furniture`` (map x, y, surface z) at least 0.15 m from every object and
    farther than MATCH_M from any other ``label``: the map cannot take one of those for the moved object."""
    tops = [s for s in world.supports() if s.furniture == furniture]
    if not tops:
        return None
    top = max(tops, key=lambda s: s.centre[2])
    hu, hv = top.half[0] - margin_m, top.half[1] - margin_m
    if hu <= 0 or hv <= 0:
        return None
    for _ in range(30):
        xy = top.to_map(rng.uniform([-hu, -hv], [hu, hv]))
        gaps = [(o.label, math.dist(o.position[:2], xy)) for o in truth.objects]
        if all(d >= 0.15 and (lb != label or d > MATCH_M) for lb, d in gaps):
            return float(xy[0]), float(xy[1]), float(top.centre[2])
    return None


def behind_person(world: World, grid: OccupancyGrid, target: tuple[float, float, float]) -> Viewpoint | None:
    """A free spot from which the user stands between the camera and ``target`` (0.6-2.0 m past the user,
    nearest 1 m first), within perception's range of it."""
    ux, uy = world.user.position
    dx, dy = ux - target[0], uy - target[1]
    d = math.hypot(dx, dy)
    if not 0.4 <= d <= 3.0:
        return None
    for beyond in (1.0, 1.3, 0.8, 1.6, 0.6, 2.0):
        x, y = ux + dx / d * beyond, uy + dy / d * beyond
        if grid.is_free((x, y)) and d + beyond <= MAX_RANGE_M - 0.3:
            return Viewpoint("user", x, y, math.atan2(-dy, -dx), target)
    return None


# ------------------------------------------------------------------ reading the record


def map_after(events: list[MapEvent], stamp_ns: int) -> dict[str, MapObject]:
    """The map's objects as the events up to sensor time ``stamp_ns`` left them (revision order)."""
    state: dict[str, MapObject] = {}
    for ev in sorted(events, key=lambda e: e.revision):
        if ev.stamp_ns > stamp_ns or not isinstance(ev.payload, MapObject):
            continue
        if ev.kind == "object_removed":
            state.pop(ev.payload.id, None)
        else:
            state[ev.payload.id] = ev.payload
    return state


def first_event(events: list[MapEvent], since_ns: int, test: Callable[[MapEvent, MapObject], bool]) -> MapEvent | None:
    """The first object event (revision order) at or after ``since_ns`` that passes ``test``."""
    for ev in sorted(events, key=lambda e: e.revision):
        if ev.stamp_ns >= since_ns and isinstance(ev.payload, MapObject) and test(ev, ev.payload):
            return ev
    return None


def gone(ev: MapEvent, o: MapObject) -> bool:
    """The event takes the object off the map or marks it missing."""
    return ev.kind == "object_removed" or o.state == "missing"


def dropped(map_id: str) -> Callable[[MapEvent, MapObject], bool]:
    """An event that takes object ``map_id`` off the map or marks it missing."""
    return lambda ev, m: m.id == map_id and gone(ev, m)


def present_near(label: str, p: list[float], but: set[str]) -> Callable[[MapEvent, MapObject], bool]:
    """An event that leaves an object of ``label`` on the map within MATCH_M of ``p`` (not one of ``but``)."""
    return lambda ev, m: (
        m.label == label and m.id not in but and not gone(ev, m) and math.dist(m.position, p) <= MATCH_M
    )


def left(map_id: str, p: list[float]) -> Callable[[MapEvent, MapObject], bool]:
    """An event that drops object ``map_id``, marks it missing or puts it farther than MATCH_M from ``p``."""
    return lambda ev, m: m.id == map_id and (gone(ev, m) or math.dist(m.position, p) > MATCH_M)


# ------------------------------------------------------------------ scripted changes


@dataclass(frozen=True)
class Plan:
    """Which objects the scripted changes touch (truth ids) and where the moved ones go."""

    moves: list[tuple[str, str, tuple[float, float, float]]]  # id, new furniture, new base
    removals: list[str]
    hidden: tuple[str, Viewpoint] | None


def plan_changes(
    world: World, grid: OccupancyGrid, settings: CameraSettings, views: list[Viewpoint], truth: GroundTruth,
    n_moves: int, n_removals: int, rng: np.random.Generator,
) -> Plan:  # fmt: skip
    """From the truth alone, so both perception modes get the same plan. Of the objects the viewpoint of
    their own furniture shows (so the robot can see their place empty): the one nearest the user that a
    spot behind the user hides, then ``n_moves`` to move to free spots on other surveyed furniture that
    its viewpoint shows, and ``n_removals`` to remove."""
    camera = TruthCamera(world, settings.info())
    by_furniture = {v.furniture: v for v in views}

    def shows(v: Viewpoint, oid: str, t: GroundTruth = truth) -> bool:
        camera.set_truth(t)
        return any(s.id == oid for s in camera.view(camera_pose(v, settings.height_m)).seen)

    def person_hides(v: Viewpoint, o: TruthObject) -> bool:
        """The user covers the object's centre pixel and the object is not seen."""
        camera.set_truth(truth)
        T = camera_pose(v, settings.height_m)
        view = camera.view(T)
        p = transform_points(invert(T), np.asarray([o.position], dtype=np.float64))[0]
        c = camera.camera
        u, w = round(c.fx * p[0] / p[2] + c.cx), round(c.fy * p[1] / p[2] + c.cy)
        if p[2] <= 0 or not (0 <= u < c.width and 0 <= w < c.height):
            return False
        seg = camera.scene.segments.get(int(view.instance[w, u]))
        return seg is not None and seg.label is None and not any(s.id == o.id for s in view.seen)

    cands = [o for o in truth.objects if home_of(world, o) in by_furniture]
    cands = [o for o in cands if shows(by_furniture[home_of(world, o) or ""], o.id)]
    ux, uy = world.user.position
    hidden = None
    for o in sorted(cands, key=lambda o: math.hypot(o.position[0] - ux, o.position[1] - uy)):
        spot = behind_person(world, grid, (o.position[0], o.position[1], o.position[2]))
        if spot is not None and person_hides(spot, o):
            hidden = (o.id, spot)
            break
    rest = [o for o in cands if hidden is None or o.id != hidden[0]]
    order = [rest[i] for i in rng.permutation(len(rest))]
    moves = []
    for o in order[:n_moves]:
        others = [f for f in sorted(by_furniture) if f != home_of(world, o)]
        for k in rng.permutation(len(others)):
            base = free_spot(world, others[k], o.label, truth, rng)
            if base is not None and shows(by_furniture[others[k]], o.id, moved_to(truth, o.id, base)):
                moves.append((o.id, others[k], base))
                break
    removals = [o.id for o in order[n_moves : n_moves + n_removals]]
    return Plan(moves, removals, hidden)


def camera_pose(v: Viewpoint, height_m: float) -> NDArray[np.float64]:
    """T_map_camera of the robot standing at ``v`` and looking at its point, as the simulator turns it."""
    yaw, tilt = head_angles_to(RobotPose(v.x, v.y, v.yaw), v.look, height_m)
    return T_map_camera(RobotPose(v.x, v.y, yaw).with_head(pan=0.0, tilt=tilt), height_m)


def moved_to(truth: GroundTruth, oid: str, base: tuple[float, float, float]) -> GroundTruth:
    """The truth with object ``oid`` standing at ``base``."""
    objects = [
        o
        if o.id != oid
        else msgspec.structs.replace(o, position=[base[0], base[1], base[2] + object_centre_height(o.label)])
        for o in truth.objects
    ]
    return msgspec.structs.replace(truth, objects=objects)


def home_of(world: World, o: TruthObject) -> str | None:
    """The furniture a true object stands on."""
    return support_of(world, o.position, object_centre_height(o.label))


def do_changes(
    run: Run, views: list[Viewpoint], plan: Plan, matched: dict[str, str], dwell_s: float,
    progress: Callable[[str], None],
) -> dict[str, Any]:  # fmt: skip
    """Carry out ``plan`` (hide, move, remove), the robot looking as a person would expect; the figures.

    ``matched``: truth id -> map id after the survey. A removed or hidden object the survey did not map
    is reported (``map_id`` None) but not scored; a moved one is scored on its new place alone.
    """
    record = run.observer.record
    by_furniture = {v.furniture: v for v in views}
    start_ns = run.sim_now_ns()
    before = {o.id: o for o in run.control(op="truth").objects}
    out: dict[str, Any] = {"hidden": None, "moves": [], "removals": []}
    touched: set[str] = set()
    hidden: dict[str, Any] | None = None

    if plan.hidden is not None:
        oid, spot = plan.hidden
        o = before[oid]
        t0 = run.sim_now_ns()
        run.look(spot, 2 * dwell_s)
        t1 = run.settle()
        run.look(by_furniture[home_of(run.world, o) or ""], dwell_s)
        frames = [f for f in record.frames_since(t0) if f.stamp_ns <= t1]
        occluded = sum(not any(s.id == oid for s in f.seen) and in_view(_unoccluded(f), o.position) for f in frames)
        hidden = {"id": oid, "label": o.label, "map_id": matched.get(oid), "since_ns": t0,
                  "frames_behind_person": len(frames), "frames_occluded": occluded}  # fmt: skip
        progress(f"hid the {o.label} behind the user: {occluded}/{len(frames)} frames occluded")

    for oid, furniture, base in plan.moves:
        o = before[oid]
        touched.add(oid)
        t0 = run.sim_now_ns()
        moved = run.control(op="move", id=oid, x=f"{base[0]:.3f}", y=f"{base[1]:.3f}", z=f"{base[2]:.3f}")
        new = next(x for x in moved.objects if x.id == oid).position
        run.look(by_furniture[home_of(run.world, o) or ""], dwell_s)
        run.look(by_furniture[furniture], 2 * dwell_s)
        run.settle()
        with record.lock:
            earlier = map_after(record.events, t0)
        there_already = {m.id for m in earlier.values() if m.label == o.label and math.dist(m.position, new) <= MATCH_M}
        there = first_event(record.events, t0, present_near(o.label, new, there_already))
        shown = [f.stamp_ns for f in record.frames_since(t0) if any(s.id == oid for s in f.seen)]
        obs = None if there is None else sum(s <= there.stamp_ns for s in shown)
        kept = there is not None and there.payload.id == matched.get(oid)  # type: ignore[union-attr]
        out["moves"].append({"id": oid, "label": o.label, "to": furniture, "from_position": o.position,
                             "to_position": new, "map_id": matched.get(oid), "mapped": there is not None,
                             "observations": obs, "frames_showing_it": len(shown), "kept_id": kept})  # fmt: skip
        if there is None:
            progress(f"moved the {o.label} to the {furniture}: NOT mapped there ({len(shown)} frames showed it)")
        else:
            progress(f"moved the {o.label} to the {furniture}: mapped after {obs} of {len(shown)} observations, "
                     f"{'same' if kept else 'NEW'} id")  # fmt: skip

    for oid in plan.removals:
        o = before[oid]
        touched.add(oid)
        t0 = run.sim_now_ns()
        run.control(op="remove", id=oid)
        run.look(by_furniture[home_of(run.world, o) or ""], 2 * dwell_s)
        run.settle()
        mid = matched.get(oid)
        cleared = None if mid is None else first_event(record.events, t0, left(mid, o.position))
        views_of_place = [f.stamp_ns for f in record.frames_since(t0) if in_view(f, o.position)]
        views_n = None if cleared is None else sum(s <= cleared.stamp_ns for s in views_of_place)
        out["removals"].append({"id": oid, "label": o.label, "map_id": mid, "detected": cleared is not None,
                                "views_of_place": len(views_of_place), "views_until_detected": views_n})  # fmt: skip
        if mid is None:
            progress(f"removed the {o.label}: not in the survey's map, not scored")
        elif cleared is None:
            progress(f"removed the {o.label}: NOT detected ({len(views_of_place)} views of its place)")
        else:
            progress(f"removed the {o.label}: detected after {views_n} of {len(views_of_place)} views of its place")

    # a false removal: a survey-matched thing nobody touched that the map dropped or marked missing
    false_removed = []
    for tid, mid in matched.items():
        if tid in touched:
            continue
        ev = first_event(record.events, start_ns, dropped(mid))
        if ev is not None:
            false_removed.append({"id": tid, "map_id": mid, "event": ev.kind})
    out["false_removed"] = false_removed
    if hidden is not None:  # kept: the map never dropped it nor marked it missing, to the end of the run
        mid = hidden["map_id"]
        lost = (
            None
            if mid is None
            else first_event(record.events, hidden.pop("since_ns"), lambda ev, m: m.id == mid and gone(ev, m))
        )
        out["hidden"] = {**hidden, "kept": None if mid is None else lost is None}
        if mid is not None:
            progress(f"the {hidden['label']} hidden behind the user was {'kept' if lost is None else 'LOST'}")
    return out


def _unoccluded(f: FrameRecord) -> FrameRecord:
    """The frame with no surface at all: ``in_view`` then asks only whether a point is in the frustum."""
    return replace(f, depth_coarse_m=np.full_like(f.depth_coarse_m, np.nan))
