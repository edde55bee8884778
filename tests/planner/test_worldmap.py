"""Maps built from the shipped world files: the rules backend grounds on them; furniture becomes obstacles."""

from __future__ import annotations

import math

import msgspec
import pytest

from services.planner.mapview import MapView
from services.planner.request import PlanRequest
from services.planner.rules import RulesBackend
from services.planner.skill_planner import Geometry, SkillPlanner
from services.planner.skills import Step
from services.planner.validator import validate
from services.planner.worldmap import furniture_boxes, map_from_world, user_xy
from services.robotsim.navigation import OccupancyGrid
from services.robotsim.settings import SimSettings
from shared.world import load_world

CASES = [
    ("apartment", "bring me the blue bottle on the kitchen table", ["blue_bottle", "user"]),
    ("apartment", "put the purple book on the desk", ["purple_book", "study_desk"]),
    ("apartment", "take the pink cup to the kitchen", ["pink_cup", "kitchen_table"]),  # nearest the centre
    ("office", "fetch the red mug", ["red_mug", "user"]),
    ("office", "grab the orange cup and put it on the kitchenette counter", ["meeting_cup", "kitchenette_counter"]),
    ("hospital", "bring me the water bottle in ward B", ["water_b1", "user"]),
    ("hospital", "put the purple bottle on the counter", ["store_bottle", "nurse_counter"]),
]


@pytest.mark.parametrize(("world", "instruction", "targets"), CASES)
def test_rules_ground_on_maps_of_the_shipped_worlds(world: str, instruction: str, targets: list[str]) -> None:
    w = load_world(world)
    view = MapView(map_from_world(w, 10**18), user_xy(w))
    request = PlanRequest(instruction, view, robot_xy=(w.robot.pose[0], w.robot.pose[1]))
    plan = RulesBackend().propose(request, [])
    assert validate(plan, request) == []
    acted = [s.target for s in plan.steps if s.skill in ("PICK", "PLACE", "HANDOVER")]
    assert acted == targets


def test_world_furniture_boxes_cover_rotated_footprints_and_feed_the_skill_planner() -> None:
    w = load_world("apartment")
    boxes = furniture_boxes(w)
    assert boxes.shape == (len(w.furniture), 4) and (boxes[:, 2] > boxes[:, 0]).all()
    view = MapView(map_from_world(w, 10**18), user_xy(w))
    goal = SkillPlanner(Geometry(), boxes).goal(Step(skill="GOTO", target="blue_bottle"), view, "g")
    assert goal.target is not None
    inside = (boxes[:, 0] - 0.25 < goal.target.x) & (goal.target.x < boxes[:, 2] + 0.25)
    inside &= (boxes[:, 1] - 0.25 < goal.target.y) & (goal.target.y < boxes[:, 3] + 0.25)
    assert not inside.any()


def test_an_object_at_the_back_of_a_counter_by_a_wall_is_reached_from_the_far_side() -> None:
    """Hospital's nurse counter stands 0.3 m from the wall: a bottle at its wall-side edge is 0.86 m from the
    nearest floor the robot fits on. The benchmark's bottle there had no approach pose within 0.85 m."""
    w = load_world("hospital")
    snap = map_from_world(w, 10**18)
    bottle = next(o for o in snap.objects if o.id == "water_a1")
    bottle = msgspec.structs.replace(bottle, position=[4.045, 6.139, 1.13], room="nurse_station")
    view = MapView(msgspec.structs.replace(snap, objects=[o for o in snap.objects if o.id != "water_a1"] + [bottle]))
    goal = SkillPlanner(Geometry(), furniture_boxes(w)).goal(Step(skill="GOTO", target="water_a1"), view, "g").target
    assert goal is not None
    reach = math.hypot(goal.x - 4.045, goal.y - 6.139)
    assert reach <= SimSettings().body.arm_reach_m and OccupancyGrid(w, SimSettings().body.radius_m).is_free(
        (goal.x, goal.y)
    )
