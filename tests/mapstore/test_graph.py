"""Rooms, paths, relation evidence with hysteresis, geometric predicates."""

from __future__ import annotations

import numpy as np
import pytest

from services.mapstore.graph import (
    EvidenceParams,
    GeometryParams,
    RelationEvidence,
    RoomGraph,
    geometric_relations,
    without_pairs,
)
from shared.messages import Room
from shared.world import load_world


def test_each_point_gets_exactly_one_room(rooms: list[Room]) -> None:
    g = RoomGraph(rooms)
    assert g.rooms_of(np.array([[1.0, 1.0], [5.0, 1.0], [5.0, 6.0], [-0.5, 2.0], [9.0, 7.0]])) == [
        "kitchen",
        "hall",
        "study",
        "kitchen",  # outside every polygon: the nearest room
        "study",
    ]
    assert g.room_of([4.0, 2.0]) in {"kitchen", "hall"}


@pytest.mark.parametrize("world", ["apartment", "office", "hospital"])
def test_room_of_one_point_agrees_with_the_vectorised_lookup(world: str) -> None:
    g = RoomGraph(load_world(world).rooms())
    pts = np.random.default_rng(3).uniform(-1.0, 14.0, (2000, 2))  # inside, on walls and outside every room
    assert [g.room_of(p) for p in pts] == g.rooms_of(pts)


def test_shortest_room_path(rooms: list[Room]) -> None:
    g = RoomGraph(rooms)
    assert g.shortest_room_path("kitchen", "study") == ["kitchen", "hall", "study"]
    assert g.shortest_room_path("hall", "hall") == ["hall"]
    island = Room(id="attic", name="Attic", polygon=[[0, 10], [1, 10], [1, 11]])
    g2 = RoomGraph([*rooms, island])
    assert g2.shortest_room_path("kitchen", "attic") == []
    with pytest.raises(KeyError):
        g.shortest_room_path("kitchen", "garage")


def test_shortest_path_prefers_the_shorter_way() -> None:
    sq = [[0, 0], [1, 0], [1, 1], [0, 1]]

    def room(i: str, dx: float, dy: float, conn: list[str]) -> Room:
        return Room(id=i, name=i, polygon=[[x + dx, y + dy] for x, y in sq], connected=conn)

    # a - b - c in a straight line, and a long detour a - d - e - c
    rs = [
        room("a", 0, 0, ["b", "d"]),
        room("b", 1, 0, ["c"]),
        room("c", 2, 0, []),
        room("d", 0, 5, ["e"]),
        room("e", 2, 5, ["c"]),
    ]
    assert RoomGraph(rs).shortest_room_path("a", "c") == ["a", "b", "c"]


def test_duplicate_room_ids_are_refused(rooms: list[Room]) -> None:
    with pytest.raises(ValueError, match="unique"):
        RoomGraph([rooms[0], rooms[0]])


def test_flickering_predicate_does_not_toggle() -> None:
    ev = RelationEvidence(EvidenceParams(alpha=0.35, add=0.5, remove=0.2))
    key = ("cup-1", "on", "table-1")
    pair = {("cup-1", "table-1")}
    states = []
    for k in range(30):
        ev.observe(pair, {key: 0.9} if k % 2 == 0 else {})
        states.append(key in ev.active)
    first = states.index(True)
    assert all(states[first:]), states
    for _ in range(10):  # no longer reported while both ends are in view: removed
        ev.observe(pair, {})
    assert key not in ev.active


def test_evidence_only_moves_when_both_ends_are_seen() -> None:
    ev = RelationEvidence(EvidenceParams(alpha=0.5, add=0.5, remove=0.2))
    key = ("a", "on", "b")
    ev.observe({("a", "b")}, {key: 1.0})
    ev.observe({("a", "b")}, {key: 1.0})
    assert key in ev.active
    for _ in range(20):
        ev.observe(set(), {})  # neither in view: nothing decays
    assert key in ev.active
    ev.rename("a", "z")
    assert ("z", "on", "b") in ev.active and key not in ev.active
    ev.forget("b")
    assert not ev.active and not ev.evidence


def test_geometric_on_inside_next_to() -> None:
    ids = ["bottle-1", "table-1", "cup-1", "ball-1", "box-1"]
    pos = np.array(
        [
            [1.0, 1.0, 0.9],  # bottle on the table (bottom 0.8)
            [1.0, 1.0, 0.4],  # table, top at 0.8
            [1.2, 1.0, 0.85],  # cup on the table, next to the bottle
            [3.0, 3.0, 0.2],  # ball inside the box
            [3.0, 3.0, 0.25],
        ]
    )
    ext = np.array([[0.07, 0.07, 0.2], [1.0, 0.8, 0.8], [0.08, 0.08, 0.1], [0.1, 0.1, 0.1], [0.5, 0.5, 0.5]])
    rooms = ["kitchen", "kitchen", "kitchen", "hall", "hall"]
    rels = geometric_relations(ids, pos, ext, rooms, GeometryParams(on_tolerance_m=0.05, next_to_m=0.3))
    assert ("bottle-1", "on", "table-1") in rels
    assert ("cup-1", "on", "table-1") in rels
    assert ("table-1", "on", "bottle-1") not in rels
    assert ("ball-1", "inside", "box-1") in rels
    assert ("bottle-1", "next to", "cup-1") in rels
    assert not any(s == "ball-1" and o == "bottle-1" for s, _, o in rels)
    assert without_pairs(rels, {("bottle-1", "table-1")}) == rels - {("bottle-1", "on", "table-1")}
