"""The simulation core: skills and their failure reasons, cancel, the disturber, determinism."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from services.robotsim.disturber import Disturbance
from services.robotsim.settings import DisturberSettings, RobotSettings, SimSettings
from services.robotsim.sim import Simulation
from shared.geometry import invert, transform_points
from shared.messages import ActionGoal, ActionResult, Target
from tests.robotsim.conftest import CAMERA, room_world


def make_sim(seed: int = 0, **kw: object) -> Simulation:
    return Simulation(room_world(), SimSettings(seed=seed, **kw), start_ns=1_000)  # type: ignore[arg-type]


def run(sim: Simulation, goal: ActionGoal, max_s: float = 60.0) -> ActionResult:
    refused = sim.submit(goal)
    if refused:
        return refused[0]
    for _ in range(int(max_s / sim.settings.step_s)):
        results = sim.step()
        if results:
            assert [r.goal_id for r in results] == [goal.goal_id]
            return results[0]
    raise AssertionError(f"{goal.action} did not finish in {max_s} s")


_IDS = itertools.count()


def goal(action: str, target: Target | None = None, label: str | None = None, gid: str = "") -> ActionGoal:
    """A goal with a fresh id unless ``gid`` is given (ids are never reused: a repeated id is ignored)."""
    gid = gid or f"{action}-{next(_IDS)}"
    return ActionGoal(goal_id=gid, action=action, target=target, label=label)  # type: ignore[arg-type]


def bottle(sim: Simulation) -> Target:
    o = next(o for o in sim.truth().objects if o.id == "blue_bottle")
    return Target(*o.position)


def at_table(sim: Simulation) -> None:
    r = run(sim, goal("navigate", Target(1.2, 0.0, yaw=0.0)))
    assert r.status == "succeeded", r


def test_navigate_reaches_the_target_at_speed() -> None:
    sim = make_sim()
    r = run(sim, goal("navigate", Target(1.2, 0.0, yaw=math.pi / 2)))
    assert r.status == "succeeded"
    assert (sim.pose.x, sim.pose.y) == pytest.approx((1.2, 0.0), abs=1e-6)
    assert sim.pose.yaw == pytest.approx(math.pi / 2, abs=1e-6)
    # 1.2 m at 0.5 m/s plus a quarter turn at 1.2 rad/s
    assert 2.4 + 1.3 - 0.1 <= sim.now_s <= 2.4 + 1.3 + 0.3


def test_pick_succeeds_and_the_robot_holds_it() -> None:
    sim = make_sim()
    at_table(sim)
    r = run(sim, goal("pick", bottle(sim), "bottle"))
    assert (r.status, r.reason) == ("succeeded", "")
    assert sim.state("r1").holding == "bottle"
    truth = {o.id: o for o in sim.truth().objects}
    assert truth["blue_bottle"].held and not truth["red_cup"].held
    assert sim.scene().segment_of_object("blue_bottle") is None  # in the gripper, not on the table


@pytest.mark.parametrize(
    ("offset", "label", "reason"),
    [((0.2, 0.0, 0.0), "bottle", "no_object_at_target"), ((0.0, 0.0, 0.0), "cup", "no_object_at_target")],
)
def test_pick_fails_without_the_object_at_the_target(
    offset: tuple[float, float, float], label: str, reason: str
) -> None:
    sim = make_sim()
    at_table(sim)
    t = bottle(sim)
    r = run(sim, goal("pick", Target(t.x + offset[0], t.y + offset[1], t.z + offset[2]), label))
    assert (r.status, r.reason) == ("failed", reason)
    assert sim.holding is None


def test_pick_out_of_reach_and_hands_full() -> None:
    sim = make_sim()
    r = run(sim, goal("pick", bottle(sim), "bottle"))  # 1.8 m from the start pose
    assert (r.status, r.reason) == ("failed", "out_of_reach")
    at_table(sim)
    assert run(sim, goal("pick", bottle(sim), "bottle")).status == "succeeded"
    cup = next(o for o in sim.truth().objects if o.id == "red_cup")
    r = run(sim, goal("pick", Target(*cup.position), "cup"))
    assert (r.status, r.reason) == ("failed", "hands_full")


def test_place_on_a_support_on_the_floor_and_failures() -> None:
    sim = make_sim()
    assert run(sim, goal("place", Target(1.6, 0.0, 0.75))).reason == "not_holding"
    at_table(sim)
    assert run(sim, goal("pick", bottle(sim), "bottle")).status == "succeeded"
    r = run(sim, goal("place", Target(1.2, 0.6, 0.75)))  # mid-air beside the table
    assert (r.status, r.reason) == ("failed", "no_support")
    r = run(sim, goal("place", Target(2.9, 0.0, 0.75)))
    assert (r.status, r.reason) == ("failed", "out_of_reach")
    r = run(sim, goal("place", Target(1.7, -0.25, 0.76)))
    assert r.status == "succeeded"
    placed = next(o for o in sim.truth().objects if o.id == "blue_bottle")
    assert not placed.held
    assert placed.position[:2] == pytest.approx([1.7, -0.25])
    assert placed.position[2] == pytest.approx(0.75 + 0.13)  # bottle centre above the table top
    assert run(sim, goal("pick", Target(*placed.position), "bottle")).status == "succeeded"
    assert run(sim, goal("place", Target(1.2, 0.6, 0.0))).status == "succeeded"  # on the floor
    assert next(o for o in sim.truth().objects if o.id == "blue_bottle").position[2] < 0.2


def test_handover_needs_the_user_close() -> None:
    sim = make_sim()
    at_table(sim)
    assert run(sim, goal("pick", bottle(sim), "bottle")).status == "succeeded"
    r = run(sim, goal("handover"))
    assert (r.status, r.reason) == ("failed", "user_not_reachable")
    assert run(sim, goal("navigate", Target(-0.4, 0.6))).status == "succeeded"
    assert run(sim, goal("handover")).status == "succeeded"
    assert sim.holding is None
    given = next(o for o in sim.truth().objects if o.id == "blue_bottle")
    assert given.attributes["holder"] == "user" and not given.held
    assert run(sim, goal("handover")).reason == "not_holding"


def test_look_at_points_the_camera_at_the_target() -> None:
    sim = make_sim()
    r = run(sim, goal("look_at", Target(0.0, 2.0, 0.2)))
    assert r.status == "succeeded"
    p_cam = transform_points(invert(sim.T_map_camera()), np.array([[0.0, 2.0, 0.2]]))[0]
    u = CAMERA.fx * p_cam[0] / p_cam[2]
    v = CAMERA.fy * p_cam[1] / p_cam[2]
    assert p_cam[2] > 0 and abs(u) < 5 and abs(v) < 5


def test_busy_cancel_invalid_no_path_and_timeout() -> None:
    sim = make_sim()
    assert sim.submit(goal("navigate", Target(3.0, 3.0), gid="long")) == []
    busy = sim.submit(goal("navigate", Target(0.0, 1.0), gid="second"))
    assert [(r.goal_id, r.reason) for r in busy] == [("second", "busy")]
    sim.step()
    assert sim.state("r1").busy and sim.feedback() is not None
    cancelled = sim.cancel("long")
    assert [(r.goal_id, r.status, r.reason) for r in cancelled] == [("long", "aborted", "cancelled")]
    assert not sim.busy and sim.feedback() is None
    assert run(sim, goal("navigate")).reason == "invalid_goal"
    assert run(sim, goal("pick", Target(0.0, 0.0), label="giraffe")).reason == "invalid_goal"
    assert run(sim, goal("navigate", Target(30.0, 0.0))).reason == "no_path"
    slow = ActionGoal(goal_id="slow", action="navigate", target=Target(3.0, -3.0), timeout_s=1.0)
    r = run(sim, slow)
    assert (r.status, r.reason) == ("failed", "timeout")


def test_feedback_progress_grows_while_navigating() -> None:
    sim = make_sim()
    sim.submit(goal("navigate", Target(3.0, 0.0)))
    seen = []
    while sim.busy:
        sim.step()
        fb = sim.feedback()
        if fb is not None:
            seen.append(fb.progress)
    assert len(seen) > 10 and seen == sorted(seen) and seen[-1] > 0.8


def test_disturber_changes_reach_ground_truth() -> None:
    sim = make_sim(disturber=DisturberSettings(move_per_min=30.0, add_per_min=12.0, remove_per_min=6.0))
    before = {o.id: o.position for o in sim.truth().objects}
    revision = sim.revision
    for _ in range(int(20.0 / sim.settings.step_s)):
        sim.step()
    assert sim.disturbances and sim.revision > revision
    after = {o.id: o.position for o in sim.truth().objects}
    moved = [d.object_id for d in sim.disturbances if d.kind == "move" and d.object_id in after]
    assert any(after[i] != before.get(i) for i in moved)
    removed = {d.object_id for d in sim.disturbances if d.kind == "remove"}
    added = {d.object_id for d in sim.disturbances if d.kind == "add"}
    assert added and set(after) == (set(before) | added) - removed


def test_disturber_takes_the_object_a_task_is_after() -> None:
    sim = make_sim(disturber=DisturberSettings(move_per_min=60.0, task_target_probability=1.0))
    target = bottle(sim)
    sim.submit(goal("navigate", Target(target.x - 0.7, target.y)))
    while not sim.disturbances:
        sim.step()
    d = sim.disturbances[0]
    assert d.targeted and d.object_id == "blue_bottle"
    assert next(o for o in sim.truth().objects if o.id == "blue_bottle").position[:2] != [target.x, target.y]


def test_explicit_disturbance_api() -> None:
    sim = make_sim()
    sim.move_object("red_cup", (1.8, 0.3, 0.75))
    new = sim.add_object("apple", "green", (2.2, 0.2, 0.75))
    sim.remove_object("blue_bottle")
    truth = {o.id: o for o in sim.truth().objects}
    assert truth["red_cup"].position[:2] == [1.8, 0.3]
    assert truth[new].label == "apple" and truth[new].attributes["colour"] == "green"
    assert "blue_bottle" not in truth
    assert sim.scene().segment_of_object(new) is not None


def test_deterministic_for_a_seed() -> None:
    def trace(seed: int) -> list[object]:
        sim = make_sim(
            seed,
            disturber=DisturberSettings(move_per_min=20.0, add_per_min=5.0),
            body=RobotSettings(drift_m_per_m=0.02),
        )
        out: list[object] = []
        for g in (goal("navigate", Target(1.2, 0.0), gid="a"), goal("pick", Target(2.0, 0.0, 0.9), "bottle", "b")):
            out.append(run(sim, g))
            out.append(sim.truth())
            out.append(sim.state("r1"))
        return out

    assert trace(4) == trace(4)
    assert trace(4) != trace(5)


def test_a_goal_gets_one_result_even_when_delivered_twice() -> None:
    sim = make_sim()
    g = goal("navigate", Target(1.0, 0.0), gid="once")
    assert sim.submit(g) == []
    assert sim.submit(g) == []  # not "busy": the same goal again
    results = []
    for _ in range(200):
        results += sim.step()
    assert sim.submit(g) == []  # not run again after it finished
    for _ in range(50):
        results += sim.step()
    assert [(r.goal_id, r.status) for r in results] == [("once", "succeeded")]


@pytest.mark.parametrize("action", ["navigate", "look_at", "pick", "place", "handover"])
def test_absurd_but_valid_goals_fail_cleanly(action: str) -> None:
    sim = make_sim()
    far = Target(1e12, -1e12, 1e9, yaw=1e6)
    r = run(sim, ActionGoal(goal_id="far", action=action, target=far, label="cup", timeout_s=5.0))  # type: ignore[arg-type]
    assert r.goal_id == "far" and r.status in ("failed", "succeeded")
    assert r.status == "failed" or action == "look_at"
    assert np.isfinite(sim.T_map_camera()).all()


def test_odometry_drift_shows_in_reported_poses_not_in_truth() -> None:
    sim = make_sim(body=RobotSettings(drift_m_per_m=0.05, drift_rad_per_m=0.02))
    assert run(sim, goal("navigate", Target(3.0, 2.0))).status == "succeeded"
    true_xy = np.array([sim.pose.x, sim.pose.y])
    reported = np.asarray(sim.state("r1").T_map_base).reshape(4, 4)
    truth = np.asarray(sim.truth().T_map_base).reshape(4, 4)
    np.testing.assert_allclose(truth[:2, 3], true_xy)
    assert 1e-4 < np.linalg.norm(reported[:2, 3] - true_xy) < 0.5
    assert np.asarray(sim.state("r1").T_map_camera).reshape(4, 4)[2, 3] == pytest.approx(1.4, abs=0.06)


def test_people_put_things_on_the_floor_when_no_surface_is_left() -> None:
    world = room_world(furniture=[], objects=[{"id": "box", "label": "box", "colour": "red", "position": [1, 1, 0]}])
    sim = Simulation(world, SimSettings(disturber=DisturberSettings(move_per_min=60.0, add_per_min=30.0)))
    for _ in range(400):
        sim.step()
    assert sim.disturbances
    assert all(o.position[2] < 0.3 and o.room == "room" for o in sim.truth().objects)


def test_moves_and_removals_out_of_view_take_only_objects_the_camera_does_not_see() -> None:
    sim = make_sim(disturber=DisturberSettings(move_per_min=60.0, remove_per_min=30.0, unseen_only=True))
    assert all(sim.in_view(base) for _, base in sim.movable_objects())  # the robot faces both objects
    for _ in range(int(20.0 / sim.settings.step_s)):
        sim.step()
    assert sim.disturbances == []
    sim.pose = replace(sim.pose, yaw=math.pi)  # it turns its back on them
    assert not any(sim.in_view(base) for _, base in sim.movable_objects())
    for _ in range(int(20.0 / sim.settings.step_s)):
        sim.step()
    assert any(d.kind in ("move", "remove") for d in sim.disturbances)


def test_a_person_stands_in_front_of_furniture_for_stand_s_then_leaves() -> None:
    sim = make_sim(disturber=DisturberSettings(stand_s=2.0))
    before = len(sim.scene().kind)
    furniture = sim.furniture_ids()[0]
    sim.apply(Disturbance("stand", furniture))
    assert len(sim.bystanders) == 1 and len(sim.scene().kind) > before  # the person is in the rendered scene
    x, y, _ = sim.bystanders[0][0].base
    assert sim.grid.is_free((x, y))
    for _ in range(int(2.1 / sim.settings.step_s)):
        sim.step()
    assert sim.bystanders == [] and len(sim.scene().kind) == before
