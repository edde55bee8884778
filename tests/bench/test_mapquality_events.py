"""bench/mapquality.py reads the map's history from its events: the state at a time, when a move or removal showed."""

from __future__ import annotations

from bench.mapquality_changes import dropped, first_event, left, map_after, present_near
from shared.messages import MapEvent, MapObject


def obj(id: str, label: str, x: float, state: str = "present") -> MapObject:
    return MapObject(id=id, label=label, room=None, position=[x, 0.0, 0.8], std=[0.01] * 3, extent=[0.1] * 3,
                     confidence=0.9, state=state, first_seen_ns=0, last_seen_ns=0, observations=3)  # type: ignore[arg-type]  # fmt: skip


def event(revision: int, kind: str, o: MapObject, stamp_ns: int) -> MapEvent:
    return MapEvent(revision=revision, kind=kind, payload=o, stamp_ns=stamp_ns)  # type: ignore[arg-type]


EVENTS = [
    event(1, "object_added", obj("cup-1", "cup", 0.0), 100),
    event(2, "object_added", obj("cup-2", "cup", 2.0), 110),
    event(4, "object_removed", obj("cup-2", "cup", 2.0), 300),
    event(3, "object_updated", obj("cup-1", "cup", 0.0, "missing"), 200),  # arrived out of order
    event(5, "object_moved", obj("cup-1", "cup", 3.0), 400),
]


def test_the_map_at_a_time_replays_the_events_up_to_it_in_revision_order() -> None:
    assert sorted(map_after(EVENTS, 150)) == ["cup-1", "cup-2"]
    at_250 = map_after(EVENTS, 250)
    assert at_250["cup-1"].state == "missing" and "cup-2" in at_250
    assert sorted(map_after(EVENTS, 350)) == ["cup-1"]
    assert map_after(EVENTS, 450)["cup-1"].position[0] == 3.0


def test_the_first_event_that_shows_a_move_or_a_removal() -> None:
    moved = first_event(EVENTS, 150, present_near("cup", [3.1, 0.0, 0.8], set()))
    assert moved is not None and moved.revision == 5
    assert first_event(EVENTS, 0, present_near("cup", [2.0, 0.0, 0.8], {"cup-2"})) is None  # it was there before
    assert first_event(EVENTS, 0, present_near("mug", [0.0, 0.0, 0.8], set())) is None
    gone = first_event(EVENTS, 0, dropped("cup-2"))
    assert gone is not None and gone.kind == "object_removed"
    missing = first_event(EVENTS, 0, left("cup-1", [0.0, 0.0, 0.8]))
    assert missing is not None and missing.revision == 3  # marked missing before it moved away
