"""The one validator every backend's plans pass, and the skill catalogue and schema."""

from __future__ import annotations

import msgspec
import pytest

from services.planner.planning import TaskPlanner
from services.planner.request import PlanRequest, Rejection
from services.planner.skills import SKILL_NAMES, Plan, Step, decode_plan, inline_refs, plan_schema, skills_json
from services.planner.validator import validate
from tests.planner.golden import view


def codes(steps: list[tuple[str, str, str | None]], instruction: str = "do it", holding: str | None = None) -> list:
    plan = Plan(steps=[Step(skill=s, target=t, object=o) for s, t, o in steps])
    return [(i.code, i.step) for i in validate(plan, PlanRequest(instruction, view("apartment"), holding=holding))]


def test_a_grounded_plan_passes() -> None:
    steps = [("GOTO", "cup-1", None), ("PICK", "cup-1", None), ("GOTO", "user", None), ("HANDOVER", "user", "cup-1")]
    assert codes(steps, "bring me the red cup") == []


def test_unknown_skill_and_hallucinated_ids_are_named() -> None:
    assert codes([("FLY", "kitchen", None)]) == [("unknown_skill", 0)]
    assert codes([("GOTO", "bottle-9", None)]) == [("unknown_id", 0)]
    issues = validate(Plan(steps=[Step(skill="GOTO", target="bottle-9")]), PlanRequest("x", view("apartment")))
    assert "'bottle-9', which is not in the map" in str(issues[0])


@pytest.mark.parametrize(
    ("steps", "expected"),
    [
        ([("PICK", "cup-1", None)], [("precondition", 0)]),  # not at the cup
        ([("GOTO", "table-1", None), ("PICK", "table-1", None)], [("wrong_argument", 1)]),
        ([("GOTO", "counter-1", None), ("PLACE", "counter-1", None)], [("precondition", 1)]),  # empty gripper
        ([("GOTO", "cup-1", None), ("PICK", "cup-1", None), ("HANDOVER", "user", "cup-1")], [("precondition", 2)]),
        ([("GOTO", "cup-1", None), ("PICK", "cup-1", None), ("GOTO", "cup-2", None), ("PICK", "cup-2", None)],
         [("precondition", 3)]),
        ([("GOTO", "cup-1", None), ("PICK", "cup-1", None), ("GOTO", "bottle-1", None), ("PLACE", "bottle-1", None)],
         [("wrong_argument", 3)]),
        ([("LOOK_AT", "plant-1", None)], [("precondition", 0)]),
        ([("GOTO", "kitchen", None), ("LOOK_AT", "kitchen", None)], [("wrong_argument", 1)]),
    ],
)  # fmt: skip
def test_unmet_preconditions_are_reported_per_step(steps: list, expected: list) -> None:
    assert codes(steps) == expected


def test_holding_is_taken_from_the_request() -> None:
    assert codes([("GOTO", "user", None), ("HANDOVER", "user", "cup-1")], holding="cup-1") == []
    assert codes([("GOTO", "cup-1", None)], holding="cup-1") == [("precondition", 0)]


def test_guessing_one_of_three_bottles_is_ambiguous() -> None:
    plan = Plan(steps=[Step(skill="GOTO", target="bottle-2"), Step(skill="PICK", target="bottle-2")])
    issues = validate(plan, PlanRequest("pick up the bottle", view("apartment")))
    assert [i.code for i in issues] == ["ambiguous"]
    assert issues[0].question is not None and issues[0].question.startswith("Which bottle")
    qualified = validate(plan, PlanRequest("pick up the red bottle", view("apartment")))
    assert qualified == []


def test_an_llm_plan_acting_on_a_substitute_becomes_a_question() -> None:
    # no orange cup in the map; the red cup-1 comes close: acting on it needs the user's yes
    plan = Plan(steps=[Step(skill="GOTO", target="cup-1"), Step(skill="PICK", target="cup-1")])
    issues = validate(plan, PlanRequest("pick up the orange cup", view("apartment")))
    assert [(i.code, i.step) for i in issues] == [("substitute", 1)]
    assert (
        issues[0].question == "There is no orange cup; there is a red cup on the kitchen table. Shall I take that one?"
    )
    assert validate(plan, PlanRequest("pick up the orange cup", view("apartment"), answers=("yes",))) == []
    assert validate(plan, PlanRequest("pick up the orange cup", view("apartment"), answers=("no",))) != []
    # while the named cup is searched for, what comes close is simply not it
    searching = validate(plan, PlanRequest("pick up the orange cup", view("apartment"), similar_colours=False))
    assert [i.code for i in searching] == ["wrong_argument"]
    assert validate(plan, PlanRequest("pick up the red cup", view("apartment"))) == []
    # when the named object exists, acting on another of its kind is wrong, not a question
    wrong = validate(plan, PlanRequest("pick up the blue cup", view("apartment")))
    assert [i.code for i in wrong] == ["wrong_argument"] and "cup-2" not in wrong[0].message
    assert "the blue cup on the kitchen counter" in wrong[0].message


def test_the_task_planner_asks_instead_of_running_an_llm_substitute() -> None:
    class Substituting:
        name = "llm"

        def propose(self, request: PlanRequest, rejections: list[Rejection]) -> Plan:
            return Plan(steps=[Step(skill="GOTO", target="cup-1"), Step(skill="PICK", target="cup-1")])

    outcome = TaskPlanner(Substituting()).plan(PlanRequest("pick up the orange cup", view("apartment")))
    assert outcome.status == "clarify" and outcome.plan is None and outcome.attempts == 1
    assert outcome.question is not None and outcome.question.startswith("There is no orange cup;")
    yes = TaskPlanner(Substituting()).plan(PlanRequest("pick up the orange cup", view("apartment"), answers=("yes",)))
    assert yes.status == "ok"


def test_questions_and_empty_plans() -> None:
    request = PlanRequest("bring me the bottle", view("apartment"))
    assert validate(Plan(question="Which bottle?"), request) == []
    assert [i.code for i in validate(Plan(), request)] == ["empty_plan"]


def test_user_position_must_be_known_for_handover() -> None:
    v = view("apartment")
    unknown = type(v)(v.snapshot, None)
    plan = Plan(steps=[Step(skill="GOTO", target="user")])
    assert [i.code for i in validate(plan, PlanRequest("come here", unknown))] == ["precondition"]


def test_skill_catalogue_lists_preconditions_and_effects() -> None:
    skills = skills_json()
    assert [s["name"] for s in skills] == list(SKILL_NAMES)
    assert all(s["preconditions"] and s["effects"] for s in skills)


def test_schema_inlining_removes_defs_and_keeps_the_enum() -> None:
    schema = plan_schema(["cup-1", "user"])
    assert "$defs" in schema and "$ref" in str(schema)
    flat = inline_refs(schema)
    assert "$defs" not in str(flat) and "$ref" not in str(flat)
    assert flat["properties"]["steps"]["items"]["properties"]["target"]["enum"] == ["cup-1", "user"]
    assert "enum" not in plan_schema([f"o{i}" for i in range(1000)])["$defs"]["Step"]["properties"]["target"]
    with pytest.raises(ValueError, match="recursive"):
        inline_refs({"$defs": {"A": {"$ref": "#/$defs/A"}}, "items": {"$ref": "#/$defs/A"}})


def test_decode_plan_refuses_wrong_shapes() -> None:
    assert decode_plan({"steps": [{"skill": "GOTO", "target": "x"}]}).steps[0].target == "x"
    with pytest.raises(msgspec.ValidationError):
        decode_plan({"steps": [{"skill": "GOTO"}]})
    with pytest.raises(msgspec.ValidationError):
        decode_plan({"steps": "GOTO kitchen"})
