"""FastAPI routes over the planner: tasks, their events (SSE), cancel, skills, health and metrics."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Annotated, Any

import msgspec
from fastapi import Depends, FastAPI, Header, HTTPException, Query, Request
from fastapi.responses import JSONResponse, Response
from fastapi.sse import EventSourceResponse, ServerSentEvent
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from pydantic import BaseModel, Field

from services.metrics import HttpRejections, register_bus
from services.planner.executor import Executor
from services.planner.grounding import accepted
from services.planner.mapview import MapView, Point2
from services.planner.planning import PlanOutcome, TaskPlanner
from services.planner.ports import MapSource, MapUnavailable
from services.planner.request import PlanRequest
from services.planner.skills import plan_schema, skills_json
from services.planner.tasks import FINAL, TERMINAL, TaskBook, TaskRecord
from services.runtime import MAX_HTTP_BODY_BYTES, harden_http, token_matches
from shared.bus import BusMetrics
from shared.vocabulary import Synonyms

MAX_SEQ = 2**63 - 1  # SQLite's largest integer: a larger event seq cannot be looked up, so it is a 422


class MsgspecResponse(JSONResponse):
    """JSON rendered by msgspec, so Structs (task records) encode directly."""

    def render(self, content: Any) -> bytes:
        return msgspec.json.encode(content)


class TaskRequest(BaseModel):
    instruction: str = Field(min_length=1, max_length=1000, description="what the robot should do")


class AnswerRequest(BaseModel):
    answer: str = Field(min_length=1, max_length=500, description="reply to the task's question")


@dataclass
class PlannerCore:
    """What the routes need: the book, the executor, the task planner and the map."""

    book: TaskBook
    executor: Executor
    planner: TaskPlanner
    map_source: MapSource
    user_xy: Point2 | None
    token: str = ""  # empty: the mutating endpoints are open (allowed only on loopback: services/runtime.py)
    synonyms: Synonyms | None = None  # what people call the map's labels (None: the shipped synonyms.toml)


class Metrics:
    """The planner's Prometheus metrics, in a registry of their own."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.submitted = Counter(
            "planner_tasks_submitted", "POST /tasks by outcome", ["outcome"], registry=self.registry
        )
        self.planning = Histogram(
            "planner_planning_seconds", "task planning latency", ["backend"], registry=self.registry
        )
        self.tasks = Gauge("planner_tasks", "tasks by state", ["state"], registry=self.registry)
        self.goals = Gauge("planner_goals_sent", "ActionGoals sent since start", registry=self.registry)


def create_app(core: PlannerCore, bus_metrics: BusMetrics | None = None) -> FastAPI:
    """The planner's HTTP API; blocking work (planning, SQLite) runs in threads. ``bus_metrics`` (the
    samples the planner's bus received and dropped) are exported on /metrics beside the planner's own."""
    app = FastAPI(title="timesight planner", version="1", max_body_size=MAX_HTTP_BODY_BYTES)
    harden_http(app)
    metrics = Metrics()
    if bus_metrics is not None:
        register_bus(bus_metrics, metrics.registry)
    app.add_middleware(HttpRejections, registry=metrics.registry)
    app.state.core = core
    app.state.metrics = metrics

    def authorise(authorization: Annotated[str | None, Header()] = None) -> None:
        if not core.token:
            return
        if not authorization or not authorization.lower().startswith("bearer "):
            raise HTTPException(401, "a bearer token is required", headers={"WWW-Authenticate": "Bearer"})
        if not token_matches(authorization[7:].strip(), core.token):
            raise HTTPException(403, "the bearer token is not valid")

    def task_or_404(task_id: str) -> TaskRecord:
        task = core.book.get(task_id)
        if task is None:
            raise HTTPException(404, f"no task {task_id!r}")
        return task

    @app.post("/tasks", status_code=202, dependencies=[Depends(authorise)], response_class=MsgspecResponse)
    async def create_task(body: TaskRequest) -> MsgspecResponse:
        """Plan an instruction against the current map and queue it; 422 when it cannot be grounded."""
        return await asyncio.to_thread(_submit, core, metrics, body.instruction)

    @app.get("/tasks", response_class=MsgspecResponse)
    async def list_tasks(
        state: str | None = None, limit: Annotated[int, Query(ge=1, le=1000)] = 100
    ) -> MsgspecResponse:
        return MsgspecResponse({"tasks": await asyncio.to_thread(core.book.list_tasks, state, limit)})

    @app.get("/tasks/{task_id}", response_class=MsgspecResponse)
    async def get_task(task_id: str) -> MsgspecResponse:
        return MsgspecResponse(task_or_404(task_id))

    @app.post("/tasks/{task_id}/cancel", status_code=202, dependencies=[Depends(authorise)])
    async def cancel_task(task_id: str) -> MsgspecResponse:
        task = task_or_404(task_id)
        if task.state in FINAL:
            raise HTTPException(409, f"task {task_id} already ended ({task.state})")
        return MsgspecResponse(await asyncio.to_thread(core.executor.cancel, task_id), status_code=202)

    @app.post("/tasks/{task_id}/answer", status_code=202, dependencies=[Depends(authorise)])
    async def answer_task(task_id: str, body: AnswerRequest) -> MsgspecResponse:
        """Reply to a task's clarification question ("the red one"); the task is planned again and queued."""
        task = task_or_404(task_id)
        if task.state != "needs_clarification":
            raise HTTPException(409, f"task {task_id} asks nothing (state {task.state})")
        return await asyncio.to_thread(_answer, core, metrics, task, body.answer)

    # Both dependencies run before the stream's 200 is sent, so an unknown task or a bad resume point is a 4xx.
    @app.get("/tasks/{task_id}/events", response_class=EventSourceResponse, dependencies=[Depends(task_or_404)])
    async def task_events(
        task_id: str, request: Request, seq: Annotated[int, Depends(resume_after)]
    ) -> AsyncIterator[ServerSentEvent]:
        """The task's log as Server-Sent Events (id = seq; resumable with Last-Event-ID); ends with the task."""
        while not await request.is_disconnected():
            events = await asyncio.to_thread(core.book.wait_events, task_id, seq, 1.0)
            for event in events:
                seq = event.seq
                yield ServerSentEvent(raw_data=msgspec.json.encode(event).decode(), event=event.kind, id=str(seq))
            task = core.book.get(task_id)
            if not events and task is not None and task.state in TERMINAL:
                return

    @app.get("/skills")
    async def skills() -> dict[str, Any]:
        return {"skills": skills_json(), "plan_schema": plan_schema()}

    @app.get("/healthz")
    async def healthz() -> dict[str, Any]:
        return {
            "status": "ok",
            "backend": core.planner.backend.name,
            "robot_state": core.executor.robot_state() is not None,
        }

    @app.get("/metrics")
    async def prometheus() -> Response:
        counts: dict[str, int] = {}
        for t in core.book.list_tasks(limit=100_000):
            counts[t.state] = counts.get(t.state, 0) + 1
        for state in ("queued", "running", "replanning", *sorted(TERMINAL)):
            metrics.tasks.labels(state).set(counts.get(state, 0))
        metrics.goals.set(core.executor.goals_sent)
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    return app


def resume_after(
    last_event_id: Annotated[str | None, Header()] = None, after: Annotated[int, Query(ge=0, le=MAX_SEQ)] = 0
) -> int:
    """The seq an event stream resumes after: Last-Event-ID (as sent by EventSource), else ``after``."""
    if not last_event_id:
        return after
    if not (last_event_id.isascii() and last_event_id.isdigit()) or int(last_event_id) > MAX_SEQ:
        raise HTTPException(422, f"Last-Event-ID must be an event seq (0 to {MAX_SEQ}), got {last_event_id!r}")
    return int(last_event_id)


def _refusal(outcome: PlanOutcome, instruction: str) -> HTTPException:
    return HTTPException(422, {"reason": outcome.error, "instruction": instruction, "attempts": outcome.attempts})


def _view(core: PlannerCore, metrics: Metrics) -> MapView:
    """Blocking: the map as the planner reads it; raises 503 when the map is down."""
    try:
        return MapView(core.map_source.snapshot(), core.user_xy, synonyms=core.synonyms)
    except MapUnavailable as e:
        metrics.submitted.labels("map_unavailable").inc()
        raise HTTPException(503, f"the map is unavailable: {e}") from e


def _outcome(
    core: PlannerCore,
    metrics: Metrics,
    instruction: str,
    answers: tuple[str, ...] = (),
    view: MapView | None = None,
    chosen: str | None = None,
) -> tuple[PlanOutcome, MapView]:
    """Blocking: snapshot the map (unless ``view`` is one) and plan on it; raises 503 (map or backend down)."""
    if view is None:
        view = _view(core, metrics)
    try:
        prompt = core.map_source.prompt()
    except MapUnavailable:
        prompt = None
    state = core.executor.robot_state()
    request = PlanRequest(
        instruction=instruction,
        view=view,
        holding=core.executor.holding(view),
        robot_xy=None if state is None else (state.T_map_base[3], state.T_map_base[7]),
        answers=answers,
        map_prompt=prompt,
        chosen=chosen,
    )
    t0 = time.perf_counter()
    outcome = core.planner.plan(request)
    metrics.planning.labels(outcome.backend).observe(time.perf_counter() - t0)
    if outcome.status == "unavailable":
        metrics.submitted.labels(outcome.status).inc()
        raise HTTPException(503, f"the planner backend is unavailable: {outcome.error}")
    return outcome, view


def _answer(core: PlannerCore, metrics: Metrics, task: TaskRecord, answer: str) -> MsgspecResponse:
    """Blocking: plan the task's instruction again with the answer and queue it, or ask again. An answer
    naming one of the candidates the question after a search offered takes that object; a "no" to an
    offer starts the search for the exact object (as a new task does), or ends a task that searched."""
    answers = (*task.answers, answer)

    def record(t: TaskRecord) -> str:
        t.answers.append(answer)
        return f"answer: {answer}"

    core.book.update(task.id, record)
    view = _view(core, metrics)
    offered = [view.objects[i] for i in _asked_candidates(task) if i in view.objects]
    verdict = accepted(offered, [answer], view) if offered else None
    if offered and (verdict is None or len(verdict) > 1):
        # the question named these: planning again could take something close it did not name
        again = core.book.update(task.id, lambda t: "the answer picks none of them; asking again")
        return MsgspecResponse(again, status_code=202)
    chosen = verdict[0].id if verdict else None
    outcome, _ = _outcome(core, metrics, task.instruction, answers, view, chosen)
    metrics.submitted.labels(outcome.status).inc()
    if outcome.status == "failed" and outcome.missing is not None and not task.search_plans:
        search = core.executor.search_plan(view, outcome.missing)
        if search is not None:
            core.book.add_plan(task.id, search, search=True)
            queued = core.book.transition(task.id, "queued", "declined; searching", question=None)
            core.executor.submit(task.id)
            return MsgspecResponse(queued, status_code=202)
    if outcome.status == "failed" and (verdict == [] or outcome.missing is not None):  # declined, nowhere to look
        ended = core.book.transition(
            task.id, "failed", f"answered: {outcome.error}", error=outcome.error, question=None
        )
        return MsgspecResponse(ended, status_code=202)
    if outcome.status == "failed":
        raise _refusal(outcome, task.instruction)
    if outcome.status == "clarify":
        question = outcome.question

        def ask(t: TaskRecord) -> str:
            t.question = question
            return f"still ambiguous: {question}"

        return MsgspecResponse(core.book.update(task.id, ask), status_code=202)
    plan = outcome.plan
    core.book.add_plan(task.id, plan.steps if plan is not None else [], reasoning=_reasoning(outcome))
    queued = core.book.transition(task.id, "queued", "answered; queued", question=None)
    core.executor.submit(task.id)
    return MsgspecResponse(queued, status_code=202)


def _asked_candidates(task: TaskRecord) -> list[str]:
    """The objects the task's question after a fruitless search named, in its order (none otherwise)."""
    last = task.explanations[-1] if task.explanations else None
    return list(last.objects) if last is not None and last.reason == "not_found" else []


def _reasoning(outcome: PlanOutcome) -> str | None:
    return outcome.plan.reasoning or None if outcome.plan is not None else None


def _submit(core: PlannerCore, metrics: Metrics, instruction: str) -> MsgspecResponse:
    """Blocking: snapshot, plan, create the task, queue it. An object that no map object fits is searched
    for (the task's first plan is a search: services/planner/search.py), also when something close could be
    offered (the question comes after a fruitless search); with searching off or nowhere to look it is a
    422, or the offer's question."""
    outcome, view = _outcome(core, metrics, instruction)
    if outcome.missing is not None:
        search = core.executor.search_plan(view, outcome.missing)
        if search is not None:
            metrics.submitted.labels("search").inc()
            task = core.book.create(instruction, outcome.backend, search, search=True)
            core.executor.submit(task.id)
            return MsgspecResponse(task, status_code=202)
    metrics.submitted.labels(outcome.status).inc()
    if outcome.status == "failed":
        raise _refusal(outcome, instruction)
    if outcome.status == "clarify":
        task = core.book.create(instruction, outcome.backend, state="needs_clarification", question=outcome.question)
        return MsgspecResponse(task, status_code=202)
    steps = outcome.plan.steps if outcome.plan is not None else []
    task = core.book.create(instruction, outcome.backend, steps, reasoning=_reasoning(outcome))
    core.executor.submit(task.id)
    return MsgspecResponse(task, status_code=202)
