"""The planner's map text: content, determinism, truncation, and a golden rendering."""

from __future__ import annotations

import random
from pathlib import Path

from services.mapstore.prompt import render_map
from shared.messages import MapObject, MapRelation, MapSnapshot, Room

GOLDEN = Path(__file__).parent / "data" / "prompt_golden.txt"
S = 1_000_000_000


def snapshot(shuffle_seed: int | None = None) -> MapSnapshot:
    rooms = [
        Room(id="kitchen", name="Kitchen", polygon=[[0, 0], [4, 0], [4, 4], [0, 4]], connected=["hall"]),
        Room(id="hall", name="hall", polygon=[[4, 0], [8, 0], [8, 4], [4, 4]], connected=["kitchen"]),
    ]

    def obj(i: str, label: str, room: str | None, pos: list[float], seen_s: int, **kw: object) -> MapObject:
        return MapObject(
            id=i,
            label=label,
            room=room,
            position=pos,
            std=[0.01, 0.02, 0.005],
            extent=[0.1, 0.1, 0.2],
            confidence=0.93,
            state=kw.get("state", "present"),  # type: ignore[arg-type]
            first_seen_ns=0,
            last_seen_ns=seen_s * S,
            observations=12,
            attributes=kw.get("attributes", {}),  # type: ignore[arg-type]
        )

    objects = [
        obj("bottle-1", "bottle", "kitchen", [2.2, 2.0, 0.9], 95, attributes={"colour": "blue"}),
        obj("table-1", "table", "kitchen", [2.0, 2.0, 0.4], 98),
        obj("cup-1", "cup", "hall", [5.123, 1.0, 0.75], 20, state="missing", attributes={"colour": "white"}),
        obj("book-1", "book", None, [9.0, 9.0, 0.0], 0, state="held"),
    ]
    relations = [
        MapRelation(subject="bottle-1", predicate="on", object="table-1", confidence=0.87),
        MapRelation(subject="bottle-1", predicate="in", object="kitchen", confidence=1.0),
        MapRelation(subject="cup-1", predicate="next to", object="book-1", confidence=0.6),
    ]
    if shuffle_seed is not None:
        r = random.Random(shuffle_seed)
        r.shuffle(objects)
        r.shuffle(relations)
        r.shuffle(rooms)
    return MapSnapshot(revision=42, stamp_ns=100 * S, rooms=rooms, objects=objects, relations=relations)


def test_rendering_matches_the_golden_text() -> None:
    assert render_map(snapshot()) == GOLDEN.read_text().rstrip("\n")


def test_rendering_is_independent_of_input_order() -> None:
    assert render_map(snapshot(1)) == render_map(snapshot(2)) == render_map(snapshot())


def test_lines_carry_id_colour_position_std_age_and_state() -> None:
    text = render_map(snapshot(), now_ns=200 * S)
    assert "- bottle-1: blue bottle at (2.20, 2.00, 0.90) ±(0.01, 0.02, 0.01) m, seen 2min ago, conf 0.93" in text
    assert "cup-1: white cup at (5.12, 1.00, 0.75)" in text and "MISSING" in text
    assert "bottle-1 on table-1 (0.87)" in text
    assert "bottle-1 in kitchen" not in text  # room membership is the grouping, not a relation line
    assert "- kitchen (Kitchen): hall" in text and "- hall: kitchen" in text


def test_max_objects_keeps_the_most_recently_seen() -> None:
    text = render_map(snapshot(), max_objects=2)
    assert "table-1" in text and "bottle-1" in text and "cup-1" not in text and "book-1" not in text
    assert "(2 older objects not listed)" in text
    assert "cup-1 next to book-1" not in text
