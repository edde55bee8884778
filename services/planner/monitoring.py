"""Monitoring: whether what the map reports invalidates the step the robot is running (pure)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from services.planner.explainer import Failure
from services.planner.mapview import MapView
from services.planner.skills import Step
from shared.messages import MapEvent, MapObject

WATCHED_SKILLS = frozenset({"GOTO", "LOOK_AT", "PICK"})


@dataclass
class Watch:
    """The object the running step acts on, the belief its goal was computed from, and the alert that
    ends the step early (set from a Zenoh thread, read by the worker; both under the inbox's lock)."""

    object_id: str
    position: list[float]  # map frame, metres
    skill: str
    tolerance_m: float  # a move farther than this invalidates the goal
    alert: Failure | None = None


def alert_for(watch: Watch, event: MapEvent, held_label: str | None) -> Failure | None:
    """The failure ``event`` means for the watched step, or None. ``held_label``: what the robot's
    latest state says the gripper holds."""
    if not isinstance(event.payload, MapObject) or event.payload.id != watch.object_id:
        return None
    obj = event.payload
    if watch.skill == "PICK" and held_label == obj.label:
        return None  # our own grasp lifting it, before the map marks it held
    if event.kind == "object_removed" and watch.skill == "PICK":
        return None  # at the object, the grasp itself is the better evidence: the robot answers no_object_at_target
    if event.kind == "object_removed":
        return Failure("target_vanished", f"{obj.label} {obj.id} left the map", None, None, event.stamp_ns)
    if event.kind in ("object_moved", "object_updated") and obj.state != "held":
        shift = displacement(obj, watch.position)
        if shift > watch.tolerance_m:
            return Failure("target_moved", f"{obj.label} {obj.id} moved {shift:.2f} m", None, None, event.stamp_ns)
    return None


def moved_since_approach(
    step: Step, view: MapView, approached: Sequence[float] | None, tolerance_m: float, now_ns: int
) -> Failure | None:
    """A PICK or LOOK_AT whose object moved (or left the map) after the robot drove up to it at
    ``approached`` (its map position then) would miss."""
    if step.skill not in ("PICK", "LOOK_AT") or approached is None:
        return None
    obj = view.objects.get(step.target)
    if obj is None:
        return Failure("target_vanished", f"{step.target} left the map", step, None, now_ns)
    shift = displacement(obj, approached)
    if obj.state != "held" and shift > tolerance_m:
        return Failure("target_moved", f"{obj.label} {obj.id} moved {shift:.2f} m", step, None, now_ns)
    return None


def displacement(obj: MapObject, before: Sequence[float]) -> float:
    """How far ``obj`` has moved from ``before`` (its map position then), counting only the part of a height
    change beyond its own height: from a step nearer, the camera sees a bottle's top more and its side less,
    and the map's centroid rises (0.12 m in a demo run), while the bottle stands where it stood. A move to
    another board of a shelf still counts."""
    dz = max(0.0, abs(obj.position[2] - before[2]) - obj.extent[2])
    return math.hypot(obj.position[0] - before[0], obj.position[1] - before[1], dz)
