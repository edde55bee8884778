"""The robot looks into seats and shelves from a side that shows what stands on them.

Checked with the simulator's own renderer: a cup on each seat and shelf board of the shipped worlds,
and the camera where the skill planner sends the robot to look at it, coming from behind the furniture.
A shelf's top board above the camera (1.8 m against 1.4 m) is left out: it cannot be seen into from anywhere.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from services.planner.approach import Facing, approach_pose
from services.planner.mapview import MapView
from services.planner.skill_planner import Geometry, SkillPlanner
from services.planner.skills import Step
from services.planner.worldmap import facings, furniture_boxes, furniture_of, landmarks, map_from_world, user_xy
from services.robotsim.export import camera_for
from services.robotsim.render import Renderer, SensorModel
from services.robotsim.robot import RobotPose, T_map_camera, head_angles_to
from services.robotsim.settings import SimSettings
from services.robotsim.sim import Simulation
from shared.world import load_world

CAMERA_HEIGHT_M = SimSettings().camera.height_m


def cup_pixels(world_name: str, use_facings: bool) -> dict[str, int]:
    """Pixels of a cup on the support each seat and shelf landmark looks at, seen from the GOTO goal
    the skill planner gives for a search's look at that landmark to a robot standing 1.5 m behind the
    furniture."""
    w = load_world(world_name)
    sim = Simulation(w, SimSettings())
    for oid, _ in sim.movable_objects():
        sim.remove_object(oid)
    fronts = {f.furniture: f for f in facings(w)}
    planner = SkillPlanner(Geometry(), furniture_boxes(w), fronts.values() if use_facings else ())
    snapshot = map_from_world(w, 10**18)
    marks = [m for m in landmarks(w) if furniture_of(m.id) in fronts]
    view = MapView(msgspec.structs.replace(snapshot, objects=snapshot.objects + marks), user_xy(w))
    renderer = Renderer(camera_for(240, 320), SensorModel())
    furniture = w.furniture_by_id()
    out = {}
    for mark in marks:
        f = furniture[furniture_of(mark.id)]
        support = min(f.supports(), key=lambda s: abs(s.centre[2] - mark.position[2]))
        if support.centre[2] >= CAMERA_HEIGHT_M:
            continue  # a shelf's top above the camera: nothing on it can be seen from any side
        parts = sorted({m.id.split("@")[0] for m in marks if furniture_of(m.id) == f.id})
        if f.label == "bed" and mark.id == parts[-1]:
            continue  # the head end of a bed (its last part, local +y): a cup there would stand in the pillow
        cup = sim.add_object("cup", "red", base=(mark.position[0], mark.position[1], support.centre[2]))
        front = fronts[f.id].front
        behind = (f.position[0] - 1.5 * front[0], f.position[1] - 1.5 * front[1])
        goal = planner.goal(Step(skill="GOTO", target=mark.id), view, "g", robot_xy=behind, look=True).target
        assert goal is not None
        pose = RobotPose(goal.x, goal.y, 0.0)
        yaw, tilt = head_angles_to(pose, tuple(mark.position), CAMERA_HEIGHT_M)
        pose = RobotPose(goal.x, goal.y, yaw).with_head(tilt=tilt)
        scene = sim.scene()
        seen = renderer.render(scene, T_map_camera(pose, CAMERA_HEIGHT_M)).instance == scene.segment_of_object(cup)
        out[mark.id] = int(seen.sum())
        sim.remove_object(cup)
    return out


@pytest.mark.parametrize("world", ["apartment", "office", "hospital"])
def test_every_seat_and_shelf_board_is_looked_at_from_a_side_that_sees_a_cup_on_it(world: str) -> None:
    pixels = cup_pixels(world, use_facings=True)
    assert pixels and all(n > 0 for n in pixels.values()), pixels


def test_without_facings_a_robot_from_behind_looks_at_back_rests() -> None:
    """The case the facings exist for: the nearest free pose is behind the furniture, and the cup is hidden
    (23 of the 50 looks when this test was written)."""
    worlds = ("apartment", "office", "hospital")
    hidden = [m for w in worlds for m, n in cup_pixels(w, use_facings=False).items() if n == 0]
    assert len(hidden) >= 15, hidden


def test_facing_sectors() -> None:
    square = np.array([[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2]])
    chair = Facing.of("c", "chair", square, 0.0)  # back on +y: faces -y
    shelf = Facing.of("s", "shelf", square, math.pi / 2)  # faces +x
    assert chair is not None and chair.front == pytest.approx((0.0, -1.0))
    assert shelf is not None and shelf.front == pytest.approx((1.0, 0.0), abs=1e-12)
    assert Facing.of("t", "table", square, 0.0) is None
    cases = [
        (chair, [(1, 0), (0, -1), (-1, 0)], [(0, 1), (0.7, 0.7)]),
        (shelf, [(1, 0)], [(0, 1), (-1, 0)]),
    ]
    for facing, allowed, refused in cases:
        for d, want in [(d, True) for d in allowed] + [(d, False) for d in refused]:
            # the robot stands in direction d: the pose is on that side exactly when the facing allows it
            pose = approach_pose(
                (0, 0), (0.2, 0.2), 0.4, 0.4, None, np.zeros((0, 4)), 0.3, d, n_angles=192, facing=facing
            )
            assert pose is not None
            side = (pose.x * d[0] + pose.y * d[1]) / math.hypot(pose.x, pose.y) / math.hypot(*d)
            assert (side > 0.99) == want, (facing.furniture, d, pose)
