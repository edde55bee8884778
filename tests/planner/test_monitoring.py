"""The controller's checks of map news against the running step (pure)."""

from __future__ import annotations

import msgspec
import pytest

from services.planner.mapview import MapView
from services.planner.monitoring import Watch, alert_for, displacement, moved_since_approach
from services.planner.skills import Step
from shared.messages import MapEvent, MapObject
from tests.planner.golden import snapshot

BOTTLE = MapObject(id="b", label="bottle", position=[1.0, 2.0, 0.9], std=[0.01] * 3, extent=[0.07, 0.07, 0.25],
                   room="kitchen", state="present", confidence=0.9, first_seen_ns=0, last_seen_ns=0,
                   observations=5)  # fmt: skip


def event(kind: str, obj: MapObject) -> MapEvent:
    return MapEvent(revision=1, kind=kind, payload=obj, stamp_ns=7)  # type: ignore[arg-type]


def watching(skill: str) -> Watch:
    return Watch("b", [1.0, 2.0, 0.9], skill, tolerance_m=0.10)


def test_displacement_counts_a_height_change_only_beyond_the_objects_height() -> None:
    assert displacement(BOTTLE, [1.0, 2.0, 0.78]) == 0.0  # its centroid seen 0.12 m higher
    assert displacement(BOTTLE, [1.0, 2.0, 0.4]) == pytest.approx(0.25)  # from the board 0.5 m below
    assert displacement(BOTTLE, [1.3, 2.4, 0.9]) == pytest.approx(0.5)  # along the table


@pytest.mark.parametrize("skill", ["GOTO", "LOOK_AT"])
def test_the_target_leaving_the_map_or_moving_past_the_tolerance_alerts_an_approach(skill: str) -> None:
    gone = alert_for(watching(skill), event("object_removed", BOTTLE), None)
    assert gone is not None and gone.reason == "target_vanished" and gone.stamp_ns == 7, gone
    moved = msgspec.structs.replace(BOTTLE, position=[1.2, 2.0, 0.9])
    far = alert_for(watching(skill), event("object_moved", moved), None)
    assert far is not None and far.reason == "target_moved" and "moved 0.20 m" in far.message, far
    near = msgspec.structs.replace(BOTTLE, position=[1.05, 2.0, 0.9])
    assert alert_for(watching(skill), event("object_updated", near), None) is None


def test_news_during_a_grasp_that_the_grasp_explains_better_raises_no_alert() -> None:
    # at the object the grasp tells whether it is there; the robot lifting it moves it and may hide it
    assert alert_for(watching("PICK"), event("object_removed", BOTTLE), None) is None
    lifted = msgspec.structs.replace(BOTTLE, position=[1.0, 2.0, 1.3])
    assert alert_for(watching("PICK"), event("object_moved", lifted), "bottle") is None
    assert alert_for(watching("PICK"), event("object_moved", lifted), None) is not None


def test_news_of_another_object_or_a_held_one_raises_no_alert() -> None:
    other = msgspec.structs.replace(BOTTLE, id="c")
    assert alert_for(watching("GOTO"), event("object_removed", other), None) is None
    held = msgspec.structs.replace(BOTTLE, position=[3.0, 2.0, 0.9], state="held")
    assert alert_for(watching("GOTO"), event("object_moved", held), None) is None


def test_a_grasp_or_look_after_the_approach_fails_when_its_object_moved_or_left() -> None:
    snap = snapshot("apartment")
    bottle = next(o for o in snap.objects if o.id == "bottle-1")
    view = MapView(snap)
    pick = Step(skill="PICK", target="bottle-1")
    assert moved_since_approach(pick, view, None, 0.1, 5) is None  # never approached in this run
    assert moved_since_approach(pick, view, list(bottle.position), 0.1, 5) is None
    was = [bottle.position[0] - 0.3, *bottle.position[1:]]
    moved = moved_since_approach(pick, view, was, 0.1, 5)
    assert moved is not None and moved.reason == "target_moved" and moved.step == pick, moved
    assert moved_since_approach(Step(skill="GOTO", target="bottle-1"), view, was, 0.1, 5) is None
    gone = moved_since_approach(pick, view.without({"bottle-1"}), was, 0.1, 5)
    assert gone is not None and gone.reason == "target_vanished", gone
