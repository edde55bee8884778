"""``timesight sim`` in a subprocess over a real router: frames, state, truth, goals, bad goals, control."""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np
import pytest

from services.robotsim.bridge import SIM_CONTROL
from shared.bus import Bus, BusError
from shared.config import CommonSettings, ZenohSettings
from shared.geometry import check_transform, decode_depth, pose_from_list
from shared.images import decode_rgb
from shared.messages import ActionGoal, ActionResult, Target
from shared.topics import ACTION_FEEDBACK, ACTION_GOAL, ACTION_RESULT, RGBD, SIM_TRUTH, STATE

pytestmark = pytest.mark.integration

SIM_ENV = {
    "TIMESIGHT_SIM__CAMERA__WIDTH": "320",
    "TIMESIGHT_SIM__CAMERA__HEIGHT": "240",
    "TIMESIGHT_SIM__CAMERA__FX": "262.5",
    "TIMESIGHT_SIM__CAMERA__FY": "262.5",
}


def wait_result(box: object, goal_id: str, timeout_s: float = 20.0) -> ActionResult:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = box.get(timeout=deadline - time.monotonic())  # type: ignore[attr-defined]
        if r is not None and r.goal_id == goal_id:
            return r  # type: ignore[no-any-return]
    raise AssertionError(f"no result for {goal_id} within {timeout_s} s")


def test_sim_speaks_the_protocol(router: str, spawn: object) -> None:
    proc = spawn(["sim", "--world", "apartment", "--connect", router, "--time-scale", "4", "--seed", "3"], SIM_ENV)  # type: ignore[operator]
    settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router]))
    with Bus.open(settings) as bus:
        frames = bus.inbox(RGBD, capacity=2)
        states = bus.inbox(STATE, capacity=4)
        truths = bus.inbox(SIM_TRUTH, capacity=4)
        results = bus.inbox(ACTION_RESULT)
        feedback = bus.inbox(ACTION_FEEDBACK)
        goals = bus.publisher(ACTION_GOAL)
        assert bus.wait_for_services({"sim"}, 30) == set(), proc.log()  # type: ignore[attr-defined]

        frame = frames.get(timeout=20)
        assert frame is not None, proc.log()  # type: ignore[attr-defined]
        assert (frame.camera.width, frame.camera.height, frame.rgb_encoding, frame.depth_encoding) == (
            320,
            240,
            "rgb8",
            "16UC1",
        )
        rgb = decode_rgb(frame.rgb_encoding, frame.rgb, 320, 240)
        depth = decode_depth(frame.depth_encoding, frame.depth, 320, 240, frame.depth_scale)
        assert rgb.std() > 5 and 0.3 < np.nanmedian(depth) < 8.0
        T = check_transform(pose_from_list(frame.T_map_camera))
        assert T[2, 3] == pytest.approx(1.4, abs=0.01)
        state = states.get(timeout=5)
        assert state is not None and not state.busy and state.holding is None
        truth = truths.get(timeout=5)
        assert truth is not None and len(truth.objects) >= 25 and truth.robot == "r1"

        # a malformed goal whose id can be read gets invalid_goal; garbage is dropped; the sim goes on
        bus.session.put(bus.key(ACTION_GOAL), msgspec.msgpack.encode({"goal_id": "bad-1", "action": "fly"}))
        bus.session.put(bus.key(ACTION_GOAL), b"\xc1 not msgpack")
        bad = wait_result(results, "bad-1")
        assert (bad.status, bad.reason) == ("failed", "invalid_goal")

        goals.put(ActionGoal(goal_id="nav-1", action="navigate", target=Target(1.6, 2.3, yaw=-math.pi / 2)))
        nav = wait_result(results, "nav-1")
        assert nav.status == "succeeded", (nav, proc.log())  # type: ignore[attr-defined]
        fb = feedback.get(timeout=1)
        assert fb is not None and fb.goal_id == "nav-1"

        truth = bus.query(SIM_CONTROL, {"op": "truth"})
        bottle = next(o for o in truth.objects if o.id == "blue_bottle")
        goals.put(ActionGoal(goal_id="pick-1", action="pick", target=Target(*bottle.position), label="bottle"))
        pick = wait_result(results, "pick-1")
        assert (pick.status, pick.reason) == ("succeeded", ""), pick
        deadline = time.monotonic() + 5
        while (s := states.get(timeout=1)) is not None and s.holding != "bottle" and time.monotonic() < deadline:
            pass
        assert s is not None and s.holding == "bottle"

        moved = bus.query(SIM_CONTROL, {"op": "move", "id": "red_cup", "x": "2.6", "y": "1.3", "z": "0.75"})
        assert next(o for o in moved.objects if o.id == "red_cup").position[:2] == [2.6, 1.3]
        with pytest.raises(BusError, match="no object 'unicorn'"):
            bus.query(SIM_CONTROL, {"op": "remove", "id": "unicorn"})
        with pytest.raises(BusError, match="needs the parameter 'id'"):
            bus.query(SIM_CONTROL, {"op": "move"})
        goals.put(ActionGoal(goal_id="nav-long", action="navigate", target=Target(8.5, 6.5)))
        deadline = time.monotonic() + 10
        while (f := feedback.get(timeout=1)) is not None and f.goal_id != "nav-long" and time.monotonic() < deadline:
            pass
        fresh = bus.query(SIM_CONTROL, {"op": "reset", "seed": "7", "start": "1.0,4.0,90"})
        interrupted = wait_result(results, "nav-long")
        assert (interrupted.status, interrupted.reason) == ("aborted", "reset")
        cup = next(o for o in fresh.objects if o.id == "red_cup")
        assert cup.position[:2] == pytest.approx([2.4, 1.35]) and not any(o.held for o in fresh.objects)
        assert fresh.T_map_base[3] == pytest.approx(1.0) and fresh.T_map_base[7] == pytest.approx(4.0)
        deadline = time.monotonic() + 5
        while (s := states.get(timeout=1)) is not None and s.holding is not None and time.monotonic() < deadline:
            pass
        assert s is not None and s.holding is None
        dropped = bus.metrics.snapshot()["dropped"]
        assert all(k.endswith(":overwritten") for k in dropped), dropped  # every sample decoded
    assert proc.stop() == 0  # type: ignore[attr-defined]
