"""How people talk, read by the rules backend: phrasings, typos, sentences, open vocabulary, questions."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from services.planner.grounding import AmbiguityError, GroundingError, SubstituteOffer
from services.planner.language import read
from services.planner.mapview import MapView
from services.planner.planning import TaskPlanner
from services.planner.request import PlanRequest
from services.planner.rules import RulesBackend
from services.planner.validator import validate
from shared.vocabulary import canonical_label, load_synonyms
from tests.planner.golden import scene, view

DELIVER = "GOTO {o}, PICK {o}, GOTO user, HANDOVER user"
PICK3 = "GOTO bottle-3, PICK bottle-3"


def place(o: str, s: str) -> str:
    return f"GOTO {o}, PICK {o}, GOTO {s}, PLACE {s}"


def plan_of(world: str, instruction: str, v: MapView | None = None, answers: tuple[str, ...] = ()) -> tuple[str, str]:
    v = v or view(world)
    request = PlanRequest(instruction, v, robot_xy=scene(world)["robot_xy"], answers=answers)
    plan = RulesBackend().propose(request, [])
    assert validate(plan, request) == []
    return ", ".join(f"{s.skill} {s.target}" for s in plan.steps), plan.reasoning


# (world, instruction, expected steps): every phrasing here fails without the reading it names.
PHRASINGS: list[tuple[str, str, str]] = [
    ("apartment", "Okay so, could you bring me the red cup?", DELIVER.format(o="cup-1")),  # lead-in
    ("apartment", "er, could you maybe get me the banana", DELIVER.format(o="banana-1")),  # fillers
    ("apartment", "bring me, um, you know, the apple please", DELIVER.format(o="apple-1")),
    ("apartment", "Would you mind bringing me the apple?", DELIVER.format(o="apple-1")),  # gerund
    ("apartment", "Would you be so kind as to hand me the remote?", DELIVER.format(o="remote-1")),
    ("apartment", "go and look at the plant", "GOTO plant-1, LOOK_AT plant-1"),  # go and
    ("apartment", "bring me the cup that is red", DELIVER.format(o="cup-1")),  # relative clause
    ("apartment", "bring me the bottle which is on the shelf", DELIVER.format(o="bottle-2")),
    ("apartment", "bring me the bottle sitting on the shelf", DELIVER.format(o="bottle-2")),  # reduced relative
    ("apartment", "bring me the cup that sits on the kitchen counter", DELIVER.format(o="cup-2")),
    ("apartment", "There's a red book on the shelf. Take it to the kitchen.", place("book-2", "table-1")),
    ("apartment", "The banana is on the kitchen table. Bring it here, please.", DELIVER.format(o="banana-1")),
    ("apartment", "Walk to the bedroom. Find the white bottle. Pick it up.", "GOTO bedroom, " + PICK3),
    ("apartment", "I go to the kitchen and take the banana", "GOTO kitchen, GOTO banana-1, PICK banana-1"),
    ("apartment", "find the apple and bring it to me", DELIVER.format(o="apple-1")),  # find X and ... it
    ("apartment", "before you bring me the apple, go to the kitchen", "GOTO kitchen, " + DELIVER.format(o="apple-1")),
    ("apartment", "bring me the apple after you go to the bedroom", "GOTO bedroom, " + DELIVER.format(o="apple-1")),
    ("apartment", "put the apple next to the banana", place("apple-1", "table-1")),  # the banana's support
    ("apartment", "put the remote beside the phone", place("remote-1", "sofa-1")),
    ("apartment", "put the banana in front of the plant", place("banana-1", "shelf-1")),
    ("apartment", "set the mug down on the counter", place("mug-1", "counter-1")),
    ("apartment", "the blue book goes on the bed", place("book-1", "bed-1")),
    ("apartment", "bring me the book, not the red one", DELIVER.format(o="book-1")),  # negation
    ("apartment", "bring me a bottle but not the blue one", DELIVER.format(o="bottle-2")),
    ("apartment", "bring me the bule botle", DELIVER.format(o="bottle-1")),  # typos
    ("apartment", "rbing me the bananna", DELIVER.format(o="banana-1")),
    ("apartment", "put the apple in the livingroom", place("apple-1", "table-2")),
    ("apartment", "grab the telephone", "GOTO phone-1, PICK phone-1"),  # synonym
    ("office", "put the green bottle on the desk next to the blue mug", place("bottle-1", "desk-2")),
]


@pytest.mark.parametrize(("world", "instruction", "expected"), PHRASINGS)
def test_phrasings_ground_to_the_expected_plan(world: str, instruction: str, expected: str) -> None:
    assert plan_of(world, instruction)[0] == expected


def test_two_cups_are_brought_one_after_the_other() -> None:
    steps, _ = plan_of("apartment", "bring me two books")
    assert steps.count("HANDOVER user") == 2 and {"PICK book-1", "PICK book-2"} <= set(steps.split(", "))
    with pytest.raises(GroundingError, match="3 apples asked for, and the map holds only 1"):
        plan_of("apartment", "bring me three apples")


def test_a_clause_no_skill_can_do_is_skipped_and_said_so() -> None:
    steps, reasoning = plan_of("apartment", "sit down and bring me the apple")
    assert steps == DELIVER.format(o="apple-1")
    assert "skipped 'sit down': no skill of the robot does that" in reasoning
    with pytest.raises(GroundingError, match="do not know how to 'read the book'"):
        plan_of("apartment", "read the book")  # nothing else to do: refused, saying what


def test_typos_are_read_as_the_known_word_and_reported() -> None:
    v = view("apartment")
    reading = read("bring me the bule botle from the kichen", v)
    assert reading.clauses == ("bring me the blue bottle from the kitchen",)
    assert ("bule", "blue") in reading.corrected and ("kichen", "kitchen") in reading.corrected
    assert "read 'botle' as 'bottle'" in plan_of("apartment", "bring me the botle from the kitchen")[1]


def test_an_unknown_word_is_reported_never_dropped() -> None:
    with pytest.raises(GroundingError, match="I don't know 'flurb'"):
        plan_of("apartment", "bring me the flurb")
    # an unknown modifier may have named another object: the one the rest names is offered, taken on a yes
    with pytest.raises(SubstituteOffer) as offer:
        plan_of("apartment", "bring me the sparkly apple")
    assert offer.value.question == "I don't know 'sparkly'. Shall I bring the red apple on the kitchen counter?"
    steps, reasoning = plan_of("apartment", "bring me the sparkly apple", answers=("yes",))
    assert steps == DELIVER.format(o="apple-1") and "I don't know 'sparkly'" in reasoning


def test_clarification_options_are_told_apart() -> None:
    with pytest.raises(AmbiguityError) as err:
        plan_of("office", "put the green bottle on the desk")
    assert err.value.question == (
        "Which desk do you mean: the open office desk with the white mug on it "
        "or the open office desk with the blue mug on it?"
    )


def test_impossible_requests_say_why() -> None:
    with pytest.raises(GroundingError, match="a table can't be carried: it is furniture"):
        plan_of("apartment", "bring me the kitchen table")
    with pytest.raises(GroundingError, match="a fridge can't be carried"):
        plan_of("apartment", "bring me the fridge")


def _with(world: str, label: str, like: str) -> MapView:
    """The golden map with object ``like`` given the label ``label`` (a detector's own name for it)."""
    v = view(world)
    objects = [msgspec.structs.replace(o, label=label) if o.id == like else o for o in v.snapshot.objects]
    return MapView(msgspec.structs.replace(v.snapshot, objects=objects), v.user_xy)


def test_any_label_the_map_holds_is_grounded_with_its_synonyms_and_plurals() -> None:
    telephone = _with("apartment", "telephone", "phone-1")  # a detector that says "telephone"
    assert plan_of("apartment", "bring me the phone", telephone)[0] == DELIVER.format(o="phone-1")
    brush = _with("apartment", "toothbrush", "remote-1")  # a label outside shared/vocabulary
    assert plan_of("apartment", "bring me the toothbrush", brush)[0] == DELIVER.format(o="remote-1")
    fridge = _with("apartment", "refrigerator", "cabinet-1")
    assert plan_of("apartment", "go to the fridge", fridge)[0] == "GOTO cabinet-1"
    assert canonical_label("Refrigerator") == canonical_label("fridge") == "fridge"
    assert canonical_label("couches") == "sofa" and canonical_label("telephones") == "phone"


def test_a_deployment_extends_the_synonyms_with_its_own_file(tmp_path: Path) -> None:
    extra = tmp_path / "site.toml"
    extra.write_text('[synonyms]\nremote = ["blipper"]\n[furniture]\nlabels = ["kiosk"]\n')
    synonyms = load_synonyms(extra)
    assert synonyms.canonical("blippers") == "remote" and synonyms.is_furniture("kiosk")
    request = PlanRequest("bring me the blipper", view("apartment"))
    plan = RulesBackend(synonyms).propose(request, [])
    assert [s.target for s in plan.steps if s.skill == "PICK"] == ["remote-1"]
    with pytest.raises(GroundingError):
        RulesBackend().propose(request, [])  # the shipped file alone does not know it
    (tmp_path / "bad.toml").write_text("[synonyms\n")
    with pytest.raises(ValueError, match=r"bad\.toml: not a synonyms file"):
        load_synonyms(tmp_path / "bad.toml")


def test_an_answered_question_is_remembered_across_the_sentences() -> None:
    outcome = TaskPlanner(RulesBackend()).plan(
        PlanRequest("There is a bottle on the shelf. Bring it to me.", view("apartment"))
    )
    assert outcome.status == "ok" and outcome.plan is not None and outcome.plan.steps[1].target == "bottle-2"
