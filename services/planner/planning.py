"""The Task Planner: a backend proposes, the validator checks, errors go back for bounded retries (pure)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import msgspec

from services.planner.grounding import AmbiguityError, GroundingError, NotInMapError, Referent, SubstituteOffer
from services.planner.mapview import MapView
from services.planner.request import BackendError, BackendOutputError, PlanRequest, Rejection
from services.planner.skills import Plan, Step
from services.planner.validator import ASKING, Issue, validate

log = logging.getLogger("timesight.planner.planning")


class Backend(Protocol):
    """Turns a request into a plan. ``rejections`` are this request's earlier refused attempts."""

    name: str

    def propose(self, request: PlanRequest, rejections: list[Rejection]) -> Plan: ...


OutcomeStatus = Literal["ok", "clarify", "failed", "unavailable"]


@dataclass(frozen=True)
class PlanOutcome:
    """What planning produced: a runnable plan, a question, or a failure that says why."""

    status: OutcomeStatus
    backend: str
    attempts: int
    latency_s: float
    plan: Plan | None = None
    question: str | None = None
    error: str | None = None
    issues: tuple[Issue, ...] = field(default_factory=tuple)
    # No object in the map fits this one (it can be searched for): a failure, or a question offering what comes close
    missing: Referent | None = None


@dataclass(frozen=True)
class Uncertainty:
    """When to look again before picking: position std above ``std_m`` or last seen over ``age_s`` ago."""

    std_m: float = 0.12
    age_s: float = 120.0


class TaskPlanner:
    """Runs a backend under the validator; blocks for as long as the backend does."""

    def __init__(
        self,
        backend: Backend,
        max_attempts: int = 3,
        uncertainty: Uncertainty | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.backend = backend
        self.max_attempts = max_attempts
        self.uncertainty = uncertainty or Uncertainty()
        self._clock = clock

    def plan(self, request: PlanRequest) -> PlanOutcome:
        t0 = self._clock()
        rejections: list[Rejection] = []
        issues: list[Issue] = []
        name = self.backend.name

        def done(status: OutcomeStatus, attempts: int, **kw: object) -> PlanOutcome:
            return PlanOutcome(status, name, attempts, self._clock() - t0, **kw)  # type: ignore[arg-type]

        for attempt in range(1, self.max_attempts + 1):
            try:
                plan = self.backend.propose(request, rejections)
            except AmbiguityError as e:
                searchable = e.searchable if isinstance(e, SubstituteOffer) else None
                return done("clarify", attempt, question=e.question, error=str(e), missing=searchable)
            except GroundingError as e:
                return done("failed", attempt, error=str(e), missing=e.ref if isinstance(e, NotInMapError) else None)
            except BackendOutputError as e:
                log.info("%s attempt %d: %s", name, attempt, e)
                rejections.append(Rejection(e.raw, (str(e),)))
                issues = []
                continue
            except BackendError as e:
                return done("unavailable", attempt, error=str(e))
            issues = validate(plan, request)
            if issues and all(i.code in ASKING for i in issues) and any(i.code == "substitute" for i in issues):
                asked = next(i for i in issues if i.code == "substitute")
                return done("clarify", attempt, question=asked.question, error=str(asked), issues=tuple(issues))
            if not issues:
                if plan.question:
                    return done("clarify", attempt, question=plan.question, plan=plan)
                refined = add_looks(plan, request.view, self.uncertainty, request.look_again)
                return done("ok", attempt, plan=refined)
            log.info("%s attempt %d rejected: %s", name, attempt, "; ".join(map(str, issues)))
            rejections.append(Rejection(msgspec.json.encode(plan).decode(), tuple(str(i) for i in issues)))
        if issues and all(i.code in ASKING for i in issues):
            return done("clarify", self.max_attempts, question=issues[0].question, issues=tuple(issues))
        reasons = rejections[-1].problems if rejections else ("no attempt",)
        return done(
            "failed",
            self.max_attempts,
            error=f"no valid plan after {self.max_attempts} attempts: " + "; ".join(reasons),
            issues=tuple(issues),
        )


def needs_look(view: MapView, object_id: str, uncertainty: Uncertainty) -> bool:
    """Whether the map's belief about an object is too vague or too old to pick it blind."""
    obj = view.objects.get(object_id)
    if obj is None:
        return False
    return obj.state == "missing" or max(obj.std) > uncertainty.std_m or view.age_s(obj) > uncertainty.age_s


def add_looks(plan: Plan, view: MapView, uncertainty: Uncertainty, force: frozenset[str] = frozenset()) -> Plan:
    """Insert LOOK_AT before each PICK whose target is uncertain (or in ``force``), after its GOTO."""
    steps: list[Step] = []
    for step in plan.steps:
        if (
            step.skill == "PICK"
            and (step.target in force or needs_look(view, step.target, uncertainty))
            and not (steps and steps[-1].skill == "LOOK_AT" and steps[-1].target == step.target)
        ):
            steps.append(Step(skill="LOOK_AT", target=step.target))
        steps.append(step)
    if len(steps) == len(plan.steps):
        return plan
    return Plan(steps=steps, question=plan.question, reasoning=plan.reasoning + " (looks again before picking)")
