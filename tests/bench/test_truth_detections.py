"""Perfect perception: the truth camera draws the simulator's own scene; its Detections put things where they are."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.mapquality_run import render_camera
from services.demo import viewpoints
from services.robotsim.render import Renderer
from services.robotsim.robot import RobotPose
from services.robotsim.settings import CameraSettings, SimSettings
from services.robotsim.sim import Simulation
from services.robotsim.truth_detections import MODEL_NAME, TruthCamera
from shared.geometry import encode_depth_16uc1, pose_to_list
from shared.images import encode_rgb
from shared.messages import RGBDFrame
from shared.world import load_world

CAMERA = CameraSettings(width=320, height=240, fx=262.5, fy=262.5)


def owners(segments: dict[int, object], instance: np.ndarray) -> np.ndarray:
    """The world id drawn at each pixel ('' for walls, floor and nothing)."""
    table = {sid: (getattr(s, "object_id", None) or "") for sid, s in segments.items()}
    return np.vectorize(lambda i: table.get(int(i), ""))(instance)


def test_the_truth_camera_draws_what_the_simulator_renders_also_after_a_move() -> None:
    world = load_world("apartment")
    sim = Simulation(world, SimSettings(camera=CAMERA))
    camera = TruthCamera(world, CAMERA.info())
    renderer = Renderer(CAMERA.info())
    moved = False
    for v in viewpoints(world)[:4]:
        if not moved:  # a person moves the first object onto the floor in front of the robot
            sim.move_object(world.objects[0].id, (v.x + math.cos(v.yaw), v.y + math.sin(v.yaw), 0.0))
            moved = True
        camera.set_truth(sim.truth())
        sim.pose = RobotPose(v.x, v.y, v.yaw).with_head(tilt=math.radians(30))
        T = sim.T_map_camera()
        want = owners(sim.scene().segments, renderer.render(sim.scene(), T).instance)
        view = camera.view(T)
        got = owners(camera.scene.segments, view.instance)
        assert (want == got).all(), f"{int((want != got).sum())} pixels differ at {v.furniture}"
        assert {s.id for s in view.seen} <= {o for o in np.unique(got).tolist() if o}


@pytest.mark.parametrize("frame_camera", [CAMERA, CameraSettings()], ids=["320x240", "640x480"])
def test_perfect_detections_lift_every_shown_object_to_its_true_place(frame_camera: CameraSettings) -> None:
    """The truth is rendered at 320x240 whatever the frame's size; the masks come out at the frame's size."""
    world = load_world("apartment")
    sim = Simulation(world, SimSettings(camera=frame_camera))
    camera = TruthCamera(world, render_camera(frame_camera.info()))
    assert camera.camera.width == 320
    camera.set_truth(sim.truth())
    v = next(v for v in viewpoints(world) if v.furniture == "kitchen_table")
    sim.pose = RobotPose(v.x, v.y, v.yaw).with_head(tilt=math.radians(35))
    T = sim.T_map_camera()
    info = frame_camera.info()
    r = Renderer(info).render(sim.scene(), T, noise=True, rng=np.random.default_rng(1))
    rgb, depth = encode_rgb(r.rgb, "rgb8"), encode_depth_16uc1(r.depth_m)
    msg = RGBDFrame(robot="r1", seq=0, stamp_ns=1, camera=info, T_map_camera=pose_to_list(T), rgb_encoding="rgb8",
                    rgb=rgb, depth_encoding="16UC1", depth=depth)  # fmt: skip
    view = camera.view(T)
    det = camera.detections(msg, view)
    assert det.model == MODEL_NAME and det.stamp_ns == 1
    assert all((e.mask.height, e.mask.width) == (info.height, info.width) for e in det.entities)
    truth = {o.id: o for o in sim.truth().objects}
    shown = [s for s in view.seen if s.id in truth]
    assert len(shown) >= 3, "the kitchen table's viewpoint shows several objects"
    for s in shown:
        near = [e for e in det.entities if e.label == s.label and math.dist(e.centroid, truth[s.id].position) < 0.08]
        assert near, f"no {s.label} detected within 8 cm of {s.id} at {truth[s.id].position}"
