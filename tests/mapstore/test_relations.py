"""Step 6, relations: the model's predicates become relations only with evidence; geometry and rooms fill in."""

from __future__ import annotations

from services.mapstore.events import EventLog
from services.mapstore.relations import Relations
from services.mapstore.settings import CoreSettings
from shared.messages import MapObject, Relation


def obj(oid: str, label: str, position: list[float], extent: list[float], room: str | None = "kitchen") -> MapObject:
    return MapObject(
        id=oid, label=label, room=room, position=position, std=[0.01] * 3, extent=extent, confidence=0.9,
        state="present", first_seen_ns=0, last_seen_ns=0, observations=3,
    )  # fmt: skip


TABLE = obj("table-1", "table", [2.0, 2.0, 0.4], [1.2, 0.8, 0.8])
BOTTLE = obj("bottle-1", "bottle", [2.2, 2.0, 0.9], [0.07, 0.07, 0.2])
MUG = obj("mug-1", "mug", [3.5, 3.5, 0.05], [0.08, 0.08, 0.1])


class FakeTrack:
    """Only what Relations.observe reads of a track."""

    def __init__(self, key: int, oid: str) -> None:
        self.key, self.id, self.state = key, oid, "present"


class Tracks:
    def __init__(self, keys: list[int]) -> None:
        self.tracks = dict.fromkeys(keys)


def fresh() -> tuple[Relations, EventLog]:
    log = EventLog()
    log.relations_stale = log.geometry_stale = True
    return Relations(CoreSettings(), log), log


def test_rooms_and_geometry_give_relations_at_once() -> None:
    rel, _ = fresh()
    events = rel.refresh([TABLE, BOTTLE, MUG], now=1)
    keys = {(e.payload.subject, e.payload.predicate, e.payload.object) for e in events}
    assert ("bottle-1", "on", "table-1") in keys
    assert {("table-1", "in", "kitchen"), ("bottle-1", "in", "kitchen"), ("mug-1", "in", "kitchen")} <= keys
    assert all(e.kind == "relation_added" for e in events)
    assert rel.refresh([TABLE, BOTTLE, MUG], now=2) == []  # nothing changed: nothing recomputed


def test_a_reported_predicate_needs_repeated_evidence_and_fades_without_it() -> None:
    rel, log = fresh()
    rel.refresh([TABLE, BOTTLE, MUG], now=1)
    mug, table = FakeTrack(1, "mug-1"), FakeTrack(2, "table-1")
    seen = {0: mug, 1: table}
    said = [Relation(subject=0, predicate="next to", object=1, score=0.9)]
    added = []
    for k in range(6):
        rel.observe(said, seen, Tracks([1, 2]))  # type: ignore[arg-type]
        added += [e for e in rel.refresh([TABLE, BOTTLE, MUG], now=10 + k) if e.kind == "relation_added"]
    assert [(e.payload.subject, e.payload.predicate) for e in added] == [("mug-1", "next to")]
    removed = []
    for k in range(12):
        rel.observe([], seen, Tracks([1, 2]))  # type: ignore[arg-type]
        removed += [e for e in rel.refresh([TABLE, BOTTLE, MUG], now=20 + k) if e.kind == "relation_removed"]
    assert [(e.payload.subject, e.payload.predicate) for e in removed] == [("mug-1", "next to")]
    assert not log.relations_stale


def test_weak_scores_and_self_relations_are_no_evidence() -> None:
    rel, _ = fresh()
    rel.refresh([TABLE, MUG], now=1)
    mug, table = FakeTrack(1, "mug-1"), FakeTrack(2, "table-1")
    said = [
        Relation(subject=0, predicate="next to", object=1, score=0.1),
        Relation(subject=0, predicate="next to", object=0, score=0.9),
    ]
    for _ in range(6):
        rel.observe(said, {0: mug, 1: table}, Tracks([1, 2]))  # type: ignore[arg-type]
    assert rel.evidence.active == set()
