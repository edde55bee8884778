"""The rules backend on the shipped worlds: >= 40 instruction forms, grounding failures, clarifications."""

from __future__ import annotations

import msgspec
import pytest

from services.planner.clauses import normalise
from services.planner.grounding import AmbiguityError, GroundingError
from services.planner.mapview import MapView
from services.planner.planning import TaskPlanner, Uncertainty
from services.planner.request import PlanRequest
from services.planner.rules import RulesBackend, parse_command
from services.planner.validator import validate
from tests.planner.golden import scene, view

DELIVER = "GOTO {o}, PICK {o}, GOTO user, HANDOVER user"


def place(o: str, s: str) -> str:
    return f"GOTO {o}, PICK {o}, GOTO {s}, PLACE {s}"


# (world, instruction, expected steps as "SKILL target" joined by ", ")
CASES: list[tuple[str, str, str]] = [
    ("apartment", "bring me the blue bottle", DELIVER.format(o="bottle-1")),
    ("apartment", "Bring me the red cup, please.", DELIVER.format(o="cup-1")),
    ("apartment", "could you fetch the yellow mug", DELIVER.format(o="mug-1")),
    ("apartment", "fetch me the banana", DELIVER.format(o="banana-1")),
    ("apartment", "get me the apple", DELIVER.format(o="apple-1")),
    ("apartment", "give me the remote", DELIVER.format(o="remote-1")),
    ("apartment", "hand me the blue book", DELIVER.format(o="book-1")),
    ("apartment", "bring the bowl to me", DELIVER.format(o="bowl-1")),
    ("apartment", "take the red book to me", DELIVER.format(o="book-2")),
    ("apartment", "bring me the bottle from the bedroom", DELIVER.format(o="bottle-3")),
    ("apartment", "bring me the bottle in the living room", DELIVER.format(o="bottle-2")),
    ("apartment", "bring me the bottle on the shelf", DELIVER.format(o="bottle-2")),
    ("apartment", "bring me the cup on the kitchen counter", DELIVER.format(o="cup-2")),
    ("apartment", "bring me the cup next to the banana", DELIVER.format(o="cup-1")),
    ("apartment", "bring me the biggest box", DELIVER.format(o="box-1")),
    ("apartment", "bring me the small box", DELIVER.format(o="box-2")),
    ("apartment", "bring me the living room box", DELIVER.format(o="box-2")),
    ("apartment", "pick up the red cup", "GOTO cup-1, PICK cup-1"),
    ("apartment", "pick the apple up", "GOTO apple-1, PICK apple-1"),
    ("apartment", "grab the white bottle", "GOTO bottle-3, PICK bottle-3"),
    ("apartment", "take the banana", "GOTO banana-1, PICK banana-1"),
    ("apartment", "grasp the mug", "GOTO mug-1, PICK mug-1"),
    ("apartment", "put the red cup on the counter", place("cup-1", "counter-1")),
    ("apartment", "place the blue book on the bed", place("book-1", "bed-1")),
    ("apartment", "move the banana to the living room table", place("banana-1", "table-2")),
    ("apartment", "move the bottle on the shelf to the kitchen table", place("bottle-2", "table-1")),
    ("apartment", "put the mug in the kitchen", place("mug-1", "table-1")),
    ("apartment", "take the apple to the bedroom", place("apple-1", "desk-1")),
    ("apartment", "put the remote onto the sofa", place("remote-1", "sofa-1")),
    ("apartment", "pick up the red book and put it on the desk", place("book-2", "desk-1")),
    ("apartment", "grab the banana and bring it to me", DELIVER.format(o="banana-1")),
    ("apartment", "take the bowl, then put it on the table in the living room", place("bowl-1", "table-2")),
    ("apartment", "go to the bedroom", "GOTO bedroom"),
    ("apartment", "go to the living-room", "GOTO living"),
    ("apartment", "navigate to the bathroom", "GOTO bathroom"),
    ("apartment", "move to the kitchen", "GOTO kitchen"),
    ("apartment", "go to the sofa", "GOTO sofa-1"),
    ("apartment", "come here", "GOTO user"),
    ("apartment", "come to me", "GOTO user"),
    ("apartment", "look at the plant", "GOTO plant-1, LOOK_AT plant-1"),
    ("apartment", "find the white bottle", "GOTO bottle-3, LOOK_AT bottle-3"),
    ("apartment", "where is the red book?", "GOTO book-2, LOOK_AT book-2"),
    ("apartment", "hey robot, please bring me the black remote control now", DELIVER.format(o="remote-1")),
    ("apartment", "bring me a bottle", DELIVER.format(o="bottle-1")),
    ("apartment", "could you put the blue book back on the bed", place("book-1", "bed-1")),
    ("apartment", "bring me the big box and the apple", DELIVER.format(o="box-1") + ", " + DELIVER.format(o="apple-1")),
    ("apartment", "give the remote to me", DELIVER.format(o="remote-1")),
    ("apartment", "go back to the kitchen", "GOTO kitchen"),
    ("apartment", "I need the blue book", DELIVER.format(o="book-1")),
    ("apartment", "get the banana for me", DELIVER.format(o="banana-1")),
    ("apartment", "can I have the apple?", DELIVER.format(o="apple-1")),
    ("apartment", "bring me my favourite yellow mug", DELIVER.format(o="mug-1")),
    ("office", "bring me the white mug", DELIVER.format(o="mug-1")),
    ("office", "bring me the mug from the kitchenette", DELIVER.format(o="mug-3")),
    ("office", "put the green bottle on the desk in the open office", None),  # two desks: ambiguous support
    ("office", "put the green bottle on the counter in the kitchenette", place("bottle-1", "counter-2")),
    ("office", "fetch the phone", DELIVER.format(o="phone-1")),
    ("office", "take the green book to the meeting room", place("book-2", "table-1")),
    ("office", "go to the meeting room", "GOTO meeting"),
    ("office", "bring me the big box", DELIVER.format(o="box-1")),
    ("office", "bring me the box on the counter", DELIVER.format(o="box-2")),
    ("office", "grab the green apple", "GOTO apple-1, PICK apple-1"),
    ("hospital", "bring me the cup in ward b", DELIVER.format(o="cup-2")),
    ("hospital", "bring me the blue cup", DELIVER.format(o="cup-3")),
    ("hospital", "put the book on the table in ward b", place("book-1", "table-2")),
    ("hospital", "go to the nurse station", "GOTO station"),
    ("hospital", "bring me the water bottle from ward a", DELIVER.format(o="bottle-1")),
    ("hospital", "take the white bowl to the nurse station", place("bowl-1", "counter-1")),
    ("hospital", "give me the cellphone", DELIVER.format(o="phone-1")),
    ("hospital", "bring the brown box to me", DELIVER.format(o="box-2")),
]


def steps_text(world: str, instruction: str) -> str:
    v = view(world)
    request = PlanRequest(instruction, v, robot_xy=scene(world)["robot_xy"])
    plan = RulesBackend().propose(request, [])
    assert validate(plan, request) == []
    return ", ".join(f"{s.skill} {s.target}" for s in plan.steps)


@pytest.mark.parametrize(("world", "instruction", "expected"), [c for c in CASES if c[2] is not None])
def test_instruction_forms_ground_to_the_expected_plan(world: str, instruction: str, expected: str) -> None:
    assert steps_text(world, instruction) == expected


def test_there_are_at_least_forty_distinct_forms() -> None:
    assert len({normalise(c[1], view(c[0])) for c in CASES}) >= 40


def test_placing_on_one_of_two_desks_asks_which() -> None:
    with pytest.raises(AmbiguityError) as err:
        steps_text("office", "put the green bottle on the desk in the open office")
    assert "Which desk" in err.value.question
    assert set(err.value.candidates) == {"desk-1", "desk-2"}


def test_the_bottle_among_three_asks_a_question_naming_where_each_is() -> None:
    with pytest.raises(AmbiguityError) as err:
        steps_text("apartment", "bring me the bottle")
    assert err.value.candidates == ["bottle-1", "bottle-2", "bottle-3"]
    assert "kitchen table" in err.value.question and "living room shelf" in err.value.question


@pytest.mark.parametrize(
    ("instruction", "needle"),
    [
        ("bring me the green bottle", "no object matching 'green bottle'"),
        ("pick up the guitar", "no object class in it"),
        ("go to the garage", "no room named 'garage'"),
        ("dance for me", "do not know how to"),
        ("pick up the sofa", "a sofa can't be carried"),
        ("put the apple in the bowl", "a bowl can't have things put on it"),
        ("put it on the table", "cannot tell what 'it' refers to"),
    ],
)
def test_ungroundable_instructions_say_what_did_not_match(instruction: str, needle: str) -> None:
    with pytest.raises(GroundingError) as err:
        steps_text("apartment", instruction)
    assert needle in str(err.value)


def test_held_object_is_not_picked_again_and_it_means_the_held_object() -> None:
    v = view("apartment")
    request = PlanRequest("put it on the counter", v, holding="cup-1")
    plan = RulesBackend().propose(request, [])
    assert [(s.skill, s.target, s.object) for s in plan.steps] == [
        ("GOTO", "counter-1", None),
        ("PLACE", "counter-1", "cup-1"),
    ]
    again = RulesBackend().propose(PlanRequest("bring me the red cup", v, holding="cup-1"), [])
    assert [s.skill for s in again.steps] == ["GOTO", "HANDOVER"]


def test_picking_while_holding_something_else_is_refused() -> None:
    with pytest.raises(GroundingError, match="already holds"):
        RulesBackend().propose(PlanRequest("bring me the banana", view("apartment"), holding="cup-1"), [])


def test_uncertain_or_stale_targets_are_looked_at_before_picking() -> None:
    planner = TaskPlanner(RulesBackend(), uncertainty=Uncertainty(std_m=0.12, age_s=120.0))
    v = view("apartment")
    noisy = planner.plan(PlanRequest("bring me the phone", v))  # std 0.25 m
    stale = planner.plan(PlanRequest("bring me the plate", v))  # last seen 400 s ago
    fresh = planner.plan(PlanRequest("bring me the banana", v))
    assert noisy.plan is not None and stale.plan is not None and fresh.plan is not None
    assert [s.skill for s in noisy.plan.steps][:3] == ["GOTO", "LOOK_AT", "PICK"]
    assert [s.skill for s in stale.plan.steps][:3] == ["GOTO", "LOOK_AT", "PICK"]
    assert "LOOK_AT" not in [s.skill for s in fresh.plan.steps]
    forced = planner.plan(PlanRequest("bring me the banana", v, look_again=frozenset({"banana-1"})))
    assert forced.plan is not None and [s.skill for s in forced.plan.steps][1] == "LOOK_AT"


def test_task_planner_reports_clarify_and_failed_outcomes() -> None:
    planner = TaskPlanner(RulesBackend())
    v = view("apartment")
    assert planner.plan(PlanRequest("bring me the bottle", v)).status == "clarify"
    offered = planner.plan(PlanRequest("bring me the green bottle", v))
    assert offered.status == "clarify" and offered.question is not None
    assert offered.question.startswith("There is no green bottle;"), offered.question
    failed = planner.plan(PlanRequest("bring me the toothbrush", v))
    assert failed.status == "failed" and failed.error is not None and "'toothbrush'" in failed.error
    assert failed.missing is not None and failed.missing.label == "toothbrush"  # searched for, not refused
    assert failed.attempts == 1


def test_clauses_split_on_and_then() -> None:
    clauses = parse_command("Pick up the cup and then bring it to me", view("apartment"))
    assert [c.kind for c in clauses] == ["pick", "deliver"]


def test_a_support_that_failed_is_not_chosen_again_for_a_room() -> None:
    v = view("apartment")
    first = RulesBackend().propose(PlanRequest("take the apple to the bedroom", v), [])
    again = RulesBackend().propose(PlanRequest("take the apple to the bedroom", v, avoid=frozenset({"desk-1"})), [])
    assert first.steps[-1].target == "desk-1" and again.steps[-1].target == "bed-1"


@pytest.mark.parametrize(
    ("answers", "target"),
    [
        (("the red one",), "bottle-2"),
        (("the one in the bedroom",), "bottle-3"),
        (("bottle-1",), "bottle-1"),
        (("blue",), "bottle-1"),
        (("the kitchen one",), "bottle-1"),
        (("the green one", "the red bottle"), "bottle-2"),
    ],
)
def test_answers_to_which_bottle_narrow_the_referent(answers: tuple[str, ...], target: str) -> None:
    outcome = TaskPlanner(RulesBackend()).plan(PlanRequest("bring me the bottle", view("apartment"), answers=answers))
    assert outcome.status == "ok" and outcome.plan is not None and outcome.plan.steps[1].target == target


def test_an_answer_that_fits_nothing_asks_again() -> None:
    outcome = TaskPlanner(RulesBackend()).plan(
        PlanRequest("bring me the bottle", view("apartment"), answers=("the green one",))
    )
    assert outcome.status == "clarify"


def test_support_phrases_fall_back_to_geometry_when_the_map_has_no_on_relations() -> None:
    v = view("apartment")
    bare = msgspec.structs.replace(v.snapshot, relations=[r for r in v.snapshot.relations if r.predicate != "on"])
    plain = MapView(bare, v.user_xy)
    plan = RulesBackend().propose(PlanRequest("bring me the bottle on the shelf", plain), [])
    assert plan.steps[1].target == "bottle-2"
    assert plain.describe("cup-2") == "the blue cup on the kitchen counter"


def test_a_rarely_seen_duplicate_does_not_make_the_well_seen_object_ambiguous() -> None:
    v = view("apartment")
    book = next(o for o in v.snapshot.objects if o.id == "book-2")  # the red book
    ghost = msgspec.structs.replace(
        book, id="book-9", position=[book.position[0] + 0.6, book.position[1], 0.4], observations=book.observations // 5
    )
    rival = msgspec.structs.replace(ghost, observations=book.observations // 2)
    planner = TaskPlanner(RulesBackend())
    for other, expected in ((ghost, "ok"), (rival, "clarify")):
        snap = msgspec.structs.replace(v.snapshot, objects=[*v.snapshot.objects, other])
        outcome = planner.plan(PlanRequest("bring me the red book", MapView(snap, v.user_xy)))
        assert outcome.status == expected, (other.observations, book.observations, outcome)
        if expected == "ok":
            assert outcome.plan is not None and outcome.plan.steps[1].target == "book-2"


def test_a_colour_read_differently_under_the_light_is_offered_and_taken_only_after_a_yes() -> None:
    v = view("apartment")
    bottle = next(o for o in v.snapshot.objects if o.id == "bottle-3")  # the white bottle in the bedroom
    grey = msgspec.structs.replace(bottle, attributes={**bottle.attributes, "colour": "grey"})
    snap = msgspec.structs.replace(v.snapshot, objects=[grey if o.id == "bottle-3" else o for o in v.snapshot.objects])
    planner = TaskPlanner(RulesBackend())
    instruction = "bring me the white bottle from the bedroom"
    asked = planner.plan(PlanRequest(instruction, MapView(snap, v.user_xy)))
    assert asked.status == "clarify" and asked.plan is None, asked
    assert asked.question == (
        "There is no white bottle in the bedroom; there is a grey bottle on the bedroom desk. Shall I bring that one?"
    )
    yes = planner.plan(PlanRequest(instruction, MapView(snap, v.user_xy), answers=("yes",)))
    assert yes.plan is not None and yes.plan.steps[1].target == "bottle-3", yes
    no = planner.plan(PlanRequest(instruction, MapView(snap, v.user_xy), answers=("no, thanks",)))
    assert no.status == "failed" and no.missing is not None  # declined: the white one is searched for
    # an exact colour wins over a similar one, without a question
    white = msgspec.structs.replace(bottle, id="bottle-8", position=[bottle.position[0] + 0.3, *bottle.position[1:]])
    both = msgspec.structs.replace(snap, objects=[*snap.objects, white])
    exact = planner.plan(PlanRequest(instruction, MapView(both, v.user_xy)))
    assert exact.plan is not None and exact.plan.steps[1].target == "bottle-8", exact


def test_the_same_object_in_another_room_is_offered_not_taken() -> None:
    planner = TaskPlanner(RulesBackend())
    asked = planner.plan(PlanRequest("bring me the red book from the kitchen", view("apartment")))
    assert asked.status == "clarify"
    assert asked.question == "The red book is on the living room shelf, not in the kitchen. Shall I bring that one?"
    taken = planner.plan(PlanRequest("bring me the red book from the kitchen", view("apartment"), answers=("yes",)))
    assert taken.plan is not None and taken.plan.steps[1].target == "book-2"


def test_several_offers_are_told_apart_and_an_answer_picks_one() -> None:
    planner = TaskPlanner(RulesBackend())
    asked = planner.plan(PlanRequest("pick up the cup in the bathroom", view("apartment")))
    assert asked.status == "clarify" and asked.question is not None
    assert asked.question.startswith("There is no cup in the bathroom; there are the red cup on the kitchen table and")
    assert asked.question.endswith("Shall I take one of them, and which?")
    picked = planner.plan(PlanRequest("pick up the cup in the bathroom", view("apartment"), answers=("the blue one",)))
    assert picked.plan is not None and picked.plan.steps[-1].target == "cup-2"
    unsure = planner.plan(PlanRequest("pick up the cup in the bathroom", view("apartment"), answers=("yes",)))
    assert unsure.status == "clarify"  # a yes to two offers does not say which


def test_a_close_label_is_offered_when_the_label_is_absent() -> None:
    v = view("office")
    cups = {o.id for o in v.snapshot.objects if o.label == "cup"}
    snap = msgspec.structs.replace(v.snapshot, objects=[o for o in v.snapshot.objects if o.label != "mug"])
    asked = TaskPlanner(RulesBackend()).plan(PlanRequest("bring me a mug", MapView(snap, v.user_xy)))
    assert asked.status == "clarify" and asked.question is not None and asked.question.startswith("There is no mug;")
    assert cups, "the office map holds cups"
