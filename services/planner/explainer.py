"""The Explainer: a failure + the map's recent history + robot state -> explanation and suggestion (pure)."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import msgspec

from services.planner.mapview import MapView
from services.planner.skills import Step
from shared.messages import ActionGoal, MapEvent, MapObject, RobotState

log = logging.getLogger("timesight.planner.explainer")

SAME_PLACE_M = 0.05  # a "move" along the same support shorter than this is the map re-estimating, not a move
# What the Task Planner does with an explanation ("ask": the task waits for the user's answer).
Hint = Literal["replan", "look_again", "other_support", "give_up", "ask"]


@dataclass(frozen=True)
class Failure:
    """A step that did not succeed. ``reason`` is the robot's ActionResult code or one of the
    controller's: target_moved, target_vanished, timeout, no_approach, interrupted, user_unknown."""

    reason: str
    message: str
    step: Step | None
    goal: ActionGoal | None
    stamp_ns: int


class Explanation(msgspec.Struct, frozen=True, kw_only=True):
    """Why a step failed, in words, with what to do next; stored in the task record."""

    reason: str
    text: str
    suggestion: str
    hint: str  # a Hint
    objects: list[str]
    stamp_ns: int
    source: str = "rules"


class Explainer(Protocol):
    def explain(
        self, failure: Failure, view: MapView, history: Sequence[MapEvent], robot: RobotState | None
    ) -> Explanation: ...


def _ago(view: MapView, stamp_ns: int) -> str:
    seconds = max(0.0, (view.now_ns - stamp_ns) / 1e9)
    return f"{seconds:.0f} s ago"


class RulesExplainer:
    """Deterministic explanations for every failure reason the robot and the controller produce."""

    def explain(
        self, failure: Failure, view: MapView, history: Sequence[MapEvent], robot: RobotState | None
    ) -> Explanation:
        involved = [x for x in (failure.step.target, failure.step.object) if x] if failure.step else []
        objects = [x for x in involved if x in view.objects or any(_about(e, x) for e in history)]
        text, suggestion, hint = self._history(failure, view, history, objects) or self._reason(failure, view, objects)
        if robot is not None and robot.holding:
            text += f" The robot is holding a {robot.holding}."
        return Explanation(
            reason=failure.reason,
            text=text,
            suggestion=suggestion,
            hint=hint,
            objects=objects,
            stamp_ns=failure.stamp_ns,
        )

    def _history(
        self, failure: Failure, view: MapView, history: Sequence[MapEvent], objects: list[str]
    ) -> tuple[str, str, Hint] | None:
        """A move or disappearance of an involved object explains most failures by itself."""
        if failure.reason in ("cancelled", "invalid_goal", "no_approach", "user_unknown"):
            return None  # the robot's own answer (or the geometry) explains these; a move would not
        for event in reversed(history):
            if not isinstance(event.payload, MapObject) or event.payload.id not in objects:
                continue
            obj = event.payload
            name = view.name(obj)
            if event.kind == "object_moved" and event.from_position is not None and obj.state != "held":
                src = view.place_phrase(event.from_position, event.from_room)
                dst = view.place_phrase(obj.position, obj.room)
                ago = _ago(view, event.stamp_ns)
                if src == dst:
                    shift = math.dist(event.from_position[:2], obj.position[:2])
                    if shift < SAME_PLACE_M:
                        continue  # a re-estimate where it stood (its height), not a move: an older event may say
                    return (
                        f"The {name} was moved {shift:.2f} m along {dst} {ago}.",
                        "Replan with its new position.",
                        "replan",
                    )
                return (f"The {name} was moved from {src} to {dst} {ago}.", f"Replan with its new position on {dst}.",
                        "replan")  # fmt: skip
            if event.kind == "object_removed" or (event.kind == "object_updated" and obj.state == "missing"):
                where = view.place_phrase(obj.position, obj.room)
                return (
                    f"The {name} has not been seen at {where} since {_ago(view, obj.last_seen_ns)}; "
                    "someone may have taken it.",
                    f"Look for another {obj.label}, or ask the user where it is.",
                    "replan",
                )
        return None

    def _reason(self, failure: Failure, view: MapView, objects: list[str]) -> tuple[str, str, Hint]:
        reason, goal = failure.reason, failure.goal
        obj = view.objects.get(objects[0]) if objects else None
        name = f"the {view.name(obj)}" if obj is not None else "the target"
        at = "" if goal is None or goal.target is None else f" at ({goal.target.x:.2f}, {goal.target.y:.2f})"
        if reason == "no_object_at_target":
            # where, in words, and the likeliest cause: the map's belief is older than the object's last move
            place = f" on {view.place_phrase(obj.position, obj.room)}" if obj is not None else ""
            belief = (
                f" The map believed it there ±{max(obj.std):.2f} m, last seen {_ago(view, obj.last_seen_ns)}; "
                "someone may have moved it."
                if obj is not None
                else ""
            )
            label = goal.label if goal and goal.label else "object"
            return (
                f"No {label} was within grasp tolerance{place}{at}.{belief}",
                f"Look at {name} again to refresh its position before picking.",
                "look_again",
            )
        if reason == "out_of_reach":
            return (
                f"The robot stopped too far from {name}{at} for its arm to reach.",
                f"Drive to a closer approach pose next to {name} and try again.",
                "replan",
            )
        if reason == "no_support":
            return (
                f"There was no support surface to put the object down{at}.",
                "Put it on another piece of furniture.",
                "other_support",
            )
        if reason == "user_not_reachable":
            return (
                "The user was not within reach (1 m) of the robot for the handover; they may have moved.",
                "Go to the user again and retry the handover.",
                "replan",
            )
        if reason == "no_path":
            return (
                f"The robot found no path to its goal{at}; a door may be closed or the way blocked.",
                f"Choose another approach pose for {name}, or ask the user to clear the way.",
                "replan",
            )
        if reason == "hands_full":
            return (
                "The gripper was already holding something when the robot tried to pick.",
                "Put the held object down or hand it over, then pick again.",
                "replan",
            )
        if reason == "not_holding":
            return (
                "The robot had nothing in its gripper to put down or hand over; the grasp may have slipped.",
                f"Pick {name} again.",
                "replan",
            )
        if reason == "busy":
            return ("The robot was still running another goal.", "Wait for it to finish and retry.", "replan")
        if reason == "target_moved":
            return (
                f"{name.capitalize()} moved while the robot was acting on it.",
                "Replan with its new position.",
                "replan",
            )
        if reason == "target_vanished":
            return (
                f"{name.capitalize()} disappeared from the map.",
                "Look for another one, or ask the user.",
                "replan",
            )
        if reason == "timeout":
            return (f"The robot gave no result in time{at} ({failure.message}).", "Retry the step.", "replan")
        if reason == "interrupted":
            return (
                "The planner restarted while this goal was running and could not confirm that it finished.",
                "Replan from the robot's current state.",
                "replan",
            )
        if reason == "cancelled":
            return ("The goal was cancelled.", "Nothing to do unless the user asks again.", "give_up")
        if reason == "invalid_goal":
            return (
                f"The robot refused the goal as invalid: {failure.message or 'no detail'}.",
                "Report it; the plan or its geometry is wrong.",
                "give_up",
            )
        if reason in ("no_approach", "user_unknown"):
            return (failure.message.capitalize() + ".", "Ask the user to move or to clear the way.", "give_up")
        return (
            f"The step failed ({reason}): {failure.message or 'no detail'}.",
            "Replan from the robot's current state.",
            "replan",
        )


def _about(event: MapEvent, object_id: str) -> bool:
    return isinstance(event.payload, MapObject) and event.payload.id == object_id
