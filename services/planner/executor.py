"""Executor + Controller: runs tasks step by step, follows results, watches the map, explains and replans.

One worker thread (:meth:`Executor.run`) executes one task at a time, in submission order.
Everything that arrives from outside (results, feedback, robot state, map events, cancels)
goes through :meth:`Executor.post` / :meth:`Executor.cancel`, which only record it and wake
the worker, so Zenoh and HTTP threads never block.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import msgspec

from services.planner.explainer import Explainer, Explanation, Failure
from services.planner.grounding import SIMILAR_COLOURS, Referent
from services.planner.mapview import MapView, Point2, is_furniture
from services.planner.planning import TaskPlanner
from services.planner.ports import MapSource, MapUnavailable, RobotLink
from services.planner.request import PlanRequest
from services.planner.rules import referents
from services.planner.search import search_places, search_steps
from services.planner.skill_planner import SkillPlanner, SkillPlanningError
from services.planner.skills import Step
from services.planner.tasks import FINAL, TERMINAL, StepRecord, TaskBook, TaskRecord
from shared.messages import (
    ActionFeedback,
    ActionGoal,
    ActionResult,
    Detections,
    MapEvent,
    MapObject,
    RobotState,
    Target,
)

log = logging.getLogger("timesight.planner.executor")

WATCHED_SKILLS = frozenset({"GOTO", "LOOK_AT", "PICK"})
POSE_FAILURES = frozenset({"no_path", "out_of_reach", "user_not_reachable"})  # the base pose was the problem
LOST_REASONS = frozenset({"target_vanished", "target_moved", "no_object_at_target"})  # the target is not there
ARRIVED_M = 0.3  # a navigate goal counts as reached when the base is this close (restart check)
HELD_NEAR_M = 1.5  # an object of the held label this close to the base is taken to be the held one


@dataclass(frozen=True)
class ExecutorConfig:
    """Bounds on execution (seconds, metres)."""

    max_replans: int = 3
    moved_tolerance_m: float = 0.10
    result_grace_s: float = 10.0
    reconcile_s: float = 5.0  # after a restart, how long to wait for the robot to say where it is
    look_settle_s: float = 2.0  # after LOOK_AT, the longest wait for the map to see what the camera sees
    look_frames: int = 3  # ... which ends once this many Detections arrived after the look (0: wait the full time)
    history_len: int = 2000  # map events kept for the explainer
    search_places: int = 60  # looks a search for a lost target makes at most (0: never search)
    # searches a task makes at most: a later one looks where the earlier ones did not, and again where the
    # target was last believed (a search that ended on a candidate the grasp then found absent)
    max_searches: int = 2
    # sightings a task tries as its target after its searches found nothing: a new object of another class in
    # the instruction's colour (exact first, then similar), grasped with the target's class (the model
    # misnames steadily, the grasp tells; 0: never, the task ends not_found naming them)
    stand_ins: int = 2
    # after each look of a search, a second view with the head turned this much (left, down; 0, 0: none)
    glance_deg: tuple[float, float] = (8.0, 6.0)
    camera_height_m: float = 1.4  # the robot's camera above the floor (the glance's tilt is about it)
    map_wait_s: float = 30.0  # how long a step waits for an unreachable map (a mapstore restarting) before failing


class _Stopped(Exception):
    """The planner is shutting down mid-goal: leave the task as it is, a restart resumes it."""


@dataclass
class _Watch:
    """The object the running step acts on, and the belief its goal was computed from."""

    object_id: str
    position: list[float]
    skill: str
    alert: Failure | None = None


class Executor:
    """Runs tasks from a TaskBook against a map source and a robot link."""

    def __init__(
        self,
        book: TaskBook,
        planner: TaskPlanner,
        skills: SkillPlanner,
        explainer: Explainer,
        map_source: MapSource,
        robot: RobotLink,
        user_xy: Point2 | None,
        config: ExecutorConfig,
        clock: Callable[[], int] = time.time_ns,
        landmarks: Sequence[MapObject] = (),
    ) -> None:
        self.book = book
        self.planner = planner
        self.skills = skills
        self.explainer = explainer
        self.map_source = map_source
        self.robot = robot
        self.user_xy = user_xy
        self.config = config
        self._clock = clock
        self.landmarks = {lm.id: lm for lm in landmarks}  # known furniture (world file) a search may visit
        self._cond = threading.Condition()
        self._queue: deque[str] = deque()
        self._results: dict[str, ActionResult] = {}
        self._state: RobotState | None = None
        self._feedback: ActionFeedback | None = None
        self._history: deque[MapEvent] = deque(maxlen=config.history_len)
        self._events_seen = 0  # MapEvents received
        self._last_event_of: dict[str, int] = {}  # object id -> _events_seen at its latest event
        self._look_mark = 0  # _events_seen when the running goal was sent
        self._frames_seen = 0  # Detections received (perception's processed frames)
        self._watch: _Watch | None = None
        self._approached: dict[str, list[float]] = {}
        self._avoid: dict[str, list[Point2]] = {}  # target id -> base positions that failed for it (this task)
        self._started_map_ns: dict[str, int] = {}  # task id -> map time of its first step (objects seen later are new)
        # task id -> object id -> (position, last_seen_ns) where a PICK right after a LOOK_AT found nothing
        self._absent: dict[str, dict[str, tuple[list[float], int]]] = {}
        # task id -> what the map said of the instruction's kinds of object when a search's look last planned
        self._search_asked: dict[str, frozenset[tuple[object, ...]]] = {}
        self._holding: str | None = None  # map id of the object in the gripper, as last known
        self._state_seq = 0  # RobotStates received
        self._holding_seq = -1  # _state_seq when _holding was last set by a step's effect
        self.goals_sent = 0
        self._stop = threading.Event()
        self._last_run_ns = 0  # when the last task ended (or this executor started): plans older than it are stale

    # ------------------------------------------------------------------ from outside
    def post(self, item: ActionResult | ActionFeedback | RobotState | MapEvent | Detections) -> None:
        """Record a message from the robot, perception or the map and wake the worker (never blocks long)."""
        with self._cond:
            if isinstance(item, Detections):
                self._frames_seen += 1
            elif isinstance(item, ActionResult):
                self._results[item.goal_id] = item
            elif isinstance(item, RobotState):
                self._state = item
                self._state_seq += 1
            elif isinstance(item, MapEvent):
                self._history.append(item)
                self._events_seen += 1
                if isinstance(item.payload, MapObject):
                    self._last_event_of[item.payload.id] = self._events_seen
                self._check_watch(item)
            elif isinstance(item, ActionFeedback):
                self._feedback = item
            self._cond.notify_all()

    def submit(self, task_id: str) -> None:
        with self._cond:
            self._queue.append(task_id)
            self._cond.notify_all()

    def cancel(self, task_id: str) -> TaskRecord:
        """Ask a task to stop; a queued task is cancelled at once, a running one at its next check."""
        task = self.book.get(task_id)
        if task is None:
            raise KeyError(task_id)
        if task.state in ("queued", "needs_clarification"):
            with self._cond:
                if task_id in self._queue:
                    self._queue.remove(task_id)
            return self.book.transition(task_id, "cancelled", "cancelled before it started")
        task = self.book.request_cancel(task_id)
        with self._cond:
            self._cond.notify_all()
        return task

    def robot_state(self) -> RobotState | None:
        with self._cond:
            return self._state

    def holding(self, view: MapView) -> str | None:
        """The map id of the object in the gripper, as the executor knows it."""
        with self._cond:
            state = self._state
            self._sync_holding(view, state)
            return self._holding

    def history(self) -> list[MapEvent]:
        with self._cond:
            return list(self._history)

    # ------------------------------------------------------------------ worker loop
    def run(self, stop: threading.Event) -> None:
        """Resume unfinished tasks, then execute submitted ones until ``stop`` is set (blocks)."""
        self._stop = stop
        self._last_run_ns = self._clock()
        resumed = self.book.unfinished()
        with self._cond:
            self._queue.extendleft(reversed([t.id for t in resumed if t.id not in self._queue]))
        while not stop.is_set():
            with self._cond:
                if not self._queue:
                    self._cond.wait(0.2)
                    continue
                task_id = self._queue.popleft()
            task = self.book.get(task_id)
            if task is None or task.state in TERMINAL:
                continue
            try:
                self._run_task(task, stop)
                self._last_run_ns = self._clock()
                self._forget_if_final(task_id)
            except _Stopped:
                log.info("stopped during task %s; it resumes when the planner restarts", task_id)
                return
            except Exception as e:
                log.exception("task %s crashed", task_id)
                current = self.book.get(task_id)
                if current is not None and current.state not in TERMINAL:
                    self.book.transition(task_id, "failed", f"planner error: {e}", error=f"planner error: {e}")

    def _forget_if_final(self, task_id: str) -> None:
        """Drop what was kept for one task (its start on the map clock, the objects it found absent) once it
        can never run again; a task that asks a question keeps them for when it is answered."""
        task = self.book.get(task_id)
        if task is None or task.state in FINAL:
            self._started_map_ns.pop(task_id, None)
            self._absent.pop(task_id, None)
            self._search_asked.pop(task_id, None)

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    # -------------------------------------------------------------------- one task
    def _run_task(self, task: TaskRecord, stop: threading.Event) -> None:
        self._approached.clear()
        self._avoid.clear()
        if task.state == "queued":
            # (a search needs no refresh: it plans the instruction again after every look anyway)
            if task.updated_ns < self._last_run_ns and not task.searching and not self._refresh_plan(task):
                return
            task = self.book.transition(task.id, "running", "started")
        elif task.state == "replanning" and not self._replan(
            task.id, Failure("interrupted", "planner restarted while replanning", None, None, self._clock())
        ):
            return
        while not stop.is_set():
            task = self.book.get(task.id) or task
            if task.state in TERMINAL:
                return
            if task.cancel_requested:
                self.book.transition(task.id, "cancelled", "cancelled")
                return
            pending = [s for s in task.current_steps() if s.status in ("pending", "active")]
            if not pending and task.searching:
                if self._plan_if_found(task.id, similar_colours=True):
                    continue  # every place seen; only an object of a similar colour fits: that one
                if self._search_failed(task):
                    continue  # trying a sighting as the target
                return
            if not pending:
                self.book.transition(task.id, "succeeded", "all steps succeeded")
                return
            step = pending[0]
            failure = self._resume_step(task, step) if step.status == "active" else self._run_step(task, step)
            if failure is None:
                if task.searching and step.skill == "LOOK_AT":
                    self._plan_if_found(task.id)
                continue
            if failure.reason == "cancelled" and (self.book.get(task.id) or task).cancel_requested:
                self.book.transition(task.id, "cancelled", "cancelled while a goal was running")
                return
            if task.searching and failure.reason != "cancelled":
                self._skip_place(task.id, step, failure.reason)
                continue  # one place out of reach (or gone from the map) does not end the search
            if not self._replan(task.id, failure):
                return

    def _run_step(self, task: TaskRecord, step: StepRecord) -> Failure | None:
        now = self._clock()
        try:
            view = self._view()
        except MapUnavailable as e:
            return self._fail_step(task, step, Failure("map_unavailable", str(e), step.to_step(), None, now))
        self._started_map_ns.setdefault(task.id, view.now_ns)
        view = _as_stand_in(task, view)
        if task.searching and step.target not in view.objects and step.target in self.landmarks:
            view = _with_object(view, self.landmarks[step.target])
        state = self.robot_state()
        robot_xy = None if state is None else (state.T_map_base[3], state.T_map_base[7])
        self._sync_holding(view, state)
        holding_label = view.objects[self._holding].label if self._holding in view.objects else None
        if holding_label is None and state is not None:
            holding_label = state.holding
        goal_id = f"{task.id}-p{step.plan}-s{step.index}"
        moved = self._moved_since_approach(step, view)
        if moved is not None:
            return self._fail_step(task, step, moved)
        try:
            avoid = self._avoid.get(step.target, []) if step.skill == "GOTO" else []
            look = task.searching and step.skill == "GOTO"  # a search plan's GOTOs are only to look
            goal = self.skills.goal(step.to_step(), view, goal_id, robot_xy, holding_label, now, avoid, look)
        except SkillPlanningError as e:
            return self._fail_step(task, step, Failure(e.reason, str(e), step.to_step(), None, now))
        watch = None
        if step.skill in WATCHED_SKILLS and step.target in view.objects:
            watch = _Watch(step.target, list(view.objects[step.target].position), step.skill)
            if step.skill == "GOTO":
                self._approached[step.target] = list(view.objects[step.target].position)

        def activate(t: TaskRecord) -> str:
            s = _find(t, step)
            s.status, s.goal, s.started_ns = "active", goal, now
            return f"step {step.index + 1} {step.skill} {step.target}: sent {goal.action} goal {goal_id}"

        self.book.update(task.id, activate, kind="step")  # persisted before sending: a restart knows it may run
        with self._cond:
            self._watch = watch
            self._look_mark = self._events_seen
        self.robot.send_goal(goal)
        self.goals_sent += 1
        return self._await(task, step, goal)

    def _await(self, task: TaskRecord, step: StepRecord, goal: ActionGoal) -> Failure | None:
        """Block until the goal's result, a map alert, a cancel, or the goal's timeout."""
        deadline = time.monotonic() + goal.timeout_s + self.config.result_grace_s
        last_progress = -1.0
        try:
            while True:
                with self._cond:
                    result = self._results.pop(goal.goal_id, None)
                    alert = self._watch.alert if self._watch else None
                    feedback = self._feedback
                    if result is None and alert is None:
                        self._cond.wait(0.1)
                if self._stop.is_set():
                    raise _Stopped
                if result is not None:
                    return self._finish(task, step, goal, result)
                if alert is not None:
                    self.robot.cancel_goal(goal.goal_id)
                    self._drain_result(goal.goal_id)
                    failure = Failure(alert.reason, alert.message, step.to_step(), goal, alert.stamp_ns)
                    return self._fail_step(task, step, failure, goal)
                current = self.book.get(task.id)
                if current is not None and current.cancel_requested:
                    self.robot.cancel_goal(goal.goal_id)
                    self._drain_result(goal.goal_id)
                    return self._fail_step(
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
                    return self._fail_step(
                        task,
                        step,
                        Failure("timeout", f"no result within {goal.timeout_s:.0f} s", step.to_step(), goal,
                                self._clock()),
                    )  # fmt: skip
        finally:
            with self._cond:
                self._watch = None

    def _drain_result(self, goal_id: str) -> None:
        """After a cancel, wait briefly for the robot's last word on the goal so it does not linger."""
        deadline = time.monotonic() + self.config.result_grace_s
        with self._cond:
            while goal_id not in self._results and time.monotonic() < deadline and not self._stop.is_set():
                self._cond.wait(0.1)
            self._results.pop(goal_id, None)

    def _finish(self, task: TaskRecord, step: StepRecord, goal: ActionGoal, result: ActionResult) -> Failure | None:
        if result.status != "succeeded":
            return self._fail_step(
                task, step, Failure(result.reason or result.status, result.message, step.to_step(), goal, self._clock())
            )
        self._apply_effect(step)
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

    def _settle(self, object_id: str, search: bool) -> None:
        """After a look, give the map time to see what the look saw (the next goal, or the search's next
        plan, is computed from the map): until ``look_frames`` Detections have arrived since the look
        ended, at most ``look_settle_s``. A look at one object also ends when the map reports it again;
        a search's look at a piece of furniture waits for the frames, which a new object needs to be
        confirmed. The count is of Detections received, not stamped, so it needs no shared clock; the
        first one or two may still be of frames taken during the look (perception's pipeline)."""
        deadline = time.monotonic() + self.config.look_settle_s
        frames = self.config.look_frames
        with self._cond:
            mark = self._frames_seen

            def settled() -> bool:
                if not search and self._last_event_of.get(object_id, -1) > self._look_mark:
                    return True
                return frames > 0 and self._frames_seen - mark >= frames

            while not settled() and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                self._cond.wait(min(remaining, 0.1))

    def _glance(self, task: TaskRecord, step: StepRecord, goal: ActionGoal) -> None:
        """A search's second view of the place it just looked at, the head turned by ``glance_deg``. Whether
        the model detects a small object changes with the view: in bench/look.py two views of two frames
        each confirmed 6 objects of 131 in sight that one view of three frames missed, and lost 1 (58 % ->
        62 %). It costs a head turn and ``look_frames`` more frames. A glance that fails is let go."""
        pan, tilt = (math.radians(a) for a in self.config.glance_deg)
        state = self.robot_state()
        if (pan == 0 and tilt == 0) or state is None or goal.target is None:
            return
        target = glance_target(goal.target, (state.T_map_base[3], state.T_map_base[7]),
                               self.config.camera_height_m, pan, tilt)  # fmt: skip
        glance = msgspec.structs.replace(goal, goal_id=goal.goal_id + "-glance", target=target, stamp_ns=self._clock())
        self.robot.send_goal(glance)
        self.goals_sent += 1
        deadline = time.monotonic() + glance.timeout_s + self.config.result_grace_s
        while not self._stop.is_set():
            with self._cond:
                result = self._results.pop(glance.goal_id, None)
                if result is None:
                    self._cond.wait(0.1)
            if result is not None:
                if result.status == "succeeded":
                    self._settle(step.target, search=True)
                return
            current = self.book.get(task.id)  # (outside the lock, as in _await)
            if time.monotonic() > deadline or (current is not None and current.cancel_requested):
                self.robot.cancel_goal(glance.goal_id)
                return

    def _apply_effect(self, step: StepRecord) -> None:
        if step.skill == "PICK":
            self._set_holding(step.target)
        elif step.skill in ("PLACE", "HANDOVER"):
            self._set_holding(None)

    def _fail_step(
        self, task: TaskRecord, step: StepRecord, failure: Failure, goal: ActionGoal | None = None
    ) -> Failure:
        status = "cancelled" if failure.reason == "cancelled" else "failed"

        def failed(t: TaskRecord) -> str:
            s = _find(t, step)
            s.status, s.reason, s.message, s.finished_ns = status, failure.reason, failure.message, self._clock()  # type: ignore[assignment]
            if goal is not None and s.goal is None:
                s.goal = goal
            return f"step {step.index + 1} {step.skill} {step.target} {status}: {failure.reason} {failure.message}"

        self.book.update(task.id, failed, kind="step")
        return failure

    def _record_progress(self, task: TaskRecord, step: StepRecord, feedback: ActionFeedback) -> None:
        def progress(t: TaskRecord) -> str:
            _find(t, step).progress = feedback.progress
            return f"step {step.index + 1} {feedback.phase or 'progress'} {feedback.progress:.0%}"

        self.book.update(task.id, progress, kind="feedback")

    # --------------------------------------------------------------- controller
    def _check_watch(self, event: MapEvent) -> None:
        """Called with the lock held: does this event invalidate the running step's target?"""
        watch = self._watch
        if watch is None or watch.alert is not None or not isinstance(event.payload, MapObject):
            return
        obj = event.payload
        if obj.id != watch.object_id:
            return
        if watch.skill == "PICK" and self._state is not None and self._state.holding == obj.label:
            return  # our own grasp lifting it, before the map marks it held
        if event.kind == "object_removed" and watch.skill == "PICK":
            return  # at the object, the grasp itself is the better evidence: the robot answers no_object_at_target
        if event.kind == "object_removed":
            watch.alert = Failure("target_vanished", f"{obj.label} {obj.id} left the map", None, None, event.stamp_ns)
        elif event.kind in ("object_moved", "object_updated") and obj.state != "held":
            shift = displacement(obj, watch.position)
            if shift > self.config.moved_tolerance_m:
                watch.alert = Failure(
                    "target_moved", f"{obj.label} {obj.id} moved {shift:.2f} m", None, None, event.stamp_ns
                )

    def _moved_since_approach(self, step: StepRecord, view: MapView) -> Failure | None:
        """A PICK or LOOK_AT whose object moved after the robot drove up to it would miss."""
        before = self._approached.get(step.target)
        obj = view.objects.get(step.target)
        if step.skill not in ("PICK", "LOOK_AT") or before is None:
            return None
        if obj is None:
            return Failure("target_vanished", f"{step.target} left the map", step.to_step(), None, self._clock())
        shift = displacement(obj, before)
        if obj.state != "held" and shift > self.config.moved_tolerance_m:
            return Failure("target_moved", f"{obj.label} {obj.id} moved {shift:.2f} m", step.to_step(), None,
                           self._clock())  # fmt: skip
        return None

    def _replan(self, task_id: str, failure: Failure) -> bool:
        """Explain the failure and plan again from the current state; False when the task ended."""
        task = self.book.get(task_id)
        if task is None:
            return False
        step = failure.step or next((s.to_step() for s in reversed(task.steps) if s.status == "failed"), None)
        failure = Failure(failure.reason, failure.message, step, failure.goal, failure.stamp_ns)
        try:
            view = self._view()
        except MapUnavailable as e:
            self._end(task, f"{failure.reason}; and the map is unavailable: {e}")
            return False
        explanation = self.explainer.explain(failure, view, self.history(), self.robot_state())
        self.book.add_explanation(task_id, explanation)
        self._remember_failed_pose(task, failure)
        self._remember_absent(task, failure, view)
        grasped = step is not None and step.skill == "PICK" and failure.reason == "no_object_at_target"
        if grasped and task.stand_in is not None and step is not None and step.target == task.stand_in:
            # the grasp found no object of the target's class there: that sighting is not it; the next one
            task = self.book.update(task_id, _drop_stand_in(f"{task.stand_in} is not the target"))
            return self._search_failed(task)
        if explanation.hint == "give_up":
            self._end(task, explanation.text)
            return False
        if task.replans >= self.config.max_replans:
            self._end(task, f"gave up after {self.config.max_replans} replans: {explanation.text}")
            return False
        if task.state != "replanning":
            task = self.book.transition(task_id, "replanning", f"replanning after {failure.reason}")
        state = self.robot_state()
        self._sync_holding(_as_stand_in(task, view), state)  # a stand-in in the gripper has the state's label
        feedback = tuple(f"{e.text} {e.suggestion}" for e in task.explanations)
        full = view
        view, prompt = self._believed(task_id, view)
        look = (
            frozenset(o for o in explanation.objects if o in view.objects)
            if explanation.hint == "look_again"
            else frozenset()
        )
        avoid = frozenset({step.target}) if explanation.hint == "other_support" and step is not None else frozenset()
        last = next((s.target for s in reversed(task.steps) if s.target in view.objects), None)
        lost = failure.reason in LOST_REASONS
        # A search may still find the lost target itself: until it has looked everywhere, an object of only
        # a similar colour does not stand in for it (PlanRequest.similar_colours).
        gone = self._lost(task, failure, full) if lost else None
        places = self._places_left(task, gone, full) if lost else []
        searchable = bool(places)
        request = PlanRequest(
            instruction=task.instruction,
            view=view,
            holding=self._holding,
            robot_xy=None if state is None else (state.T_map_base[3], state.T_map_base[7]),
            last_object=last,
            feedback=feedback,
            look_again=look,
            avoid=avoid,
            map_prompt=prompt,
            tracked=_tracked(task),
            new_since_ns=self._started_map_ns.get(task_id) if lost else None,
            similar_colours=not searchable,
        )
        outcome = self.planner.plan(request)
        if outcome.status == "failed" and searchable:
            self._start_search(task, gone, full, places)
            return True
        if outcome.status == "ok" and outcome.plan is not None:
            self.book.add_plan(task_id, outcome.plan.steps)
            self.book.transition(task_id, "running", f"plan {task.plans + 1} after {failure.reason}")
            return True
        if outcome.status == "clarify":
            self.book.transition(task_id, "needs_clarification", outcome.question or "", question=outcome.question)
            return False
        self.book.transition(task_id, "failed", outcome.error or "replanning failed", error=outcome.error)
        return False

    def _refresh_plan(self, task: TaskRecord) -> bool:
        """A queued plan made before another task ran (or before a restart) may assume a stale gripper or
        map: plan again from now. False when the task ended (failed or needs clarification) instead."""
        try:
            view = self._view()
        except MapUnavailable as e:
            self.book.transition(task.id, "failed", f"the map is unavailable: {e}", error=str(e))
            return False
        state = self.robot_state()
        request = PlanRequest(
            instruction=task.instruction,
            view=view,
            holding=self.holding(view),
            robot_xy=None if state is None else (state.T_map_base[3], state.T_map_base[7]),
            answers=tuple(task.answers),
            map_prompt=self._prompt(),
        )
        outcome = self.planner.plan(request)
        if outcome.status == "ok" and outcome.plan is not None:
            if outcome.plan.steps != task.plan:
                self.book.add_plan(task.id, outcome.plan.steps)
            return True
        if outcome.status == "clarify":
            self.book.transition(task.id, "needs_clarification", outcome.question or "", question=outcome.question)
            return False
        error = outcome.error or "replanning failed"
        self.book.transition(task.id, "failed", f"the situation changed while queued: {error}", error=error)
        return False

    def _remember_failed_pose(self, task: TaskRecord, failure: Failure) -> None:
        """After no_path / out_of_reach / user_not_reachable, the next approach to that target avoids the
        base pose that failed (the GOTO's goal, or the GOTO before the failed PICK, PLACE or HANDOVER)."""
        if failure.reason not in POSE_FAILURES or failure.step is None:
            return
        target = failure.step.target
        gotos = [s for s in task.steps if s.skill == "GOTO" and s.target == target and s.goal and s.goal.target]
        if gotos and gotos[-1].goal is not None and gotos[-1].goal.target is not None:
            t = gotos[-1].goal.target
            self._avoid.setdefault(target, []).append((t.x, t.y))

    def _remember_absent(self, task: TaskRecord, failure: Failure, view: MapView) -> None:
        """A PICK that found nothing right after a LOOK_AT of the same object is the robot's own evidence
        that the object is not where the map still puts it (the map sheds a confirmed object only after
        several misses); so is one at an object the map itself marks missing, or a second empty grasp
        at it in this task. Until the map moves it or sees it again, replanning treats it as gone."""
        if failure.reason != "no_object_at_target" or failure.step is None or failure.step.skill != "PICK":
            return
        target = failure.step.target
        steps = task.current_steps()
        at = next((i for i, s in enumerate(steps) if s.status == "failed" and s.target == target), None)
        before = steps[at - 1] if at else None  # the step before the failed PICK in this plan
        looked = before is not None and before.skill == "LOOK_AT" and before.status == "succeeded"
        obj = view.objects.get(target)
        if obj is None:
            return
        missed = obj.state == "missing"
        twice = (
            sum(s.skill == "PICK" and s.target == target and s.reason == "no_object_at_target" for s in task.steps) >= 2
        )
        if not (looked or missed or twice):
            return
        why = "after a look" if looked else "and the map has missed it" if missed else "twice"
        self._absent.setdefault(task.id, {})[obj.id] = (list(obj.position), obj.last_seen_ns)
        self.book.log(task.id, "log", f"{obj.id} was not there {why}: planning without it until the map "
                      "sees it again")  # fmt: skip

    def _believed(self, task_id: str, view: MapView) -> tuple[MapView, str | None]:
        """The map as this task should plan on it: without the objects a grasp found absent (while the map
        has neither seen nor moved them since), and the mapstore's prompt text only when nothing was left
        out of it."""
        task = self.book.get(task_id)
        prompt_ok = task is None or task.stand_in not in view.objects  # its text names a stand-in by its own class
        if task is not None:
            view = _as_stand_in(task, view)
        gone: set[str] = set()
        for oid, (position, seen_ns) in self._absent.get(task_id, {}).items():
            obj = view.objects.get(oid)
            if (
                obj is not None
                and obj.last_seen_ns <= seen_ns
                and displacement(obj, position) <= self.config.moved_tolerance_m
            ):
                gone.add(oid)
        if not gone:
            return view, self._prompt() if prompt_ok else None
        return view.without(gone), None

    def _end(self, task: TaskRecord, error: str) -> None:
        task = self.book.get(task.id) or task
        if task.state not in TERMINAL:
            self.book.transition(task.id, "failed", error, error=error)

    # -------------------------------------------------------------- after restart
    def _resume_step(self, task: TaskRecord, step: StepRecord) -> Failure | None:
        """A step that was active when the planner stopped: never re-send it; find out how it ended."""
        goal = step.goal
        if goal is None:
            return self._run_step(task, step)
        self.book.log(task.id, "log", f"resuming: goal {goal.goal_id} may have run while the planner was down")
        deadline = time.monotonic() + self.config.reconcile_s
        with self._cond:
            while goal.goal_id not in self._results and self._state is None and time.monotonic() < deadline:
                if self._stop.is_set():
                    raise _Stopped
                self._cond.wait(0.1)
            state = self._state
            result = self._results.pop(goal.goal_id, None)
        if result is not None:
            return self._finish(task, step, goal, result)
        if state is not None and state.busy:
            return self._await(task, step, goal)
        if state is not None and _effect_holds(goal, state):
            self.book.log(task.id, "log", f"goal {goal.goal_id} finished while the planner was down (robot state)")
            return self._finish(
                task, step, goal, ActionResult(goal_id=goal.goal_id, status="succeeded", message="confirmed from state")
            )
        why = "the robot reports no state" if state is None else "the robot's state does not show its effect"
        return self._fail_step(task, step, Failure("interrupted", why, step.to_step(), goal, self._clock()))

    # ------------------------------------------------------------------------- search
    def _lost(self, task: TaskRecord, failure: Failure, view: MapView) -> MapObject | None:
        """The object the failed step lost, as the map has it now or as its last event had it."""
        lost_id = failure.step.target if failure.step is not None else _tracked(task)
        last_known = (e.payload for e in reversed(self.history()) if isinstance(e.payload, MapObject))
        return view.objects.get(lost_id or "") or next((o for o in last_known if o.id == lost_id), None)

    def _places_left(self, task: TaskRecord, lost: MapObject | None, view: MapView) -> list[MapObject]:
        """Where a search for the lost target would look now, its last room first (services/planner/search.py):
        none once the task has made ``max_searches``. A later search leaves out the places an earlier one
        looked at, except the one nearest where the target was last believed: an earlier search ended there
        on a sighting that the approach or the grasp then lost."""
        if len(task.search_plans) >= self.config.max_searches:
            return []
        xy = (lost.position[0], lost.position[1]) if lost is not None else None
        places = self._search_places(view, xy, lost.room if lost is not None else None)
        looked = set(_looked(task))
        if not looked:
            return places
        seen = [p for p in places if p.id in looked]
        again = min(seen, key=lambda p: math.dist(p.position, lost.position)).id if seen and lost else None
        return [p for p in places if p.id not in looked or p.id == again]

    def _start_search(self, task: TaskRecord, lost: MapObject | None, view: MapView, places: list[MapObject]) -> None:
        """``lost`` is gone and nothing in the map fits the instruction: look at ``places`` in order."""
        what = view.name(lost) if lost is not None else "target"
        again = " again" if task.search_plans else ""
        self.book.add_plan(task.id, search_steps(places), search=True)
        where = ", ".join(view.place_phrase(p.position, view.room_of(p)) for p in places)
        self.book.transition(task.id, "running", f"plan {task.plans + 1}: searching{again} for the {what} at {where}")

    def search_plan(self, view: MapView, ref: Referent) -> list[Step] | None:
        """For a new task whose object no object of ``view`` fits: a search of the places it may be, the room
        the instruction names first. None when searching is off or there is nowhere to look."""
        return search_steps(self._search_places(view, None, ref.room)) or None

    def _search_places(self, view: MapView, xy: Point2 | None, room: str | None) -> list[MapObject]:
        """The places a search looks at, in order, from ``xy`` in ``room`` (none with searching off)."""
        if self.config.search_places <= 0:
            return []
        return search_places(view, list(self.landmarks.values()), xy, room, self.config.search_places)

    def _plan_if_found(self, task_id: str, similar_colours: bool = False) -> bool:
        """During a search, after each look: plan the instruction again; a plan ends the search (True).
        An object of only a similar colour (a pink cup for a red one) ends it only once every place has
        been looked at (``similar_colours``): before, it is more often another object than the target."""
        task = self.book.get(task_id)
        if task is None:
            return False
        try:
            view = self._view()
        except MapUnavailable:
            return False
        state = self.robot_state()
        self._sync_holding(view, state)
        view, prompt = self._believed(task_id, view)
        seen = _candidates_key(task.instruction, view, self._holding)
        if not similar_colours and seen is not None:
            if self._search_asked.get(task_id) == seen:
                return False  # nothing the instruction could name has changed since the last look planned
            self._search_asked[task_id] = seen
        request = PlanRequest(
            instruction=task.instruction,
            view=view,
            holding=self._holding,
            robot_xy=None if state is None else (state.T_map_base[3], state.T_map_base[7]),
            answers=tuple(task.answers),
            map_prompt=prompt,
            tracked=_tracked(task),
            new_since_ns=self._started_map_ns.get(task_id),
            similar_colours=similar_colours,
        )
        outcome = self.planner.plan(request)
        if outcome.status != "ok" or outcome.plan is None:
            return False
        what = "a match" if not similar_colours else "only an object of a similar colour"
        self.book.log(task_id, "log", f"search: the map now holds {what}; planning the task again")
        self.book.add_plan(task_id, outcome.plan.steps)
        return True

    def _skip_place(self, task_id: str, step: StepRecord, reason: str) -> None:
        def skip(t: TaskRecord) -> str:
            for s in t.current_steps():
                if s.target == step.target and s.status == "pending":
                    s.status = "skipped"
            return f"search: skipping {step.target} ({reason})"

        self.book.update(task_id, skip)

    def _search_failed(self, task: TaskRecord) -> bool:
        """The searches found nothing: try the next sighting as the target (True), or end the task
        ``not_found`` with what was looked at and which sightings may have been it."""
        looked = _looked(task)
        when = "it was not in the map when the task was given" if task.plans == 1 else "after it left the map"
        text = (
            f"Looked for it at {len(looked)} places ({', '.join(looked)}) {when}, "
            "and no object in the map fits the instruction."
        )
        suggestion = "Ask the user where it is now."
        try:
            view = self._view()
        except MapUnavailable:
            view = None
        seen, coloured = ([], False) if view is None else self._sightings(task, view)
        if view is not None and coloured and self._try_stand_in(task, view, seen):
            return True
        task = self.book.get(task.id) or task
        if task.stand_ins:
            text += f" Tried as the target, and not it: {', '.join(task.stand_ins)}."
            seen = [o for o in seen if o.id not in task.stand_ins]
        if view is not None and seen:
            what = "in that colour but under another name" if coloured else "under another name"
            text += (
                f" New in the map since the task began, {what}: "
                f"{'; '.join(f'{view.describe(o.id)} ({o.id})' for o in seen)}. The detector may have "
                "named it so."
            )
            suggestion = "Ask the user where it is now, or whether it is one of those."
        explanation = Explanation(
            reason="not_found",
            text=text,
            suggestion=suggestion,
            hint="give_up",
            objects=[o.id for o in seen],
            stamp_ns=self._clock(),
        )
        self.book.add_explanation(task.id, explanation)
        self._end(task, f"{task.instruction!r}: not found. {text}")
        return False

    def _try_stand_in(self, task: TaskRecord, view: MapView, seen: list[MapObject]) -> bool:
        """Plan the task on the first untried sighting (``seen``: in the instruction's colour, exact first,
        then similar) as if the map named it with the target's class, so the grasp asks for that class and
        tells whether it is the target. At most ``stand_ins`` per task; False when none is left or the plan
        fails."""
        refs = [ref for ref in (referents(task.instruction, view) or [[]])[0] if ref.label is not None]
        if not refs or len(task.stand_ins) >= self.config.stand_ins:
            return False
        label = refs[0].label
        assert label is not None
        untried = [o for o in seen if o.id not in task.stand_ins]
        for obj in untried[: self.config.stand_ins - len(task.stand_ins)]:
            task = self.book.update(task.id, _take_stand_in(obj.id, label, view.describe(obj.id)))
            state = self.robot_state()
            request = PlanRequest(
                instruction=task.instruction,
                view=_as_stand_in(task, view),
                holding=self._holding,
                robot_xy=None if state is None else (state.T_map_base[3], state.T_map_base[7]),
                answers=tuple(task.answers),
                tracked=obj.id,  # it, whatever its colour reads
            )
            outcome = self.planner.plan(request)
            if outcome.status == "ok" and outcome.plan is not None and outcome.plan.steps:
                task = self.book.add_plan(task.id, outcome.plan.steps)
                message = f"plan {task.plans}: {obj.id} as the {label}"
                if task.state == "running":
                    self.book.log(task.id, "log", message)
                else:
                    self.book.transition(task.id, "running", message)
                return True
            task = self.book.update(task.id, _drop_stand_in(f"no plan with {obj.id}: {outcome.error}"))
        return False

    def _sightings(self, task: TaskRecord, view: MapView, limit: int = 3) -> tuple[list[MapObject], bool]:
        """After a search found nothing: objects the map first saw during the task, of another object class
        than the instruction's, in its colour (or a similar one, SIMILAR_COLOURS): the target seen and
        named as something else. The model's mistakes follow shape and keep the colour: in bench/e2e.py's
        failed searches a yellow plate stood where the orange book or the yellow banana had been put, a grey
        mug where the white cup was. The exact colour first, then the newest; at most ``limit``; and
        whether the instruction named a colour they were matched on."""
        since = self._started_map_ns.get(task.id)
        refs = [ref for ref in (referents(task.instruction, view) or [[]])[0] if ref.label is not None]
        if since is None or not refs:
            return [], False
        labels = {ref.label for ref in refs}
        exact = {ref.colour for ref in refs if ref.colour is not None}
        fits = exact.union(*(SIMILAR_COLOURS.get(c, frozenset()) for c in exact))
        found = [
            o
            for o in view.objects.values()
            if not is_furniture(o)
            and o.label not in labels
            and o.first_seen_ns >= since
            and (not exact or o.attributes.get("colour") in fits)
        ]
        found.sort(key=lambda o: (o.attributes.get("colour") not in exact, -o.first_seen_ns, o.id))
        return found[:limit], bool(exact)

    # ----------------------------------------------------------------------- helpers
    def _view(self) -> MapView:
        """The current map; while the map store does not answer (restarting), retry for ``map_wait_s``."""
        deadline = time.monotonic() + self.config.map_wait_s
        warned = False
        while True:
            try:
                return MapView(self.map_source.snapshot(), self.user_xy)
            except MapUnavailable as e:
                if time.monotonic() >= deadline or self._stop.is_set():
                    raise
                if not warned:
                    log.warning("map unavailable (%s); retrying for up to %.0f s", e, self.config.map_wait_s)
                    warned = True
                self._stop.wait(1.0)

    def _prompt(self) -> str | None:
        try:
            return self.map_source.prompt()
        except MapUnavailable:
            return None

    def _set_holding(self, object_id: str | None) -> None:
        with self._cond:
            self._holding, self._holding_seq = object_id, self._state_seq

    def _sync_holding(self, view: MapView, state: RobotState | None) -> None:
        """What the gripper holds. The executor's own record (from its steps' effects) stands until a
        RobotState received after it disagrees; otherwise the map's held object with the state's label."""
        with self._cond:  # the HTTP thread asks too (holding())
            fresh = state is not None and self._state_seq > self._holding_seq
            if state is not None and fresh and state.holding is None:
                self._holding = None
                return
            mine = view.objects.get(self._holding) if self._holding else None
            if mine is not None and (not fresh or state is None or mine.label == state.holding):
                return
            if not fresh and self._holding_seq >= 0:
                return  # our own effect, not yet contradicted (e.g. None after a handover)
            held = [o.id for o in view.objects.values() if o.state == "held"]
            if state is not None and state.holding:
                same = [h for h in held if view.objects[h].label == state.holding]
                if not same:  # the map has not marked it held: the one of that label nearest the gripper
                    x, y = state.T_map_base[3], state.T_map_base[7]
                    near = [o for o in view.objects.values() if o.label == state.holding]
                    near = [o for o in near if math.hypot(o.position[0] - x, o.position[1] - y) < HELD_NEAR_M]
                    same = (
                        [min(near, key=lambda o: math.hypot(o.position[0] - x, o.position[1] - y)).id] if near else []
                    )
                self._holding = same[0] if same else None
            else:
                self._holding = held[0] if held else None


def _tracked(task: TaskRecord) -> str | None:
    """The object the task acts on: the target of its latest PICK step."""
    return next((s.target for s in reversed(task.steps) if s.skill == "PICK"), None)


def _as_stand_in(task: TaskRecord, view: MapView) -> MapView:
    """``view`` with the task's live stand-in (a sighting tried as its target) given the target's class."""
    if task.stand_in is None or task.stand_in_label is None or task.stand_in not in view.objects:
        return view
    return view.relabelled(task.stand_in, task.stand_in_label)


def _take_stand_in(object_id: str, label: str, described: str) -> Callable[[TaskRecord], str]:
    def take(t: TaskRecord) -> str:
        t.stand_in, t.stand_in_label = object_id, label
        t.stand_ins.append(object_id)
        return (
            f"search: nothing in the map is named so; {described} ({object_id}) appeared since the task began "
            f"in its colour: trying it as the {label} (the detector may have misnamed it; the grasp will tell)"
        )

    return take


def _drop_stand_in(why: str) -> Callable[[TaskRecord], str]:
    def drop(t: TaskRecord) -> str:
        t.stand_in = t.stand_in_label = None
        return f"search: {why}"

    return drop


def _looked(task: TaskRecord) -> list[str]:
    """The places the task's searches have looked at, in order, each once."""
    steps = [s for s in task.steps if s.plan in task.search_plans and s.skill == "LOOK_AT" and s.status == "succeeded"]
    return list(dict.fromkeys(s.target for s in steps))


def _with_object(view: MapView, obj: MapObject) -> MapView:
    snapshot = msgspec.structs.replace(view.snapshot, objects=[*view.snapshot.objects, obj])
    return MapView(snapshot, view.user_xy, view.now_ns)


def _find(task: TaskRecord, step: StepRecord) -> StepRecord:
    return next(s for s in task.steps if s.plan == step.plan and s.index == step.index)


def _effect_holds(goal: ActionGoal, state: RobotState) -> bool:
    """Whether the robot's state shows that ``goal`` completed (used only after a restart)."""
    if goal.action == "pick":
        return state.holding is not None and state.holding == goal.label
    if goal.action in ("place", "handover"):
        return state.holding is None
    if goal.action == "navigate" and goal.target is not None:
        return math.hypot(state.T_map_base[3] - goal.target.x, state.T_map_base[7] - goal.target.y) < ARRIVED_M
    return goal.action == "look_at"


def displacement(obj: MapObject, before: Sequence[float]) -> float:
    """How far ``obj`` has moved from ``before`` (its map position then), counting only the part of a height
    change beyond its own height: from a step nearer, the camera sees a bottle's top more and its side less,
    and the map's centroid rises (0.12 m in a demo run), while the bottle stands where it stood. A move to
    another board of a shelf still counts."""
    dz = max(0.0, abs(obj.position[2] - before[2]) - obj.extent[2])
    return math.hypot(obj.position[0] - before[0], obj.position[1] - before[1], dz)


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


def _candidates_key(instruction: str, view: MapView, holding: str | None) -> frozenset[tuple[object, ...]] | None:
    """What a plan of ``instruction`` can depend on while a search runs: each object of a kind the
    instruction names, with its state, colour, room and support (and what the gripper holds). A search
    plans the instruction again after every look; when this is unchanged, the answer is too, and an LLM
    backend is not asked again for nothing. None when the rules grammar cannot parse the instruction
    (then every look plans)."""
    labels = {ref.label for readings in referents(instruction, view) for ref in readings if ref.kind == "object"}
    labels.discard(None)
    if not labels:
        return None
    out: set[tuple[object, ...]] = {("holding", holding)}
    for o in view.objects.values():
        if o.label in labels:
            support = view.support_of(o.id)
            where = tuple(round(v, 1) for v in o.position)  # "the cup near the sink" depends on it
            out.add((o.id, o.state, o.attributes.get("colour"), o.room, support.id if support else None, where))
    return frozenset(out)
