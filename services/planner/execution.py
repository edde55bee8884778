"""Skill execution: one step of a task as a robot goal, sent, followed to its result, and its effect recorded."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping

import msgspec

from services.planner.executor_config import ExecutorConfig
from services.planner.explainer import Failure
from services.planner.gripper import Gripper
from services.planner.inbox import Inbox
from services.planner.map_reader import MapReader
from services.planner.mapview import MapView
from services.planner.monitoring import WATCHED_SKILLS, Watch, moved_since_approach
from services.planner.ports import MapUnavailable, RobotLink
from services.planner.skill_planner import SkillPlanner, SkillPlanningError
from services.planner.task_memory import TaskMemory
from services.planner.tasks import StepRecord, TaskBook, TaskRecord
from shared.messages import ActionFeedback, ActionGoal, ActionResult, MapObject, RobotState, Target

ARRIVED_M = 0.3  # a navigate goal counts as reached when the base is this close (restart check)


class Stopped(Exception):
    """The planner is shutting down mid-goal: leave the task as it is, a restart resumes it."""


class StepRunner:
    """Runs one step at a time for the executor's worker thread (every call blocks until the step ends)."""

    def __init__(
        self,
        book: TaskBook,
        skills: SkillPlanner,
        robot: RobotLink,
        inbox: Inbox,
        gripper: Gripper,
        memory: TaskMemory,
        maps: MapReader,
        config: ExecutorConfig,
        clock: Callable[[], int],
        landmarks: Mapping[str, MapObject],
        stopped: Callable[[], bool],
    ) -> None:
        self.book = book
        self.skills = skills
        self.robot = robot
        self.inbox = inbox
        self.gripper = gripper
        self.memory = memory
        self.maps = maps
        self.config = config
        self._clock = clock
        self.landmarks = landmarks  # known furniture (world file) a search may visit
        self._stopped = stopped
        self.goals_sent = 0

    def run(self, task: TaskRecord, step: StepRecord) -> Failure | None:
        """Send the step's goal and follow it; None when it succeeded, else the failure (already recorded)."""
        now = self._clock()
        try:
            view = self.maps.view()
        except MapUnavailable as e:
            return self.fail(task, step, Failure("map_unavailable", str(e), step.to_step(), None, now))
        self.memory.started_map_ns.setdefault(task.id, view.now_ns)
        if task.searching and step.target not in view.objects and step.target in self.landmarks:
            view = _with_object(view, self.landmarks[step.target])
        state = self.inbox.robot_state()
        robot_xy = None if state is None else (state.T_map_base[3], state.T_map_base[7])
        held = self.gripper.sync(view, state)
        holding_label = view.objects[held].label if held in view.objects else None
        if holding_label is None and state is not None:
            holding_label = state.holding
        goal_id = f"{task.id}-p{step.plan}-s{step.index}"
        approached = self.memory.approached.get(step.target)
        moved = moved_since_approach(step.to_step(), view, approached, self.config.moved_tolerance_m, self._clock())
        if moved is not None:
            return self.fail(task, step, moved)
        try:
            avoid = self.memory.avoid.get(step.target, []) if step.skill == "GOTO" else []
            look = task.searching and step.skill == "GOTO"  # a search plan's GOTOs are only to look
            goal = self.skills.goal(step.to_step(), view, goal_id, robot_xy, holding_label, now, avoid, look)
        except SkillPlanningError as e:
            return self.fail(task, step, Failure(e.reason, str(e), step.to_step(), None, now))
        watch = None
        if step.skill in WATCHED_SKILLS and step.target in view.objects:
            position = list(view.objects[step.target].position)
            watch = Watch(step.target, position, step.skill, self.config.moved_tolerance_m)
            if step.skill == "GOTO":
                self.memory.approached[step.target] = position

        def activate(t: TaskRecord) -> str:
            s = _find(t, step)
            s.status, s.goal, s.started_ns = "active", goal, now
            return f"step {step.index + 1} {step.skill} {step.target}: sent {goal.action} goal {goal_id}"

        self.book.update(task.id, activate, kind="step")  # persisted before sending: a restart knows it may run
        with self.inbox.cond:
            self.inbox.watch = watch
            self.inbox.look_mark = self.inbox.events_seen
        self.robot.send_goal(goal)
        self.goals_sent += 1
        return self.follow(task, step, goal)

    def follow(self, task: TaskRecord, step: StepRecord, goal: ActionGoal) -> Failure | None:
        """Block until the goal's result, a map alert, a cancel, or the goal's timeout."""
        deadline = time.monotonic() + goal.timeout_s + self.config.result_grace_s
        last_progress = -1.0
        inbox = self.inbox
        try:
            while True:
                with inbox.cond:
                    result = inbox.results.pop(goal.goal_id, None)
                    alert = inbox.watch.alert if inbox.watch else None
                    feedback = inbox.feedback
                    if result is None and alert is None:
                        inbox.cond.wait(0.1)
                if self._stopped():
                    raise Stopped
                if result is not None:
                    return self.finish(task, step, goal, result)
                if alert is not None:
                    self.robot.cancel_goal(goal.goal_id)
                    self._drain_result(goal.goal_id)
                    failure = Failure(alert.reason, alert.message, step.to_step(), goal, alert.stamp_ns)
                    return self.fail(task, step, failure, goal)
                current = self.book.get(task.id)
                if current is not None and current.cancel_requested:
                    self.robot.cancel_goal(goal.goal_id)
                    self._drain_result(goal.goal_id)
                    return self.fail(
                        task, step, Failure("cancelled", "cancelled by the user", step.to_step(), goal, self._clock())
                    )
                if (
                    feedback is not None
                    and feedback.goal_id == goal.goal_id
                    and feedback.progress - last_progress >= 0.1
                ):
                    last_progress = feedback.progress
                    self._record_progress(task, step, feedback)
                if time.monotonic() > deadline:
                    self.robot.cancel_goal(goal.goal_id)
                    return self.fail(
                        task,
                        step,
                        Failure("timeout", f"no result within {goal.timeout_s:.0f} s", step.to_step(), goal,
                                self._clock()),
                    )  # fmt: skip
        finally:
            with inbox.cond:
                inbox.watch = None

    def resume(self, task: TaskRecord, step: StepRecord) -> Failure | None:
        """A step that was active when the planner stopped: never re-send it; find out how it ended."""
        goal = step.goal
        if goal is None:
            return self.run(task, step)
        self.book.log(task.id, "log", f"resuming: goal {goal.goal_id} may have run while the planner was down")
        deadline = time.monotonic() + self.config.reconcile_s
        inbox = self.inbox
        with inbox.cond:
            while goal.goal_id not in inbox.results and inbox.state is None and time.monotonic() < deadline:
                if self._stopped():
                    raise Stopped
                inbox.cond.wait(0.1)
            state = inbox.state
            result = inbox.results.pop(goal.goal_id, None)
        if result is not None:
            return self.finish(task, step, goal, result)
        if state is not None and state.busy:
            return self.follow(task, step, goal)
        if state is not None and effect_holds(goal, state):
            self.book.log(task.id, "log", f"goal {goal.goal_id} finished while the planner was down (robot state)")
            return self.finish(
                task, step, goal, ActionResult(goal_id=goal.goal_id, status="succeeded", message="confirmed from state")
            )
        why = "the robot reports no state" if state is None else "the robot's state does not show its effect"
        return self.fail(task, step, Failure("interrupted", why, step.to_step(), goal, self._clock()))

    def finish(self, task: TaskRecord, step: StepRecord, goal: ActionGoal, result: ActionResult) -> Failure | None:
        if result.status != "succeeded":
            return self.fail(
                task, step, Failure(result.reason or result.status, result.message, step.to_step(), goal, self._clock())
            )
        if step.skill == "PICK":
            self.gripper.set(step.target)
        elif step.skill in ("PLACE", "HANDOVER"):
            self.gripper.set(None)
        if step.skill == "LOOK_AT":
            self.book.log(task.id, "log", f"looked at {step.target}; waiting for the map to report it")
            self._settle(step.target, search=task.searching)
            if task.searching:
                self._glance(task, step, goal)

        def done(t: TaskRecord) -> str:
            s = _find(t, step)
            s.status, s.progress, s.finished_ns = "succeeded", 1.0, self._clock()
            s.reason, s.message = "", result.message
            return f"step {step.index + 1} {step.skill} {step.target} succeeded"

        self.book.update(task.id, done, kind="step")
        return None

    def fail(self, task: TaskRecord, step: StepRecord, failure: Failure, goal: ActionGoal | None = None) -> Failure:
        """Record ``failure`` on the step (cancelled or failed) and return it."""
        status = "cancelled" if failure.reason == "cancelled" else "failed"

        def failed(t: TaskRecord) -> str:
            s = _find(t, step)
            s.status, s.reason, s.message, s.finished_ns = status, failure.reason, failure.message, self._clock()  # type: ignore[assignment]
            if goal is not None and s.goal is None:
                s.goal = goal
            return f"step {step.index + 1} {step.skill} {step.target} {status}: {failure.reason} {failure.message}"

        self.book.update(task.id, failed, kind="step")
        return failure

    def _drain_result(self, goal_id: str) -> None:
        """After a cancel, wait briefly for the robot's last word on the goal so it does not linger."""
        deadline = time.monotonic() + self.config.result_grace_s
        inbox = self.inbox
        with inbox.cond:
            while goal_id not in inbox.results and time.monotonic() < deadline and not self._stopped():
                inbox.cond.wait(0.1)
            inbox.results.pop(goal_id, None)

    def _settle(self, object_id: str, search: bool) -> None:
        """After a look, give the map time to see what the look saw (the next goal, or the search's next
        plan, is computed from the map): until ``look_frames`` Detections have arrived since the look
        ended, at most ``look_settle_s``. A look at one object also ends when the map reports it again;
        a search's look at a piece of furniture waits for the frames, which a new object needs to be
        confirmed. The count is of Detections received, not stamped, so it needs no shared clock; the
        first one or two may still be of frames taken during the look (perception's pipeline)."""
        deadline = time.monotonic() + self.config.look_settle_s
        frames = self.config.look_frames
        inbox = self.inbox
        with inbox.cond:
            mark = inbox.frames_seen

            def settled() -> bool:
                if not search and inbox.last_event_of.get(object_id, -1) > inbox.look_mark:
                    return True
                return frames > 0 and inbox.frames_seen - mark >= frames

            while not settled() and not self._stopped():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                inbox.cond.wait(min(remaining, 0.1))

    def _glance(self, task: TaskRecord, step: StepRecord, goal: ActionGoal) -> None:
        """A search's second view of the place it just looked at, the head turned by ``glance_deg``. Whether
        the model detects a small object changes with the view: in bench/look.py two views of two frames
        each confirmed 6 objects of 131 in sight that one view of three frames missed, and lost 1 (58 % ->
        62 %). It costs a head turn and ``look_frames`` more frames. A glance that fails is let go."""
        pan, tilt = (math.radians(a) for a in self.config.glance_deg)
        state = self.inbox.robot_state()
        if (pan == 0 and tilt == 0) or state is None or goal.target is None:
            return
        target = glance_target(goal.target, (state.T_map_base[3], state.T_map_base[7]),
                               self.config.camera_height_m, pan, tilt)  # fmt: skip
        glance = msgspec.structs.replace(goal, goal_id=goal.goal_id + "-glance", target=target, stamp_ns=self._clock())
        self.robot.send_goal(glance)
        self.goals_sent += 1
        deadline = time.monotonic() + glance.timeout_s + self.config.result_grace_s
        while not self._stopped():
            result = self.inbox.take_result(glance.goal_id, 0.1)
            if result is not None:
                if result.status == "succeeded":
                    self._settle(step.target, search=True)
                return
            current = self.book.get(task.id)  # (outside the lock, as in follow)
            if time.monotonic() > deadline or (current is not None and current.cancel_requested):
                self.robot.cancel_goal(glance.goal_id)
                return

    def _record_progress(self, task: TaskRecord, step: StepRecord, feedback: ActionFeedback) -> None:
        def progress(t: TaskRecord) -> str:
            _find(t, step).progress = feedback.progress
            return f"step {step.index + 1} {feedback.phase or 'progress'} {feedback.progress:.0%}"

        self.book.update(task.id, progress, kind="feedback")


def _find(task: TaskRecord, step: StepRecord) -> StepRecord:
    return next(s for s in task.steps if s.plan == step.plan and s.index == step.index)


def _with_object(view: MapView, obj: MapObject) -> MapView:
    snapshot = msgspec.structs.replace(view.snapshot, objects=[*view.snapshot.objects, obj])
    return MapView(snapshot, view.user_xy, view.now_ns)


def effect_holds(goal: ActionGoal, state: RobotState) -> bool:
    """Whether the robot's state shows that ``goal`` completed (used only after a restart)."""
    if goal.action == "pick":
        return state.holding is not None and state.holding == goal.label
    if goal.action in ("place", "handover"):
        return state.holding is None
    if goal.action == "navigate" and goal.target is not None:
        return math.hypot(state.T_map_base[3] - goal.target.x, state.T_map_base[7] - goal.target.y) < ARRIVED_M
    return goal.action == "look_at"


def glance_target(
    target: Target, base_xy: tuple[float, float], camera_height_m: float, pan: float, tilt: float
) -> Target:
    """The point a look_at must aim at for the camera to look ``pan`` radians to the left (anticlockwise
    seen from above) and ``tilt`` radians lower than at ``target``, from a base at ``base_xy``."""
    dx, dy = target.x - base_xy[0], target.y - base_xy[1]
    d = max(math.hypot(dx, dy), 1e-3)
    yaw = math.atan2(dy, dx) + pan
    down = min(math.atan2(camera_height_m - target.z, d) + tilt, math.radians(80))
    return Target(
        x=base_xy[0] + d * math.cos(yaw), y=base_xy[1] + d * math.sin(yaw), z=camera_height_m - d * math.tan(down)
    )
