"""Skills become ActionGoals with map-frame geometry: approach poses inside the room, clear of furniture."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.approach import free_mask, segment_distances
from services.planner.skill_planner import Geometry, SkillPlanner, SkillPlanningError
from services.planner.skills import Step
from shared.geometry import points_in_polygon
from tests.planner.golden import WORLDS, view

GEOMETRY = Geometry(approach_distance_m=0.6, reach_m=0.85, robot_radius_m=0.25)


def furniture_boxes(v) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array(
        [[f.position[0] - f.extent[0] / 2, f.position[1] - f.extent[1] / 2,
          f.position[0] + f.extent[0] / 2, f.position[1] + f.extent[1] / 2] for f in v.furniture()]
    )  # fmt: skip


@pytest.mark.parametrize("world", WORLDS)
def test_every_graspable_object_gets_a_free_facing_approach_within_reach(world: str) -> None:
    v = view(world)
    planner = SkillPlanner(GEOMETRY)
    boxes = furniture_boxes(v)
    for obj in v.objects.values():
        if obj.label in {f.label for f in v.furniture()}:
            continue
        goal = planner.goal(Step(skill="GOTO", target=obj.id), v, "g", robot_xy=(1.0, 1.0))
        t = goal.target
        assert goal.action == "navigate" and t is not None and t.yaw is not None
        p = np.array([[t.x, t.y]])
        d = math.hypot(obj.position[0] - t.x, obj.position[1] - t.y)
        assert 0.3 <= d <= GEOMETRY.reach_m + 1e-6, (obj.id, d)
        assert points_in_polygon(p, v.rooms[obj.room].polygon)[0], obj.id
        assert free_mask(p, None, boxes, GEOMETRY.robot_radius_m - 1e-6)[0], obj.id
        facing = math.atan2(obj.position[1] - t.y, obj.position[0] - t.x)
        assert abs(math.remainder(facing - t.yaw, 2 * math.pi)) < 1e-6


def test_pick_look_place_handover_goals_carry_the_belief() -> None:
    v = view("apartment")
    planner = SkillPlanner(GEOMETRY)
    cup = v.objects["cup-1"]
    pick = planner.goal(Step(skill="PICK", target="cup-1"), v, "g1")
    assert pick.action == "pick" and pick.label == "cup" and pick.target is not None
    assert [pick.target.x, pick.target.y, pick.target.z] == cup.position
    look = planner.goal(Step(skill="LOOK_AT", target="cup-1"), v, "g2")
    assert look.action == "look_at" and look.target is not None and look.target.z == cup.position[2]
    table = v.objects["counter-1"]
    place = planner.goal(Step(skill="PLACE", target="counter-1"), v, "g3", robot_xy=(1.5, 2.5), holding_label="cup")
    assert place.action == "place" and place.label == "cup" and place.target is not None
    assert place.target.z == pytest.approx(table.position[2] + table.extent[2] / 2)
    assert abs(place.target.x - table.position[0]) <= table.extent[0] / 2  # on the counter, its robot-side edge
    assert place.target.x > table.position[0]
    give = planner.goal(Step(skill="HANDOVER", target="user"), v, "g4", holding_label="cup")
    assert give.action == "handover" and give.target is not None and (give.target.x, give.target.y) == v.user_xy


def test_goto_user_stands_within_handover_range_and_goto_room_inside_it() -> None:
    v = view("hospital")
    planner = SkillPlanner(GEOMETRY)
    near = planner.goal(Step(skill="GOTO", target="user"), v, "g").target
    assert near is not None and v.user_xy is not None
    assert math.hypot(near.x - v.user_xy[0], near.y - v.user_xy[1]) <= 0.9
    room = planner.goal(Step(skill="GOTO", target="station"), v, "g").target
    assert room is not None and v.room_at((room.x, room.y)) == "station" and room.yaw is None


def test_goto_furniture_stands_outside_its_footprint() -> None:
    v = view("apartment")
    t = SkillPlanner(GEOMETRY).goal(Step(skill="GOTO", target="table-1"), v, "g", robot_xy=(3.0, 1.0)).target
    table = v.objects["table-1"]
    assert t is not None
    assert abs(t.x - table.position[0]) > table.extent[0] / 2 + 0.2 or abs(t.y - table.position[1]) > 0.6


def edge_distance(t, obj) -> float:  # type: ignore[no-untyped-def]
    """From a base position to the nearest point of a piece of furniture's footprint."""
    dx = max(abs(t.x - obj.position[0]) - obj.extent[0] / 2, 0.0)
    dy = max(abs(t.y - obj.position[1]) - obj.extent[1] / 2, 0.0)
    return math.hypot(dx, dy)


def test_a_search_look_at_furniture_stands_farther_back_than_an_approach_to_act() -> None:
    v = view("apartment")
    planner = SkillPlanner(GEOMETRY)
    table = v.objects["table-1"]
    act = planner.goal(Step(skill="GOTO", target="table-1"), v, "g", robot_xy=(3.0, 1.0)).target
    look = planner.goal(Step(skill="GOTO", target="table-1"), v, "g", robot_xy=(3.0, 1.0), look=True).target
    assert act is not None and look is not None
    near, far = edge_distance(act, table), edge_distance(look, table)
    assert GEOMETRY.look_standoff_m > 0
    assert far - near == pytest.approx(GEOMETRY.look_standoff_m, abs=0.06), (near, far)
    # an object is approached to reach it, look or not
    cup = next(o for o in v.objects.values() if o.label == "cup")
    a = planner.goal(Step(skill="GOTO", target=cup.id), v, "g", robot_xy=(1.0, 1.0)).target
    b = planner.goal(Step(skill="GOTO", target=cup.id), v, "g", robot_xy=(1.0, 1.0), look=True).target
    assert a == b


def test_an_object_boxed_in_by_furniture_has_no_approach() -> None:
    v = view("apartment")
    planner = SkillPlanner(GEOMETRY, static_boxes=np.array([[0.0, 0.0, 4.0, 4.0]]))  # the kitchen is full
    with pytest.raises(SkillPlanningError) as err:
        planner.goal(Step(skill="GOTO", target="cup-1"), v, "g")
    assert err.value.reason == "no_approach"
    with pytest.raises(SkillPlanningError) as gone:
        planner.goal(Step(skill="PICK", target="cup-99"), v, "g")
    assert gone.value.reason == "target_vanished"


def test_segment_distances() -> None:
    square = [[0, 0], [2, 0], [2, 2], [0, 2]]
    d = segment_distances(np.array([[1.0, 1.0], [0.5, 1.0], [3.0, 1.0]]), square)
    assert d.tolist() == pytest.approx([1.0, 0.5, 1.0])


def test_a_failed_pose_is_avoided_on_the_next_approach() -> None:
    v = view("apartment")
    planner = SkillPlanner(GEOMETRY)
    first = planner.goal(Step(skill="GOTO", target="cup-1"), v, "g", robot_xy=(3.0, 1.0)).target
    assert first is not None
    second = planner.goal(Step(skill="GOTO", target="cup-1"), v, "g", robot_xy=(3.0, 1.0),
                          avoid_xy=[(first.x, first.y)]).target  # fmt: skip
    assert second is not None and math.hypot(second.x - first.x, second.y - first.y) > 0.3
