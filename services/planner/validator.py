"""One validator for every backend's plans: skills, ids, preconditions and ambiguous referents (pure)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from services.planner.grounding import MAX_OFFERS, Referent, accepted, candidates, matches, offer_question, offers
from services.planner.mapview import MapView, is_furniture, is_graspable
from services.planner.phrasing import cannot_carry, cannot_hold
from services.planner.request import PlanRequest
from services.planner.rules import referents
from services.planner.skills import SKILLS_BY_NAME, USER, Plan

IssueCode = Literal[
    "unknown_skill", "unknown_id", "wrong_argument", "precondition", "ambiguous", "substitute", "empty_plan"
]
ASKING: frozenset[str] = frozenset({"ambiguous", "substitute"})  # issues the user settles, not the backend


@dataclass(frozen=True)
class Issue:
    """One reason a plan cannot run; ``step`` is the 0-based step index (-1: the plan as a whole)."""

    code: IssueCode
    step: int
    message: str
    question: str | None = None  # for ``ambiguous`` and ``substitute``: what to ask the user

    def __str__(self) -> str:
        where = "plan" if self.step < 0 else f"step {self.step + 1}"
        return f"{where}: {self.message}"


def validate(plan: Plan, request: PlanRequest) -> list[Issue]:
    """Every issue of ``plan`` for ``request`` (empty: the plan may run). A plan that asks a
    question instead of acting is valid when it has no steps."""
    view = request.view
    if plan.question:
        return [] if not plan.steps else [Issue("wrong_argument", -1, "a plan with a question must have no steps")]
    if not plan.steps:
        return [Issue("empty_plan", -1, "the plan has no steps and asks no question")]
    issues: list[Issue] = []
    at = request.start_room
    holding = request.holding
    for i, step in enumerate(plan.steps):
        spec = SKILLS_BY_NAME.get(step.skill)
        if spec is None:
            issues.append(
                Issue("unknown_skill", i, f"unknown skill {step.skill!r} (known: {', '.join(SKILLS_BY_NAME)})")
            )
            continue
        unknown = [x for x in (step.target, step.object) if x is not None and x not in view.ids()]
        if unknown:
            issues.append(Issue("unknown_id", i, f"{step.skill} names {unknown[0]!r}, which is not in the map"))
            continue
        issues.extend(_check_step(i, step.skill, step.target, step.object, at, holding, view))
        if step.skill == "GOTO":
            at = step.target
        elif step.skill == "PICK":
            holding = step.target
        elif step.skill in ("PLACE", "HANDOVER"):
            holding = None
    issues.extend(_ambiguities(plan, request))
    issues.extend(_substitutions(plan, request))
    return issues


def _check_step(
    i: int, skill: str, target: str, obj: str | None, at: str | None, holding: str | None, view: MapView
) -> list[Issue]:
    out: list[Issue] = []

    def need(cond: bool, code: IssueCode, message: str) -> None:
        if not cond:
            out.append(Issue(code, i, message))

    target_obj = view.objects.get(target)
    if skill == "GOTO":
        need(target != holding, "precondition", f"GOTO {target}: the robot holds it")
        need(target != USER or view.user_xy is not None, "precondition", "GOTO user: the user's position is unknown")
        return out
    if skill == "LOOK_AT":
        need(target_obj is not None, "wrong_argument", f"LOOK_AT {target}: not an object")
        if target_obj is not None:
            support = view.support_of(target)
            near = {x for x in (target, view.room_of(target_obj), support.id if support else None) if x is not None}
            need(at in near, "precondition", f"LOOK_AT {target}: the robot is not at it (GOTO {target} first)")
        return out
    if skill == "PICK":
        need(target_obj is not None, "wrong_argument", f"PICK {target}: not an object")
        if target_obj is None:
            return out
        need(is_graspable(target_obj), "wrong_argument", f"PICK {target}: {cannot_carry(view, target_obj)}")
        need(holding is None, "precondition", f"PICK {target}: the gripper already holds {holding}")
        need(at == target, "precondition", f"PICK {target}: the robot is not at it (GOTO {target} first)")
        return out
    carried = obj or holding
    need(holding is not None, "precondition", f"{skill}: the gripper is empty (PICK something first)")
    need(obj is None or obj == holding, "precondition", f"{skill}: the robot holds {holding}, not {obj}")
    if skill == "PLACE":
        need(
            target_obj is not None and is_furniture(target_obj),
            "wrong_argument",
            f"PLACE {carried} on {target}: "
            + (cannot_hold(view, target_obj) if target_obj is not None else "not furniture"),
        )
    else:
        need(target == USER, "wrong_argument", f"HANDOVER to {target}: only the user can take objects")
        need(view.user_xy is not None, "precondition", "HANDOVER: the user's position is unknown")
    need(at == target, "precondition", f"{skill} at {target}: the robot is not there (GOTO {target} first)")
    return out


def _substitutions(plan: Plan, request: PlanRequest) -> list[Issue]:
    """Steps that act on another object than the one the instruction names (the rules backend's grounding
    holds every backend to it): when nothing fits the phrase, acting on what comes close (another colour,
    room or label) is a question for the user, unless an answer already took it; when something fits, acting
    on another object of its kind is wrong."""
    view = request.view
    readings = referents(request.instruction, view)
    out: list[Issue] = []
    for i, step in enumerate(plan.steps):
        obj = view.objects.get(step.target) if step.skill in ("PICK", "LOOK_AT") else None
        if obj is None or obj.id in (request.tracked, request.holding, request.chosen) or is_furniture(obj):
            continue
        related = [ref for group in readings for ref in group if _related(ref, view.label(obj), view)]
        if not related or any(obj.id in {o.id for o in matches(ref, view)} for ref in related):
            continue
        ref = related[0]
        since = request.new_since_ns
        anywhere = [replace(r, room=None, support=None, near=None) for r in related]
        if since is not None and obj.first_seen_ns >= since and any(obj in matches(r, view) for r in anywhere):
            continue  # the lost object, seen again elsewhere since the task started (the rules backend's choice)
        exact = matches(ref, view)
        if exact:
            named = ", ".join(view.describe(o.id) for o in exact[:MAX_OFFERS])
            out.append(
                Issue("wrong_argument", i, f"{step.skill} {obj.id}: the instruction's {ref.phrase()!r} is {named}")
            )
            continue
        close = offers(ref, view, request.robot_xy)
        if close is None or obj.id not in {o.id for o in close[1]}:
            continue
        verdict = accepted(close[1], request.answers, view)
        if verdict is not None and obj.id in {o.id for o in verdict}:
            continue  # the user said yes to it
        offered = [obj]
        if not request.similar_colours:  # a search for the named object is on: what comes close is not it
            out.append(Issue("wrong_argument", i, f"{step.skill} {obj.id}: nothing is {ref.phrase()!r} yet"))
            continue
        act = "bring" if any(s.skill == "HANDOVER" for s in plan.steps) else "take"
        out.append(
            Issue(
                "substitute",
                i,
                f"{step.skill} {obj.id}: nothing is {ref.phrase()!r}; {view.describe(obj.id)} is another object",
                offer_question(ref, close[0], offered, view, act),
            )
        )
    return out


def _related(ref: Referent, label: str, view: MapView) -> bool:
    """Whether an object of ``label`` could be what ``ref`` names or is offered for it."""
    return (
        ref.kind == "object"
        and ref.label is not None
        and (label == ref.label or label in view.synonyms.close_labels(ref.label))
    )


def _ambiguities(plan: Plan, request: PlanRequest) -> list[Issue]:
    """A plan that acts on one of several objects a definite phrase fits ("the bottle") guessed."""
    used = {s.target for s in plan.steps} | {s.object for s in plan.steps if s.object}
    out: list[Issue] = []
    for readings in referents(request.instruction, request.view):
        found_per_reading = [
            candidates(ref, matches(ref, request.view), request.answers, request.view) for ref in readings
        ]
        if any(len(found) <= 1 or not ref.definite for ref, found in zip(readings, found_per_reading, strict=True)):
            continue  # one reading names a single object: not ambiguous
        ref, found = readings[0], found_per_reading[0]
        if request.tracked in used and request.tracked in {o.id for o in found}:
            continue  # the object the task was already acting on
        if used & {o.id for o in found}:
            if request.holding in {o.id for o in found}:
                continue  # the held one is the obvious referent
            options = [request.view.describe(o.id) for o in found]
            question = f"Which {ref.label} do you mean: " + ", ".join(options[:-1]) + f" or {options[-1]}?"
            out.append(
                Issue(
                    "ambiguous",
                    -1,
                    f"{ref.phrase()!r} fits {len(found)} objects ({', '.join(o.id for o in found)}); ask which",
                    question,
                )
            )
    return out
