"""What the robot asks when the target is not found: the candidates it offers and the question (pure)."""

from __future__ import annotations

import msgspec

from services.planner.clarification import candidates, question, target_referent
from services.planner.mapview import MapView
from tests.planner.golden import snapshot

STARTED_NS = 1_764_999_500_000_000_000  # the task's first step, after the golden map's objects were seen


def kitchen_without_the_blue_bottle(*extra: tuple[str, str, str, str]) -> MapView:
    """The golden apartment with bottle-1 gone, plus (id, label, colour, room) objects first seen after
    the task began, on the kitchen counter's spot."""
    snap = snapshot("apartment")
    cup = next(o for o in snap.objects if o.id == "cup-2")
    new = [
        msgspec.structs.replace(
            cup, id=oid, label=label, room=room, attributes={"colour": colour}, first_seen_ns=STARTED_NS + 1
        )
        for oid, label, colour, room in extra
    ]
    objects = [o for o in snap.objects if o.id != "bottle-1"] + new
    return MapView(msgspec.structs.replace(snap, objects=objects)).without({"bottle-1"})


def test_the_candidates_are_the_class_in_other_colours_and_the_colour_under_other_classes_new_first() -> None:
    view = kitchen_without_the_blue_bottle(("mug-9", "mug", "blue", "kitchen"), ("plate-9", "plate", "red", "kitchen"))
    ref = target_referent("bring me the blue bottle from the kitchen", view)
    assert ref is not None and ref.label == "bottle" and ref.colour == "blue", ref
    found = [o.id for o in candidates(view, ref, STARTED_NS, None, limit=10)]
    # new since the task began first (the blue mug); then the kitchen's blue cup (the instruction's room);
    # then bottles of other colours anywhere; never the red plate, the blue book in the bedroom seen
    # before the task, nor furniture
    assert found[0] == "mug-9", found
    assert found[1] == "cup-2", found
    assert set(found[2:]) == {"bottle-2", "bottle-3"}, found
    assert candidates(view, ref, STARTED_NS, None, limit=2) == [view.objects["mug-9"], view.objects["cup-2"]]
    assert candidates(view, ref, STARTED_NS, None, limit=0) == []


def test_held_and_missing_objects_are_not_offered() -> None:
    view = kitchen_without_the_blue_bottle()
    ref = target_referent("bring me the blue bottle", view)
    assert ref is not None
    snap = view.snapshot
    marked = [msgspec.structs.replace(o, state="missing") if o.id == "bottle-2" else o for o in snap.objects]
    view = MapView(msgspec.structs.replace(snap, objects=marked))
    found = [o.id for o in candidates(view, ref, STARTED_NS, "bottle-3", limit=10)]
    assert found == [], found  # no room named, nothing new: only bottles, one missing, one in the gripper


def test_the_question_names_each_candidate_with_where_it_is() -> None:
    view = kitchen_without_the_blue_bottle(("mug-9", "mug", "blue", "kitchen"))
    two = question("blue bottle", 3, [view.describe("mug-9"), view.describe("bottle-2")])
    assert two == (
        "I did not find the blue bottle; I looked in 3 places. I found a blue mug on the kitchen counter "
        "and a red bottle on the living room shelf; which one?"
    ), two
    assert question("blue bottle", 1, []) == "I did not find the blue bottle; I looked in 1 place. Where is it now?"
    assert question("blue bottle", 0, ["the orange book in the kitchen"]).endswith(
        "I found an orange book in the kitchen; which one?"
    )
