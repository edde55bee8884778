"""Executor: runs tasks step by step, in submission order, coordinating execution, replanning and questions.

One worker thread (:meth:`Executor.run`) executes one task at a time. Everything that arrives from
outside (results, feedback, robot state, map events, cancels) goes through :meth:`Executor.post` /
:meth:`Executor.cancel`, which only record it and wake the worker, so Zenoh and HTTP threads never
block. The parts: services/planner/execution.py runs a step as a robot goal, monitoring.py watches the
map for news that invalidates it, replanning.py plans again after a failure (or searches), and
clarification.py asks the user when the target is not found.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence

from services.planner.clarification import Clarifier
from services.planner.execution import StepRunner, Stopped
from services.planner.executor_config import ExecutorConfig
from services.planner.explainer import Explainer, Failure
from services.planner.gripper import Gripper
from services.planner.grounding import Referent
from services.planner.inbox import Inbox
from services.planner.map_reader import MapReader
from services.planner.mapview import MapView, Point2
from services.planner.planning import TaskPlanner
from services.planner.ports import MapSource, RobotLink
from services.planner.replanning import Replanner
from services.planner.search import search_steps
from services.planner.skill_planner import SkillPlanner
from services.planner.skills import Step
from services.planner.task_memory import TaskMemory
from services.planner.tasks import FINAL, TERMINAL, TaskBook, TaskRecord
from shared.messages import ActionFeedback, ActionResult, Detections, MapEvent, MapObject, RobotState

log = logging.getLogger("timesight.planner.executor")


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
        self.config = config
        self._stop = threading.Event()  # replaced by run()'s
        self._queue: deque[str] = deque()
        self._last_run_ns = 0  # when the last task ended (or this executor started): plans older than it are stale
        known = {lm.id: lm for lm in landmarks}  # known furniture (world file) a search may visit
        self.inbox = Inbox(config.history_len)
        self.gripper = Gripper(self.inbox)
        self.memory = TaskMemory()
        maps = MapReader(map_source, user_xy, config.map_wait_s, self.stopped)
        self.clarifier = Clarifier(book, self.inbox, self.gripper, self.memory, maps, config, clock)
        self.steps = StepRunner(book, skills, robot, self.inbox, self.gripper, self.memory, maps, config, clock,
                                known, self.stopped)  # fmt: skip
        self.replanner = Replanner(book, planner, explainer, self.inbox, self.gripper, self.memory, maps,
                                   self.clarifier, config, clock, known)  # fmt: skip
        self._clock = clock

    def stopped(self) -> bool:
        """Whether the planner is shutting down (every blocking wait of the parts checks it)."""
        return self._stop.is_set()

    # ------------------------------------------------------------------ from outside
    def post(self, item: ActionResult | ActionFeedback | RobotState | MapEvent | Detections) -> None:
        """Record a message from the robot, perception or the map and wake the worker (never blocks long)."""
        self.inbox.post(item)

    def submit(self, task_id: str) -> None:
        with self.inbox.cond:
            self._queue.append(task_id)
            self.inbox.cond.notify_all()

    def cancel(self, task_id: str) -> TaskRecord:
        """Ask a task to stop; a queued task is cancelled at once, a running one at its next check."""
        task = self.book.get(task_id)
        if task is None:
            raise KeyError(task_id)
        if task.state in ("queued", "needs_clarification"):
            with self.inbox.cond:
                if task_id in self._queue:
                    self._queue.remove(task_id)
            cancelled = self.book.transition(task_id, "cancelled", "cancelled before it started")
            self.memory.forget(task_id)  # (a task that asked kept what it had found for the answer)
            return cancelled
        task = self.book.request_cancel(task_id)
        self.wake()
        return task

    def robot_state(self) -> RobotState | None:
        return self.inbox.robot_state()

    def holding(self, view: MapView) -> str | None:
        """The map id of the object in the gripper, as the executor knows it."""
        return self.gripper.sync(view, self.inbox.robot_state())

    def history(self) -> list[MapEvent]:
        return self.inbox.events()

    @property
    def goals_sent(self) -> int:
        return self.steps.goals_sent

    def search_plan(self, view: MapView, ref: Referent) -> list[Step] | None:
        """For a new task whose object no object of ``view`` fits: a search of the places it may be, the room
        the instruction names first. None when searching is off or there is nowhere to look."""
        return search_steps(self.replanner.search_places(view, None, ref.room)) or None

    def wake(self) -> None:
        with self.inbox.cond:
            self.inbox.cond.notify_all()

    # ------------------------------------------------------------------ worker loop
    def run(self, stop: threading.Event) -> None:
        """Resume unfinished tasks, then execute submitted ones until ``stop`` is set (blocks)."""
        self._stop = stop  # what the parts' waits check (through stopped())
        self._last_run_ns = self._clock()
        resumed = self.book.unfinished()
        with self.inbox.cond:
            self._queue.extendleft(reversed([t.id for t in resumed if t.id not in self._queue]))
        while not stop.is_set():
            with self.inbox.cond:
                if not self._queue:
                    self.inbox.cond.wait(0.2)
                    continue
                task_id = self._queue.popleft()
            task = self.book.get(task_id)
            if task is None or task.state in TERMINAL:
                continue
            try:
                self._run_task(task, stop)
                self._last_run_ns = self._clock()
                self._forget_if_final(task_id)
            except Stopped:
                log.info("stopped during task %s; it resumes when the planner restarts", task_id)
                return
            except Exception as e:
                log.exception("task %s crashed", task_id)
                current = self.book.get(task_id)
                if current is not None and current.state not in TERMINAL:
                    self.book.transition(task_id, "failed", f"planner error: {e}", error=f"planner error: {e}")

    def _forget_if_final(self, task_id: str) -> None:
        """Drop what was kept for one task once it can never run again; a task that asks a question keeps
        it for when it is answered."""
        task = self.book.get(task_id)
        if task is None or task.state in FINAL:
            self.memory.forget(task_id)

    # -------------------------------------------------------------------- one task
    def _run_task(self, task: TaskRecord, stop: threading.Event) -> None:
        self.memory.new_run()
        if task.state == "queued":
            # (a search needs no refresh: it plans the instruction again after every look anyway)
            if task.updated_ns < self._last_run_ns and not task.searching and not self.replanner.refresh(task):
                return
            task = self.book.transition(task.id, "running", "started")
        elif task.state == "replanning" and not self.replanner.replan(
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
                if self.replanner.plan_if_found(task.id):
                    continue  # the map changed after the last look's plan: it holds a match now
                self.clarifier.not_found(task)  # every place looked at, nothing the instruction names
                return
            if not pending:
                self.book.transition(task.id, "succeeded", "all steps succeeded")
                return
            step = pending[0]
            failure = self.steps.resume(task, step) if step.status == "active" else self.steps.run(task, step)
            if failure is None:
                if task.searching and step.skill == "LOOK_AT":
                    self.replanner.plan_if_found(task.id)
                continue
            if failure.reason == "cancelled" and (self.book.get(task.id) or task).cancel_requested:
                self.book.transition(task.id, "cancelled", "cancelled while a goal was running")
                return
            if task.searching and failure.reason != "cancelled":
                self.replanner.skip_place(task.id, step, failure.reason)
                continue  # one place out of reach (or gone from the map) does not end the search
            if not self.replanner.replan(task.id, failure):
                return
