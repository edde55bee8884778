"""Task records, their state machine, and the book that keeps them (in memory + SQLite, thread-safe)."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterable
from typing import Any, Literal

import msgspec

from services.planner.explainer import Explanation
from services.planner.skills import Step
from services.planner.store import TaskStore
from shared.messages import ActionGoal

TaskState = Literal["queued", "running", "replanning", "succeeded", "failed", "cancelled", "needs_clarification"]
StepStatus = Literal["pending", "active", "succeeded", "failed", "cancelled", "skipped"]
# Ended, or waiting for the user: the executor does not run these and a task's event stream ends.
# A task that needs clarification goes on (back to queued) when the user answers its question.
TERMINAL: frozenset[str] = frozenset({"succeeded", "failed", "cancelled", "needs_clarification"})
FINAL: frozenset[str] = frozenset({"succeeded", "failed", "cancelled"})
TRANSITIONS: dict[str, frozenset[str]] = {
    "queued": frozenset({"running", "cancelled", "failed", "needs_clarification"}),
    "running": frozenset({"replanning", "succeeded", "failed", "cancelled", "needs_clarification"}),
    "replanning": frozenset({"running", "failed", "cancelled", "needs_clarification"}),
    "succeeded": frozenset(),
    "failed": frozenset(),
    "cancelled": frozenset(),
    "needs_clarification": frozenset({"queued", "cancelled"}),
}


class TransitionError(ValueError):
    """A state change the task state machine does not allow."""


class StepRecord(msgspec.Struct, kw_only=True):
    """One step of one plan of a task, with the goal sent for it and how it ended."""

    index: int
    plan: int  # which plan of the task (1 = first, 2 = after the first replan, ...)
    skill: str
    target: str
    object: str | None = None
    status: StepStatus = "pending"
    goal: ActionGoal | None = None
    reason: str = ""
    message: str = ""
    progress: float = 0.0
    started_ns: int = 0
    finished_ns: int = 0

    def to_step(self) -> Step:
        return Step(skill=self.skill, target=self.target, object=self.object)


class TaskRecord(msgspec.Struct, kw_only=True):
    """Everything about one instruction: state, plans, steps, explanations (``GET /tasks/{id}``)."""

    id: str
    instruction: str
    state: TaskState
    created_ns: int
    updated_ns: int
    backend: str
    plans: int = 1
    plan: list[Step] = []  # the current plan's skills
    steps: list[StepRecord] = []
    explanations: list[Explanation] = []
    question: str | None = None
    answers: list[str] = []  # the user's replies to ``question``, oldest first
    error: str | None = None
    cancel_requested: bool = False
    search_plans: list[int] = []  # plans that look for a lost target (services/planner/search.py)
    reasoning: str | None = None  # what the planner says of its plan: clauses skipped, words it did not know

    @property
    def searching(self) -> bool:
        return self.plans in self.search_plans

    @property
    def replans(self) -> int:
        """Plans made after a failure (what ``max_replans`` bounds): every plan after the first except a
        search and the plan that ended it by finding the target, which follow the world, not a mistake (a
        first plan can be a search too: for an object not in the map when the task was given)."""
        found = sum(1 for p in self.search_plans if p < self.plans)
        return self.plans - 1 - sum(1 for p in self.search_plans if p > 1) - found

    def current_steps(self) -> list[StepRecord]:
        return [s for s in self.steps if s.plan == self.plans]


class TaskEvent(msgspec.Struct, frozen=True, kw_only=True):
    """One entry of a task's log, streamed at ``GET /tasks/{id}/events``; ``seq`` counts from 1."""

    task_id: str
    seq: int
    stamp_ns: int
    kind: str  # created | state | plan | step | feedback | explanation | log
    message: str
    data: dict[str, Any] = {}


def new_task_id() -> str:
    return uuid.uuid4().hex[:12]


def steps_from_plan(steps: Iterable[Step], plan: int) -> list[StepRecord]:
    return [
        StepRecord(index=i, plan=plan, skill=s.skill, target=s.target, object=s.object) for i, s in enumerate(steps)
    ]


class TaskBook:
    """All tasks of this planner: the one place that changes them, persists them and logs events.

    Every method is thread-safe; :meth:`wait_events` blocks until a task logs something new.
    """

    def __init__(self, store: TaskStore, clock: Callable[[], int] = time.time_ns) -> None:
        self._store = store
        self._clock = clock
        self._cond = threading.Condition()
        self._tasks: dict[str, TaskRecord] = {t.id: t for t in map(_decode_task, store.load_tasks())}
        self._seq: dict[str, int] = {tid: store.last_seq(tid) for tid in self._tasks}

    # ------------------------------------------------------------------------ reading
    def get(self, task_id: str) -> TaskRecord | None:
        with self._cond:
            task = self._tasks.get(task_id)
            return None if task is None else _copy(task)

    def list_tasks(self, state: str | None = None, limit: int = 100) -> list[TaskRecord]:
        with self._cond:
            tasks = sorted(self._tasks.values(), key=lambda t: t.created_ns, reverse=True)
            return [_copy(t) for t in tasks if state is None or t.state == state][:limit]

    def unfinished(self) -> list[TaskRecord]:
        """Non-terminal tasks, oldest first (what a restarted planner resumes)."""
        with self._cond:
            tasks = sorted(self._tasks.values(), key=lambda t: t.created_ns)
            return [_copy(t) for t in tasks if t.state not in TERMINAL]

    def events(self, task_id: str, after: int = 0) -> list[TaskEvent]:
        return [_EVENT.decode(e) for e in self._store.events(task_id, after)]

    def wait_events(self, task_id: str, after: int, timeout_s: float) -> list[TaskEvent]:
        """Events with ``seq > after``, blocking up to ``timeout_s`` for the first one."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._seq.get(task_id, 0) <= after:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return []
                self._cond.wait(remaining)
        return self.events(task_id, after)

    # ------------------------------------------------------------------------ writing
    def create(
        self,
        instruction: str,
        backend: str,
        steps: Iterable[Step] = (),
        state: TaskState = "queued",
        question: str | None = None,
        error: str | None = None,
        search: bool = False,
        reasoning: str | None = None,
    ) -> TaskRecord:
        """A new task with ``steps`` as its first plan; ``search``: that plan looks for the object first."""
        now = self._clock()
        steps = list(steps)
        task = TaskRecord(
            id=new_task_id(),
            instruction=instruction,
            state=state,
            created_ns=now,
            updated_ns=now,
            backend=backend,
            plan=list(steps),
            steps=steps_from_plan(steps, 1),
            question=question,
            error=error,
            search_plans=[1] if search else [],
            reasoning=reasoning,
        )
        with self._cond:
            self._tasks[task.id] = task
            self._seq[task.id] = 0
            self._save(task)
            self._log(task, "created", f"task created in state {state}", {"state": state})
            if task.steps:
                self._log(task, "plan", _plan_text(task.current_steps()), {"plan": 1})
            return _copy(task)

    def update(self, task_id: str, change: Callable[[TaskRecord], str | None], kind: str = "log") -> TaskRecord:
        """Apply ``change`` (which may return a log message) under the lock, persist, log it."""
        with self._cond:
            task = self._tasks[task_id]
            message = change(task)
            task.updated_ns = self._clock()
            self._save(task)
            if message:
                self._log(task, kind, message, {})
            return _copy(task)

    def transition(self, task_id: str, state: TaskState, message: str = "", **fields: Any) -> TaskRecord:
        """Move a task to ``state`` (refusing moves the state machine forbids), setting ``fields``."""
        with self._cond:
            task = self._tasks[task_id]
            if state not in TRANSITIONS[task.state]:
                raise TransitionError(f"task {task_id}: {task.state} -> {state} is not allowed")
            previous = task.state
            task.state = state
            for name, value in fields.items():
                setattr(task, name, value)
            task.updated_ns = self._clock()
            self._save(task)
            self._log(task, "state", message or f"{previous} -> {state}", {"from": previous, "to": state})
            return _copy(task)

    def request_cancel(self, task_id: str) -> TaskRecord:
        with self._cond:
            task = self._tasks[task_id]
            if task.state not in TERMINAL:
                task.cancel_requested = True
                self._save(task)
                self._log(task, "log", "cancel requested", {})
            self._cond.notify_all()
            return _copy(task)

    def add_plan(
        self, task_id: str, steps: Iterable[Step], search: bool = False, reasoning: str | None = None
    ) -> TaskRecord:
        """A new current plan (the pending steps of the old one are skipped); ``search``: it looks for a
        lost target rather than carrying the instruction out; ``reasoning``: the planner's words on it."""
        steps = list(steps)
        with self._cond:
            task = self._tasks[task_id]
            task.plans += 1
            task.plan = steps
            if reasoning is not None:
                task.reasoning = reasoning
            if search:
                task.search_plans.append(task.plans)
            for s in task.steps:
                if s.status == "pending":
                    s.status = "skipped"
            task.steps.extend(steps_from_plan(steps, task.plans))
            self._save(task)
            self._log(task, "plan", _plan_text(task.current_steps()), {"plan": task.plans})
            return _copy(task)

    def add_explanation(self, task_id: str, explanation: Explanation) -> TaskRecord:
        with self._cond:
            task = self._tasks[task_id]
            task.explanations.append(explanation)
            self._save(task)
            self._log(task, "explanation", explanation.text, msgspec.to_builtins(explanation))
            return _copy(task)

    def log(self, task_id: str, kind: str, message: str, data: dict[str, Any] | None = None) -> None:
        with self._cond:
            self._log(self._tasks[task_id], kind, message, data or {})

    # ------------------------------------------------------------------------ private
    def _save(self, task: TaskRecord) -> None:
        self._store.save_task(task.id, task.created_ns, task.state, msgspec.json.encode(task))

    def _log(self, task: TaskRecord, kind: str, message: str, data: dict[str, Any]) -> None:
        seq = self._seq.get(task.id, 0) + 1
        self._seq[task.id] = seq
        event = TaskEvent(task_id=task.id, seq=seq, stamp_ns=self._clock(), kind=kind, message=message, data=data)
        self._store.append_event(task.id, seq, msgspec.json.encode(event))
        self._cond.notify_all()


_TASK = msgspec.json.Decoder(TaskRecord)
_EVENT = msgspec.json.Decoder(TaskEvent)


def _decode_task(raw: bytes) -> TaskRecord:
    return _TASK.decode(raw)


def _copy(task: TaskRecord) -> TaskRecord:
    return _TASK.decode(msgspec.json.encode(task))


def _plan_text(steps: list[StepRecord]) -> str:
    return "plan: " + ", ".join(f"{s.skill} {s.target}" + (f" ({s.object})" if s.object else "") for s in steps)
