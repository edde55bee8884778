"""Skill execution's pure parts: the glance's aim, the restart check, and the gripper belief."""

from __future__ import annotations

import math

import msgspec
import pytest

from services.planner.execution import effect_holds, glance_target
from services.planner.gripper import Gripper
from services.planner.inbox import Inbox
from services.planner.mapview import MapView
from shared.messages import ActionGoal, RobotState, Target
from tests.planner.golden import snapshot


def state(x: float, y: float, holding: str | None = None) -> RobotState:
    return RobotState(robot="r1", stamp_ns=1, T_map_base=[1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, 0, 0, 0, 0, 1],
                      holding=holding)  # fmt: skip


@pytest.mark.parametrize(("pan_deg", "tilt_deg"), [(8.0, 6.0), (-20.0, 0.0), (0.0, 15.0)])
def test_a_glance_aims_the_camera_turned_and_lowered_by_the_asked_angles(pan_deg: float, tilt_deg: float) -> None:
    base, h = (1.0, 2.0), 1.4
    target = Target(x=3.0, y=3.0, z=0.8)
    aim = glance_target(target, base, h, math.radians(pan_deg), math.radians(tilt_deg))
    yaw = lambda t: math.atan2(t.y - base[1], t.x - base[0])  # noqa: E731
    down = lambda t: math.atan2(h - t.z, math.hypot(t.x - base[0], t.y - base[1]))  # noqa: E731
    assert math.degrees(yaw(aim) - yaw(target)) == pytest.approx(pan_deg)
    assert math.degrees(down(aim) - down(target)) == pytest.approx(tilt_deg)
    same = glance_target(target, base, h, 0.0, 0.0)
    assert (same.x, same.y, same.z) == pytest.approx((target.x, target.y, target.z))


def test_after_a_restart_the_robot_state_tells_which_goals_completed() -> None:
    nav = ActionGoal(goal_id="g", action="navigate", target=Target(x=2.0, y=1.0))
    assert effect_holds(nav, state(2.1, 1.1)) and not effect_holds(nav, state(3.0, 1.0))
    pick = ActionGoal(goal_id="g", action="pick", label="bottle")
    assert effect_holds(pick, state(0, 0, "bottle")) and not effect_holds(pick, state(0, 0, "cup"))
    assert not effect_holds(pick, state(0, 0))
    handover = ActionGoal(goal_id="g", action="handover")
    assert effect_holds(handover, state(0, 0)) and not effect_holds(handover, state(0, 0, "bottle"))


def test_the_gripper_keeps_its_own_record_until_a_later_robot_state_contradicts_it() -> None:
    inbox = Inbox(history_len=10)
    gripper = Gripper(inbox)
    view = MapView(snapshot("apartment"))
    bottle = view.objects["bottle-1"]
    at = state(bottle.position[0], bottle.position[1], "bottle")
    inbox.post(state(0, 0))  # an older state: empty gripper
    gripper.set("bottle-1")  # the PICK's effect
    assert gripper.sync(view, inbox.robot_state()) == "bottle-1"  # that state predates the grasp
    inbox.post(at)
    assert gripper.sync(view, inbox.robot_state()) == "bottle-1"
    inbox.post(state(0, 0))  # a newer state says the gripper is empty: someone took it
    assert gripper.sync(view, inbox.robot_state()) is None
    inbox.post(at)  # holding a bottle the map has not marked held: the bottle nearest the base
    assert gripper.sync(view, inbox.robot_state()) == "bottle-1"
    held = msgspec.structs.replace(view.snapshot, objects=[
        msgspec.structs.replace(o, state="held") if o.id == "bottle-2" else o for o in view.snapshot.objects
    ])  # fmt: skip
    gripper.set(None)
    inbox.post(state(0, 0, "bottle"))
    assert gripper.sync(MapView(held), inbox.robot_state()) == "bottle-2"  # the map's held bottle
