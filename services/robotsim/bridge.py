"""Zenoh adapter of the simulator: goals and cancels in; frames, state, feedback, results and truth out.

One loop paces the simulation against the wall clock (``time_scale`` simulated seconds per wall
second, in fixed steps), handles inputs between steps and publishes at wall-clock rates. Goals are
read raw from a lossless queue so that a malformed one can still be answered with ``invalid_goal``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace

import msgspec
import numpy as np
import zenoh

from services.robotsim.render import Renderer
from services.robotsim.scene import Scene
from services.robotsim.settings import DisturberSettings, SimSettings
from services.robotsim.sim import Simulation
from shared.bus import Bus, DecodeFailure, codec_for
from shared.geometry import F64, encode_depth_16uc1, pose_to_list
from shared.images import encode_rgb
from shared.messages import ActionGoal, ActionResult, GroundTruth, RGBDFrame
from shared.topics import (
    ACTION_CANCEL,
    ACTION_FEEDBACK,
    ACTION_GOAL,
    ACTION_RESULT,
    RGBD,
    SIM_TRUTH,
    STATE,
    Service,
)
from shared.world import World, load_world

log = logging.getLogger("timesight.sim")

# Tests and benchmarks change the world through this queryable; it answers with the ground truth after the change.
SIM_CONTROL = Service(
    "sim/control",
    GroundTruth,
    "robotsim only: op=truth | move (id, [x, y, z]) | remove (id) | add (label, colour, [x, y, z], [id])"
    " | reset ([world], [seed], [start=x,y,yaw_deg], [any disturber setting, e.g. move_per_min])",
)
MAX_CATCH_UP_STEPS = 200  # steps run at once after a stall; beyond this the sim clock slips


@dataclass(frozen=True)
class BadGoal:
    """A goal sample that did not decode; ``goal_id`` when it could still be read."""

    goal_id: str | None
    problem: str


class GoalQueue:
    """Lossless raw subscription to the goal key; decodes on :meth:`drain` (Zenoh callback only copies)."""

    def __init__(self, bus: Bus) -> None:
        self._bus = bus
        self._items: deque[tuple[bytes, str]] = deque()  # payload, encoding
        self._lock = threading.Lock()
        self._codec = codec_for(ACTION_GOAL.type)
        self._subscriber = bus.session.declare_subscriber(bus.key(ACTION_GOAL), self._push)

    def _push(self, sample: zenoh.Sample) -> None:
        payload, encoding = sample.payload.to_bytes(), str(sample.encoding)
        self._bus.metrics.count_received(ACTION_GOAL.suffix)
        with self._lock:
            self._items.append((payload, encoding))

    def drain(self) -> list[ActionGoal | BadGoal]:
        with self._lock:
            items = list(self._items)
            self._items.clear()
        out: list[ActionGoal | BadGoal] = []
        for payload, encoding in items:
            try:
                out.append(self._codec.decode(payload, encoding))
            except DecodeFailure as e:
                self._bus.metrics.count_dropped(ACTION_GOAL.suffix, e.cause, e.detail)
                out.append(BadGoal(_goal_id(payload), str(e)))
        return out

    def close(self) -> None:
        self._subscriber.undeclare()  # type: ignore[no-untyped-call]


def _goal_id(payload: bytes) -> str | None:
    """The goal_id of an undecodable goal, if the payload is a msgpack map holding a string goal_id."""
    try:
        data = msgspec.msgpack.decode(payload)
    except msgspec.DecodeError:
        return None
    goal_id = data.get("goal_id") if isinstance(data, dict) else None
    return goal_id if isinstance(goal_id, str) and goal_id else None


class Bridge:
    """Runs one :class:`Simulation` on the bus until ``stop`` is set (blocks in :meth:`run`)."""

    def __init__(self, bus: Bus, settings: SimSettings, world: World) -> None:
        self.bus = bus
        self.settings = settings
        self.sim = Simulation(world, settings, start_ns=time.time_ns())
        self.camera = settings.camera.info()
        self.renderer = Renderer(self.camera, settings.sensor.model())
        self.noise_rng = np.random.default_rng([settings.seed, 1])
        self.lock = threading.Lock()  # the control queryable runs on Zenoh's threads
        self.rgbd = bus.publisher(RGBD)
        self.state = bus.publisher(STATE)
        self.feedback = bus.publisher(ACTION_FEEDBACK)
        self.results = bus.publisher(ACTION_RESULT)
        self.truth = bus.publisher(SIM_TRUTH)
        self.goals = GoalQueue(bus)
        self.cancels = bus.inbox(ACTION_CANCEL)
        self.seq = 0
        self.published_revision = -1  # truth revision last published
        self.logged_disturbances = 0
        self.pending_results: list[ActionResult] = []  # made on Zenoh's threads, published by the loop
        bus.serve(SIM_CONTROL, self._control)

    # ------------------------------------------------------------------ control queryable
    def _control(self, params: Mapping[str, str]) -> GroundTruth:
        """Zenoh query callback (quick: one change under the lock); an exception becomes the error reply."""
        op = params.get("op", "truth")

        def need(name: str) -> str:
            if not params.get(name):
                raise ValueError(f"op={op} needs the parameter {name!r}")
            return params[name]

        with self.lock:
            if op == "move":
                self.sim.move_object(need("id"), _xyz(params))
            elif op == "remove":
                self.sim.remove_object(need("id"))
            elif op == "add":
                self.sim.add_object(need("label"), params.get("colour", "white"), _xyz(params), params.get("id"))
            elif op == "reset":
                self._reset(params)
            elif op != "truth":
                raise ValueError(f"unknown op {op!r} (truth, move, remove, add, reset)")
            if op != "truth":
                log.info("control: %s", dict(params))
            return self.sim.truth(self.bus.robot)

    def _reset(self, params: Mapping[str, str]) -> None:
        """A fresh episode: the world as written (or another one), a new seed, new disturber rates."""
        known = {f.name for f in msgspec.structs.fields(DisturberSettings)}
        unknown = set(params) - known - {"op", "world", "seed", "start"}
        if unknown:
            raise ValueError(
                f"reset: unknown parameters {sorted(unknown)} (world, seed, start, {', '.join(sorted(known))})"
            )
        rates = {k: float(v) if k != "min_objects" else int(v) for k, v in params.items() if k in known}
        body = self.settings.body
        if "start" in params:
            body = msgspec.structs.replace(body, start=[float(v) for v in params["start"].split(",")])
        settings = msgspec.structs.replace(
            self.settings,
            world=params.get("world", self.settings.world),
            seed=int(params.get("seed", self.settings.seed)),
            disturber=msgspec.convert({**msgspec.to_builtins(self.settings.disturber), **rates}, DisturberSettings),
            body=body,
        )
        world = self.sim.world if settings.world == self.settings.world else load_world(settings.world)
        if self.sim.task is not None:  # the running goal still gets its one result (published by the loop)
            goal_id = self.sim.task.goal.goal_id
            self.pending_results.append(
                ActionResult(
                    goal_id=goal_id,
                    status="aborted",
                    reason="reset",
                    message="the episode was reset",
                    stamp_ns=self.sim.stamp_ns,
                )
            )
        self.sim = Simulation(world, settings, start_ns=self.sim.stamp_ns)
        self.noise_rng = np.random.default_rng([settings.seed, 1])
        self.settings = settings
        self.published_revision = -1
        self.logged_disturbances = 0

    # ------------------------------------------------------------------ loop
    def run(self, stop: threading.Event) -> None:
        s = self.settings
        t0 = time.monotonic()
        steps = 0
        next_frame = next_state = next_truth = next_feedback = t0
        self.published_revision = -1
        log.info("world %s, time scale %.2f, frames at %.1f Hz", self.sim.world.name, s.time_scale, s.frame_rate_hz)
        try:
            while not stop.is_set():
                now = time.monotonic()
                due = int((now - t0) * s.time_scale / s.step_s) - steps
                if due > MAX_CATCH_UP_STEPS:
                    log.warning("simulation fell %d steps behind; slipping the clock", due)
                    t0 += (due - MAX_CATCH_UP_STEPS) * s.step_s / s.time_scale
                    due = MAX_CATCH_UP_STEPS
                with self.lock:
                    for r in self.pending_results:
                        self._publish_result(r)
                    self.pending_results.clear()
                    self._inputs()
                    for _ in range(max(due, 0)):
                        for r in self.sim.step():
                            self._publish_result(r)
                        steps += 1
                    for d in self.sim.disturbances[self.logged_disturbances :]:
                        log.info("people: %s %s%s", d.kind, d.object_id, " (the task's object)" if d.targeted else "")
                    self.logged_disturbances = len(self.sim.disturbances)
                    revision = self.sim.revision
                    if revision != self.published_revision or now >= next_truth:
                        self.truth.put(self.sim.truth(self.bus.robot))
                        self.published_revision = revision
                        next_truth = now + 1.0 / s.truth_rate_hz
                    if now >= next_state:
                        self.state.put(self.sim.state(self.bus.robot))
                        next_state = now + 1.0 / s.state_rate_hz
                    fb = self.sim.feedback() if now >= next_feedback else None
                    if fb is not None:
                        self.feedback.put(fb)
                        next_feedback = now + 1.0 / s.feedback_rate_hz
                    frame_due = now >= next_frame
                    if frame_due:
                        scene = self.sim.scene()
                        T_true = self.sim.T_map_camera()
                        T_reported = self.sim.reported_T_map_camera()
                        stamp_ns = self.sim.stamp_ns
                        rate = self.sim.camera_rate_radps
                if frame_due:
                    next_frame = max(next_frame + 1.0 / s.frame_rate_hz, now)
                    self._publish_frame(scene, T_true, T_reported, stamp_ns, rate)
                wake = min(next_frame, next_state, next_truth, t0 + (steps + 1) * s.step_s / s.time_scale)
                stop.wait(max(0.0, wake - time.monotonic()))
        finally:
            self.goals.close()

    def _inputs(self) -> None:
        for item in self.goals.drain():
            if isinstance(item, BadGoal):
                if item.goal_id is None:
                    log.warning("dropped a goal whose goal_id cannot be read: %s", item.problem)
                    continue
                log.warning("goal %s is malformed: %s", item.goal_id, item.problem)
                self._publish_result(
                    ActionResult(
                        goal_id=item.goal_id,
                        status="failed",
                        reason="invalid_goal",
                        message=item.problem,
                        stamp_ns=self.sim.stamp_ns,
                    )
                )
                continue
            if item.goal_id in self.sim.seen_goals:
                log.warning("goal %s arrived again; ignored (it has or will have its one result)", item.goal_id)
                continue
            log.info("goal %s: %s target=%s label=%s", item.goal_id, item.action, item.target, item.label)
            for r in self.sim.submit(item):
                self._publish_result(r)
        while (cancel := self.cancels.get(timeout=0)) is not None:
            for r in self.sim.cancel(cancel.goal_id):
                self._publish_result(r)

    def _publish_result(self, r: ActionResult) -> None:
        log.info("result %s: %s %s %s", r.goal_id, r.status, r.reason, r.message)
        self.results.put(r)

    def _publish_frame(self, scene: Scene, T_true: F64, T_reported: F64, stamp_ns: int, rate: float) -> None:
        s = self.settings
        sensor = self.renderer.sensor
        if s.sensor.motion_blur and rate > 0:
            sensor = replace(sensor, motion_blur_px=rate * s.sensor.exposure_s * self.camera.fx)
        r = self.renderer.render(scene, T_true, noise=s.sensor.noise, rng=self.noise_rng, sensor=sensor)
        frame = RGBDFrame(
            robot=self.bus.robot,
            seq=self.seq,
            stamp_ns=stamp_ns,
            camera=self.camera,
            T_map_camera=pose_to_list(T_reported),
            rgb_encoding=s.rgb_encoding,
            rgb=encode_rgb(r.rgb, s.rgb_encoding),
            depth_encoding="16UC1",
            depth=encode_depth_16uc1(r.depth_m),
        )
        self.rgbd.put(frame)
        self.seq += 1


def _xyz(params: Mapping[str, str]) -> tuple[float, float, float] | None:
    if "x" not in params:
        return None
    if "y" not in params:
        raise ValueError("a position needs x and y (z defaults to 0)")
    xyz = (float(params["x"]), float(params["y"]), float(params.get("z", "0")))
    if not all(math.isfinite(v) for v in xyz):
        raise ValueError(f"position {xyz} is not finite")
    return xyz
