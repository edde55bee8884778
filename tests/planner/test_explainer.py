"""The explainer on each failure reason the robot can produce, and on the map's history."""

from __future__ import annotations

import msgspec
import pytest

from services.planner.explainer import Failure, RulesExplainer
from services.planner.skills import Step
from shared.messages import ActionGoal, MapEvent, RobotState, Target
from tests.planner.golden import view

IDENTITY = [1.0, 0, 0, 3.0, 0, 1.0, 0, 1.0, 0, 0, 1.0, 0, 0, 0, 0, 1.0]


def failure(reason: str, skill: str = "PICK", target: str = "bottle-1", message: str = "") -> Failure:
    message = message or ("no free approach pose within 0.85 m" if reason == "no_approach" else "")
    goal = ActionGoal(goal_id="g", action="pick", target=Target(x=1.7, y=2.1, z=0.9), label="bottle")
    return Failure(reason, message, Step(skill=skill, target=target), goal, view("apartment").now_ns)


@pytest.mark.parametrize(
    ("reason", "skill", "target", "needle", "hint"),
    [
        ("no_object_at_target", "PICK", "bottle-1", "within grasp tolerance", "look_again"),
        ("out_of_reach", "PICK", "bottle-1", "too far", "replan"),
        ("no_support", "PLACE", "table-1", "no support surface", "other_support"),
        ("user_not_reachable", "HANDOVER", "user", "not within reach", "replan"),
        ("no_path", "GOTO", "bottle-1", "no path", "replan"),
        ("cancelled", "GOTO", "bottle-1", "cancelled", "give_up"),
        ("invalid_goal", "PICK", "bottle-1", "refused the goal", "give_up"),
        ("timeout", "GOTO", "kitchen", "no result in time", "replan"),
        ("hands_full", "PICK", "bottle-1", "already holding", "replan"),
        ("not_holding", "HANDOVER", "user", "nothing in its gripper", "replan"),
        ("busy", "GOTO", "kitchen", "another goal", "replan"),
        ("no_approach", "GOTO", "bottle-1", "No free approach", "give_up"),
        ("something_new", "GOTO", "kitchen", "something_new", "replan"),
    ],
)
def test_each_robot_failure_reason_has_an_explanation_and_a_hint(
    reason: str, skill: str, target: str, needle: str, hint: str
) -> None:
    e = RulesExplainer().explain(failure(reason, skill, target), view("apartment"), [], None)
    assert needle in e.text and e.hint == hint and e.suggestion and e.reason == reason


def test_a_move_in_the_history_explains_a_failed_pick_with_from_and_to_places() -> None:
    v = view("apartment")
    bottle = v.objects["bottle-1"]
    moved = msgspec.structs.replace(bottle, position=[8.7, 2.3, 1.125], room="living")
    event = MapEvent(
        revision=101,
        kind="object_moved",
        payload=moved,
        stamp_ns=v.now_ns - 20_000_000_000,
        from_position=bottle.position,
        from_room="kitchen",
    )
    state = RobotState(robot="r1", stamp_ns=1, T_map_base=IDENTITY, holding=None)
    e = RulesExplainer().explain(failure("no_object_at_target"), v, [event], state)
    assert e.text == "The blue bottle was moved from the kitchen table to the living room shelf 20 s ago."
    assert e.hint == "replan" and e.objects == ["bottle-1"]


def test_a_move_along_the_same_support_says_how_far() -> None:
    v = view("apartment")
    bottle = v.objects["bottle-1"]
    moved = msgspec.structs.replace(bottle, position=[bottle.position[0] + 0.3, *bottle.position[1:]])
    event = MapEvent(revision=101, kind="object_moved", payload=moved, stamp_ns=v.now_ns,
                     from_position=bottle.position, from_room="kitchen")  # fmt: skip
    e = RulesExplainer().explain(failure("target_moved"), v, [event], None)
    assert e.text == "The blue bottle was moved 0.30 m along the kitchen table 0 s ago.", e.text


def test_a_removed_object_suggests_looking_for_another() -> None:
    v = view("apartment")
    event = MapEvent(revision=101, kind="object_removed", payload=v.objects["bottle-1"], stamp_ns=v.now_ns)
    e = RulesExplainer().explain(failure("target_vanished"), v, [event], None)
    assert "has not been seen at the kitchen table" in e.text and "another bottle" in e.suggestion


def test_uncertain_belief_is_quoted_and_the_robot_state_mentioned() -> None:
    v = view("apartment")
    state = RobotState(robot="r1", stamp_ns=1, T_map_base=IDENTITY, holding="cup")
    e = RulesExplainer().explain(failure("no_object_at_target", target="phone-1"), v, [], state)
    assert "±0.25 m" in e.text and "holding a cup" in e.text


def test_an_empty_grasp_names_the_object_the_place_and_the_likely_cause() -> None:
    # what bench/e2e.py scores (explainer_cause_accuracy): the class, that it is not there, and where
    e = RulesExplainer().explain(failure("no_object_at_target"), view("apartment"), [], None)
    assert e.text.startswith("No bottle was within grasp tolerance on the kitchen table at (1.70, 2.10)."), e.text
    assert e.text.endswith("someone may have moved it."), e.text


def test_a_move_event_that_only_re_estimates_the_position_is_not_given_as_the_cause() -> None:
    # the map's "moved" event for a centroid that rose on the same shelf is no move: the grasp's own
    # reason explains the failure, not "moved 0.00 m"
    v = view("apartment")
    bottle = v.objects["bottle-1"]
    risen = msgspec.structs.replace(bottle, position=[*bottle.position[:2], bottle.position[2] + 0.1])
    event = MapEvent(revision=101, kind="object_moved", payload=risen, stamp_ns=v.now_ns,
                     from_position=bottle.position, from_room="kitchen")  # fmt: skip
    e = RulesExplainer().explain(failure("no_object_at_target"), v, [event], None)
    assert "moved 0.00 m" not in e.text and e.text.startswith("No bottle was within grasp tolerance"), e.text
