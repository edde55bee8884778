"""The simulated robot and its world, stepped in simulated time (pure: no transport, no wall clock).

:class:`Simulation` owns the object states, the robot's pose and the running action. The bridge
feeds it goals and cancels and calls :meth:`Simulation.step` at a fixed simulated step; every
result, feedback and ground-truth change comes out of these calls, so a run is deterministic for
a seed and a sequence of goals submitted at the same steps.

Action results (``reason`` of a failed result):

- navigate: succeeds when the base reaches the target x, y (moved to the nearest free spot within
  ``goal_tolerance_m`` when it is in collision) and turns to ``yaw`` if given; ``no_path``.
- look_at: turns the base and tilts the head towards the target point.
- pick: succeeds when an object of the hinted label lies within ``grasp_tolerance_m`` (3-D, bounding-box
  centre) of the target and within ``arm_reach_m`` (horizontal) of the base; ``out_of_reach`` (target or
  object beyond reach), ``no_object_at_target``, ``hands_full``.
- place: a support surface within 0.15 m of the target height under the target, or the floor when the
  target z < 0.1 m; ``not_holding``, ``out_of_reach``, ``no_support``.
- handover: the user stands within ``handover_distance_m`` of the base; ``not_holding``, ``user_not_reachable``.
- any: ``invalid_goal``, ``busy`` (another goal is running), ``timeout``; a cancel gives status ``aborted``
  with reason ``cancelled``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from services.robotsim.disturber import Disturbance, Disturber
from services.robotsim.navigation import OccupancyGrid, path_length
from services.robotsim.robot import (
    Odometry,
    RobotPose,
    T_map_base,
    T_map_camera,
    head_angles_to,
    wrap,
)
from services.robotsim.scene import Distractor, ObjectState, Scene, SceneBuilder, objects_from_world
from services.robotsim.settings import SimSettings
from services.robotsim.shapes import COLOUR_RGB, PERSON_PARTS, object_centre_height, object_extent
from shared.geometry import F64, pose_to_list
from shared.messages import (
    ActionFeedback,
    ActionGoal,
    ActionResult,
    ActionStatus,
    GroundTruth,
    RobotState,
    TruthObject,
)
from shared.vocabulary import COLOURS, OBJECT_CLASSES
from shared.world import World

NS = 1_000_000_000
HAND_HEIGHT_M = 1.0
FLOOR_PLACE_MAX_Z_M = 0.1
SUPPORT_Z_TOLERANCE_M = 0.15


class SimError(ValueError):
    """A disturbance API call that names an unknown object or class."""


@dataclass
class _Task:
    goal: ActionGoal
    started_s: float
    deadline_s: float
    phase: str
    progress: float = 0.0
    path: list[tuple[float, float]] = field(default_factory=list)
    total_m: float = 0.0
    travelled_m: float = 0.0
    final_yaw: float | None = None
    target_tilt: float | None = None
    done_at_s: float = 0.0


class Simulation:
    """A world, a robot, people who move things; step with :meth:`step` (not thread-safe)."""

    def __init__(self, world: World, settings: SimSettings, start_ns: int = 0) -> None:
        self.world = world
        self.settings = settings
        self.robot_settings = settings.body
        self.camera_height_m = settings.camera.height_m
        self.start_ns = start_ns
        self.now_s = 0.0
        seeds = np.random.SeedSequence(settings.seed).spawn(3)
        self._place_rng = np.random.default_rng(seeds[0])
        self.disturber = Disturber(settings.disturber.rates(), np.random.default_rng(seeds[1]))
        self.odometry = Odometry(
            np.random.default_rng(seeds[2]), self.robot_settings.drift_m_per_m, self.robot_settings.drift_rad_per_m
        )
        start = self.robot_settings.start or world.robot.pose
        self.pose = RobotPose(float(start[0]), float(start[1]), math.radians(float(start[2])))
        self.pose = self.pose.with_head(tilt=math.radians(settings.camera.tilt_deg))
        self.objects: dict[str, ObjectState] = {o.id: o for o in objects_from_world(world)}
        self.holder: dict[str, str] = {}  # object id -> "robot" | "user"
        self.grid = OccupancyGrid(world, self.robot_settings.radius_m)
        self.builder = SceneBuilder(world)
        ux, uy = world.user.position
        self._user_figure = Distractor(PERSON_PARTS, COLOUR_RGB["green"], (ux, uy, 0.0))
        self.bystanders: list[tuple[Distractor, float]] = []  # people standing in front of furniture, until (s)
        self._people = 0  # bumps when a bystander comes or goes (the scene is rebuilt)
        self.supports = world.supports()
        self.task: _Task | None = None
        self.task_target: tuple[float, float] | None = None  # latest pick/navigate target
        self.revision = 0  # bumps on every ground-truth change of the objects
        self.disturbances: list[Disturbance] = []  # every disturbance so far, in order
        self.camera_rate_radps = 0.0  # how fast the camera turned in the last step
        self._scene: tuple[tuple[int, int], Scene] | None = None
        self._added = 0
        self.seen_goals: set[str] = set()

    # ------------------------------------------------------------------ clock and views
    @property
    def stamp_ns(self) -> int:
        return self.start_ns + round(self.now_s * NS)

    @property
    def busy(self) -> bool:
        return self.task is not None

    @property
    def holding(self) -> str | None:
        """Id of the object in the gripper, if any."""
        return next((oid for oid, who in self.holder.items() if who == "robot"), None)

    def T_map_base(self) -> F64:
        """True base pose."""
        return T_map_base(self.pose)

    def T_map_camera(self) -> F64:
        """True camera pose (what the renderer uses)."""
        return T_map_camera(self.pose, self.camera_height_m)

    def reported_T_map_base(self) -> F64:
        """Base pose as the robot reports it (with odometry drift)."""
        return T_map_base(self.odometry.believed(self.pose))

    def reported_T_map_camera(self) -> F64:
        return T_map_camera(self.odometry.believed(self.pose), self.camera_height_m)

    def scene(self) -> Scene:
        """The scene as it is now (rebuilt only after a change)."""
        if self._scene is None or self._scene[0] != (self.revision, self._people):
            objects = [o for o in self.objects.values() if o.id not in self.holder]
            people = [self._user_figure, *(figure for figure, _ in self.bystanders)]
            self._scene = ((self.revision, self._people), self.builder.build(objects, people))
        return self._scene[1]

    def object_position(self, o: ObjectState) -> list[float]:
        """Map-frame centre of an object's bounding box (in the hand while held)."""
        who = self.holder.get(o.id)
        if who == "robot":
            c, s = math.cos(self.pose.yaw), math.sin(self.pose.yaw)
            return [self.pose.x + 0.35 * c, self.pose.y + 0.35 * s, HAND_HEIGHT_M]
        if who == "user":
            return [self.world.user.position[0], self.world.user.position[1], HAND_HEIGHT_M]
        return [o.base[0], o.base[1], o.base[2] + object_centre_height(o.label)]

    def truth(self, robot: str = "") -> GroundTruth:
        objects = []
        for o in self.objects.values():
            pos = self.object_position(o)
            ex, ey, ez = object_extent(o.label)
            c, s = abs(math.cos(o.yaw)), abs(math.sin(o.yaw))
            attributes = {"colour": o.colour}
            if self.holder.get(o.id) == "user":
                attributes["holder"] = "user"
            objects.append(
                TruthObject(
                    id=o.id,
                    label=o.label,
                    position=pos,
                    extent=[c * ex + s * ey, s * ex + c * ey, ez],
                    room=self.world.room_of(pos[:2]),
                    held=self.holder.get(o.id) == "robot",
                    attributes=attributes,
                )
            )
        return GroundTruth(
            stamp_ns=self.stamp_ns, objects=objects, T_map_base=pose_to_list(self.T_map_base()), robot=robot
        )

    def state(self, robot: str) -> RobotState:
        held = self.holding
        return RobotState(
            robot=robot,
            stamp_ns=self.stamp_ns,
            T_map_base=pose_to_list(self.reported_T_map_base()),
            holding=self.objects[held].label if held else None,
            busy=self.busy,
            T_map_camera=pose_to_list(self.reported_T_map_camera()),
        )

    def feedback(self) -> ActionFeedback | None:
        """Progress of the running goal, or None when idle."""
        if self.task is None:
            return None
        return ActionFeedback(
            goal_id=self.task.goal.goal_id,
            stamp_ns=self.stamp_ns,
            progress=float(np.clip(self.task.progress, 0.0, 1.0)),
            phase=self.task.phase,
            T_map_base=pose_to_list(self.reported_T_map_base()),
        )

    # ------------------------------------------------------------------ disturbance API
    def movable_objects(self) -> list[tuple[str, tuple[float, float, float]]]:
        """Objects a person may take: not in anybody's hands."""
        return [(o.id, o.base) for o in self.objects.values() if o.id not in self.holder]

    def current_task_target(self) -> tuple[float, float] | None:
        return self.task_target

    def in_view(self, point: tuple[float, float, float]) -> bool:
        """Whether a map-frame point lies in the camera's field of view and range (occlusion not checked)."""
        T = self.T_map_camera()
        p = T[:3, :3].T @ (np.asarray(point, dtype=np.float64) - T[:3, 3])  # optical frame: z forward
        cam, sensor = self.settings.camera, self.settings.sensor
        if not 0.1 < p[2] <= sensor.max_range_m:
            return False
        return bool(abs(p[0] / p[2]) * cam.fx <= cam.width / 2 and abs(p[1] / p[2]) * cam.fy <= cam.height / 2)

    def furniture_ids(self) -> list[str]:
        """Furniture with a surface things stand on: where a person may come to stand in front of."""
        return sorted({sup.furniture for sup in self.supports})

    def stand_in_front(self, furniture: str, until_s: float) -> tuple[float, float] | None:
        """A person stands on free floor 0.35 m off the side of ``furniture``'s surface that faces the robot,
        until ``until_s``; returns where (None: no free side)."""
        sides = []
        for sup in (x for x in self.supports if x.furniture == furniture):
            hu, hv = sup.half[0] + 0.35, sup.half[1] + 0.35
            sides += [sup.to_map([u, v]) for u, v in ((hu, 0.0), (-hu, 0.0), (0.0, hv), (0.0, -hv))]
        free = [xy for xy in sides if self.grid.is_free(xy)]
        if not free:
            return None
        x, y = min(free, key=lambda xy: math.hypot(xy[0] - self.pose.x, xy[1] - self.pose.y))
        facing = math.atan2(self.pose.y - y, self.pose.x - x)
        figure = Distractor(PERSON_PARTS, COLOUR_RGB["blue"], (float(x), float(y), 0.0), facing)
        self.bystanders.append((figure, until_s))
        self._people += 1
        return float(x), float(y)

    def move_object(
        self, object_id: str, base: tuple[float, float, float] | None = None, yaw: float | None = None
    ) -> tuple[float, float, float]:
        """Put an object at map-frame ``base`` (centre of its base) or on a random support; returns where."""
        o = self._object(object_id)
        if object_id in self.holder:
            del self.holder[object_id]
        where = base if base is not None else self._random_place(o.label)
        self.objects[object_id] = o.moved(where, yaw)
        self.revision += 1
        return self.objects[object_id].base

    def remove_object(self, object_id: str) -> None:
        self._object(object_id)
        del self.objects[object_id]
        self.holder.pop(object_id, None)
        self.revision += 1

    def add_object(
        self, label: str, colour: str, base: tuple[float, float, float] | None = None, object_id: str | None = None
    ) -> str:
        """Add a new object (on a random support unless ``base`` is given); returns its id."""
        if label not in OBJECT_CLASSES:
            raise SimError(f"label {label!r} is not an object class (one of {list(OBJECT_CLASSES)})")
        if colour not in COLOURS:
            raise SimError(f"colour {colour!r} is not one of {list(COLOURS)}")
        if object_id is None:
            self._added += 1
            object_id = f"added_{self._added}_{label}"
        if object_id in self.objects:
            raise SimError(f"object {object_id!r} already exists")
        where = base if base is not None else self._random_place(label)
        self.objects[object_id] = ObjectState(
            object_id, label, colour, (float(where[0]), float(where[1]), float(where[2]))
        )
        self.revision += 1
        return object_id

    def _object(self, object_id: str) -> ObjectState:
        if object_id not in self.objects:
            raise SimError(f"no object {object_id!r} (objects: {sorted(self.objects)})")
        return self.objects[object_id]

    def _random_place(self, label: str) -> tuple[float, float, float]:
        ex, ey, _ = object_extent(label)
        margin = max(ex, ey) / 2
        rng = self._place_rng
        for _ in range(20 if self.supports else 0):
            s = self.supports[int(rng.integers(len(self.supports)))]
            hu, hv = s.half[0] - margin, s.half[1] - margin
            if hu <= 0 or hv <= 0:
                continue
            xy = s.to_map(rng.uniform([-hu, -hv], [hu, hv]))
            crowded = any(
                abs(o.base[2] - s.centre[2]) < 0.02 and math.hypot(o.base[0] - xy[0], o.base[1] - xy[1]) < 0.12
                for o in self.objects.values()
            )
            if not crowded:
                return (float(xy[0]), float(xy[1]), float(s.centre[2]))
        # no room on any surface: somewhere on the floor where the robot could stand
        rows, cols = np.nonzero(self.grid.free)
        k = int(rng.integers(len(rows)))
        x, y = self.grid.centre(int(cols[k]), int(rows[k]))
        return (x, y, 0.0)

    def apply(self, d: Disturbance) -> None:
        """Carry out one disturbance (from the disturber or a test); it is kept in ``disturbances``."""
        if d.kind == "move" and d.object_id is not None:
            self.move_object(d.object_id)
        elif d.kind == "remove" and d.object_id is not None:
            self.remove_object(d.object_id)
        elif d.kind == "add" and d.label is not None and d.colour is not None:
            d = replace(d, object_id=self.add_object(d.label, d.colour))
        elif d.kind == "stand" and d.object_id is not None:
            self.stand_in_front(d.object_id, self.now_s + self.disturber.rates.stand_s)
        self.disturbances.append(d)

    # ------------------------------------------------------------------ goals
    def submit(self, goal: ActionGoal) -> list[ActionResult]:
        """Start a goal; returns its result at once when it is refused (busy, invalid), else [].

        A goal id seen before (a re-delivered goal) is ignored: every goal gets exactly one result.
        """
        if goal.goal_id in self.seen_goals:
            return []
        self.seen_goals.add(goal.goal_id)
        if self.task is not None:
            return [self._result(goal.goal_id, "failed", "busy", f"goal {self.task.goal.goal_id} is running")]
        problem = self._check(goal)
        if problem:
            return [self._result(goal.goal_id, "failed", "invalid_goal", problem)]
        t = goal.target
        task = _Task(goal, self.now_s, self.now_s + goal.timeout_s, "starting")
        rs = self.robot_settings
        if goal.action == "navigate" and t is not None:
            self.task_target = (t.x, t.y)
            goal_xy = self.grid.nearest_free((t.x, t.y), rs.goal_tolerance_m)
            start = self.pose.xy if self.grid.is_free(self.pose.xy) else self.grid.nearest_free(self.pose.xy, 1.0)
            path = self.grid.plan(start, goal_xy) if goal_xy is not None and start is not None else None
            if path is None:
                return [self._result(goal.goal_id, "failed", "no_path", f"no free path to ({t.x:.2f}, {t.y:.2f})")]
            if start != self.pose.xy:
                path = [self.pose.xy, *path]
            task.path, task.total_m, task.final_yaw, task.phase = path, path_length(path), t.yaw, "moving"
        elif goal.action == "look_at" and t is not None:
            yaw, tilt = head_angles_to(self.pose, (t.x, t.y, t.z), self.camera_height_m)
            task.final_yaw, task.target_tilt, task.phase = yaw, tilt, "turning"
        elif goal.action == "pick" and t is not None:
            self.task_target = (t.x, t.y)
            if self.holding is not None:
                return [self._result(goal.goal_id, "failed", "hands_full", f"already holding {self.holding}")]
            if math.hypot(t.x - self.pose.x, t.y - self.pose.y) > rs.arm_reach_m:
                return [self._out_of_reach(goal, t.x, t.y)]
            task.done_at_s, task.phase = self.now_s + rs.pick_duration_s, "reaching"
        elif goal.action == "place" and t is not None:
            if self.holding is None:
                return [self._result(goal.goal_id, "failed", "not_holding", "the gripper is empty")]
            if math.hypot(t.x - self.pose.x, t.y - self.pose.y) > rs.arm_reach_m:
                return [self._out_of_reach(goal, t.x, t.y)]
            task.done_at_s, task.phase = self.now_s + rs.place_duration_s, "reaching"
        elif goal.action == "handover":
            if self.holding is None:
                return [self._result(goal.goal_id, "failed", "not_holding", "the gripper is empty")]
            task.done_at_s, task.phase = self.now_s + rs.handover_duration_s, "offering"
        self.task = task
        return []

    def cancel(self, goal_id: str) -> list[ActionResult]:
        """Stop the running goal if it is ``goal_id``; its result is aborted/cancelled."""
        if self.task is None or self.task.goal.goal_id != goal_id:
            return []
        self.task = None
        return [self._result(goal_id, "aborted", "cancelled", "cancelled by request")]

    def _check(self, goal: ActionGoal) -> str:
        if not goal.goal_id:
            return "goal_id is empty"
        if goal.action in ("navigate", "look_at", "pick", "place") and goal.target is None:
            return f"{goal.action} needs a target"
        if goal.action == "pick" and goal.label is not None and goal.label not in OBJECT_CLASSES:
            return f"label {goal.label!r} is no object class the robot can pick (one of {list(OBJECT_CLASSES)})"
        return ""

    def _result(self, goal_id: str, status: ActionStatus, reason: str = "", message: str = "") -> ActionResult:
        return ActionResult(goal_id=goal_id, status=status, reason=reason, message=message, stamp_ns=self.stamp_ns)

    def _out_of_reach(self, goal: ActionGoal, x: float, y: float) -> ActionResult:
        d = math.hypot(x - self.pose.x, y - self.pose.y)
        return self._result(
            goal.goal_id,
            "failed",
            "out_of_reach",
            f"({x:.2f}, {y:.2f}) is {d:.2f} m from the base, reach is {self.robot_settings.arm_reach_m:.2f} m",
        )

    # ------------------------------------------------------------------ stepping
    def step(self) -> list[ActionResult]:
        """Advance simulated time by one step: the running action, then the people; returns finished goals."""
        dt = self.settings.step_s
        before = T_map_camera(self.pose, self.camera_height_m)
        results: list[ActionResult] = []
        if self.task is not None:
            done = self._advance(self.task, dt)
            if done is None and self.now_s + dt >= self.task.deadline_s:
                done = self._result(
                    self.task.goal.goal_id, "failed", "timeout", f"not done in {self.task.goal.timeout_s} s"
                )
            if done is not None:
                self.task = None
                results.append(done)
        self.now_s += dt
        if any(until <= self.now_s for _, until in self.bystanders):
            self.bystanders = [(f, until) for f, until in self.bystanders if until > self.now_s]
            self._people += 1
        for d in self.disturber.step(self.now_s, dt, self):
            self.apply(d)
        after = T_map_camera(self.pose, self.camera_height_m)
        cos_angle = np.clip((np.trace(before[:3, :3].T @ after[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
        self.camera_rate_radps = float(math.acos(cos_angle)) / dt
        return results

    def _turn_towards(self, yaw: float, dt: float) -> bool:
        """Turn the base towards ``yaw`` at the turn speed; True once there."""
        err = wrap(yaw - self.pose.yaw)
        step = self.robot_settings.turn_speed_radps * dt
        if abs(err) <= step:
            self.pose = RobotPose(self.pose.x, self.pose.y, wrap(yaw), self.pose.pan, self.pose.tilt)
            return True
        self.pose = RobotPose(
            self.pose.x, self.pose.y, wrap(self.pose.yaw + math.copysign(step, err)), self.pose.pan, self.pose.tilt
        )
        return False

    def _advance(self, task: _Task, dt: float) -> ActionResult | None:
        action = task.goal.action
        if action == "navigate":
            return self._advance_navigate(task, dt)
        if action == "look_at":
            turned = task.final_yaw is None or self._turn_towards(task.final_yaw, dt)
            tilt_err = (task.target_tilt or 0.0) - self.pose.tilt
            tilt_step = self.robot_settings.head_speed_radps * dt
            tilt = self.pose.tilt + float(np.clip(tilt_err, -tilt_step, tilt_step))
            self.pose = self.pose.with_head(pan=0.0, tilt=tilt)
            task.progress = 0.5 * turned + 0.5 * (abs(tilt_err) <= tilt_step)
            if turned and abs(tilt_err) <= tilt_step:
                return self._result(task.goal.goal_id, "succeeded", "", "looking at the target")
            return None
        # timed manipulation skills
        total = max(task.done_at_s - task.started_s, 1e-9)
        task.progress = (self.now_s + dt - task.started_s) / total
        if action in ("pick", "place"):
            task.phase = "reaching" if task.progress < 0.5 else ("grasping" if action == "pick" else "releasing")
        if self.now_s + dt < task.done_at_s - 1e-9:
            return None
        if action == "pick":
            return self._finish_pick(task)
        if action == "place":
            return self._finish_place(task)
        return self._finish_handover(task)

    def _advance_navigate(self, task: _Task, dt: float) -> ActionResult | None:
        rs = self.robot_settings
        budget = rs.nav_speed_mps * dt
        while len(task.path) > 1:
            nxt = task.path[1]
            dx, dy = nxt[0] - self.pose.x, nxt[1] - self.pose.y
            dist = math.hypot(dx, dy)
            if dist < 1e-6:
                task.path.pop(0)
                continue
            heading = math.atan2(dy, dx)
            if abs(wrap(heading - self.pose.yaw)) > 0.15:
                task.phase = "turning"
                self._turn_towards(heading, dt)
                return None
            task.phase = "moving"
            step = min(budget, dist)
            x, y = self.pose.x + dx / dist * step, self.pose.y + dy / dist * step
            self.pose = RobotPose(x, y, heading, self.pose.pan, self.pose.tilt)
            self.odometry.moved(step)
            task.travelled_m += step
            task.progress = task.travelled_m / max(task.total_m, 1e-9)
            budget -= step
            if step >= dist - 1e-9:
                task.path.pop(0)
            if budget <= 1e-9:
                return None
        if task.final_yaw is not None and not self._turn_towards(task.final_yaw, dt):
            task.phase = "turning"
            return None
        task.progress = 1.0
        return self._result(task.goal.goal_id, "succeeded", "", f"at ({self.pose.x:.2f}, {self.pose.y:.2f})")

    def _finish_pick(self, task: _Task) -> ActionResult:
        goal, t = task.goal, task.goal.target
        assert t is not None
        rs = self.robot_settings
        best: tuple[float, ObjectState] | None = None
        for o in self.objects.values():
            if o.id in self.holder or (goal.label is not None and o.label != goal.label):
                continue
            p = self.object_position(o)
            d = math.dist(p, (t.x, t.y, t.z))
            if d <= rs.grasp_tolerance_m and (best is None or d < best[0]):
                best = (d, o)
        what = goal.label or "object"
        if best is None:
            where = f"({t.x:.2f}, {t.y:.2f}, {t.z:.2f})"
            message = f"no {what} within {rs.grasp_tolerance_m:.2f} m of {where}"
            return self._result(goal.goal_id, "failed", "no_object_at_target", message)
        o = best[1]
        p = self.object_position(o)
        if math.hypot(p[0] - self.pose.x, p[1] - self.pose.y) > rs.arm_reach_m:
            return self._out_of_reach(goal, p[0], p[1])
        self.holder[o.id] = "robot"
        self.revision += 1
        return self._result(goal.goal_id, "succeeded", "", f"holding {o.label} {o.id}")

    def _finish_place(self, task: _Task) -> ActionResult:
        goal, t = task.goal, task.goal.target
        assert t is not None
        held = self.holding
        if held is None:
            return self._result(goal.goal_id, "failed", "not_holding", "the gripper is empty")
        z: float | None = None
        for s in self.supports:
            near = abs(s.centre[2] - t.z) <= SUPPORT_Z_TOLERANCE_M and bool(s.contains([t.x, t.y], 0.02))
            if near and (z is None or abs(s.centre[2] - t.z) < abs(z - t.z)):
                z = s.centre[2]
        if z is None and t.z < FLOOR_PLACE_MAX_Z_M and self.world.room_of([t.x, t.y]) is not None:
            on_furniture = any(bool(s.contains([t.x, t.y])) for s in self.supports)
            z = None if on_furniture else 0.0
        if z is None:
            return self._result(
                goal.goal_id, "failed", "no_support", f"no surface to place on at ({t.x:.2f}, {t.y:.2f}, {t.z:.2f})"
            )
        del self.holder[held]
        self.objects[held] = self.objects[held].moved((t.x, t.y, z), self.pose.yaw)
        self.revision += 1
        return self._result(goal.goal_id, "succeeded", "", f"placed {held} at ({t.x:.2f}, {t.y:.2f}, {z:.2f})")

    def _finish_handover(self, task: _Task) -> ActionResult:
        goal = task.goal
        held = self.holding
        if held is None:
            return self._result(goal.goal_id, "failed", "not_holding", "the gripper is empty")
        ux, uy = self.world.user.position
        d = math.hypot(ux - self.pose.x, uy - self.pose.y)
        if d > self.robot_settings.handover_distance_m:
            return self._result(
                goal.goal_id,
                "failed",
                "user_not_reachable",
                f"{self.world.user.name} is {d:.2f} m away (at most {self.robot_settings.handover_distance_m:.2f} m)",
            )
        self.holder[held] = "user"
        self.revision += 1
        return self._result(goal.goal_id, "succeeded", "", f"{self.world.user.name} has {held}")
