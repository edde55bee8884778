"""World files: the shipped worlds load, rooms and doors reach the map store, bad entries are named."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import pytest

from shared.vocabulary import COLOURS, FURNITURE_CLASSES, OBJECT_CLASSES
from shared.world import WORLDS_DIR, WorldError, load_world, shipped_worlds, world_from_data


def apartment_data() -> dict[str, Any]:
    return tomllib.loads((WORLDS_DIR / "apartment.toml").read_text())


def test_three_worlds_ship_and_load() -> None:
    assert {"apartment", "office", "hospital"} <= set(shipped_worlds())
    for name in ("apartment", "office", "hospital"):
        w = load_world(name)
        assert w.name == name
        assert all(o.label in OBJECT_CLASSES and o.colour in COLOURS for o in w.objects)
        assert all(f.label in FURNITURE_CLASSES for f in w.furniture)


def test_apartment_is_big_enough() -> None:
    w = load_world("apartment")
    ids = {r.id for r in w.rooms()}
    assert "corridor" in ids and len(ids) >= 5
    assert len(w.objects) >= 25
    assert len({o.label for o in w.objects}) >= 12
    assert [o for o in w.objects if o.label == "bottle" and o.colour == "blue"]


def test_rooms_carry_door_connectivity_both_ways() -> None:
    rooms = {r.id: r for r in load_world("apartment").rooms()}
    assert "kitchen" in rooms["corridor"].connected
    for r in rooms.values():
        for other in r.connected:
            assert r.id in rooms[other].connected
    assert len(rooms["kitchen"].polygon) == 4


def test_object_base_sits_on_its_support() -> None:
    w = load_world("apartment")
    bottle = next(o for o in w.objects if o.id == "blue_bottle")
    x, y, z = w.object_base(bottle)
    assert z == pytest.approx(0.75)
    assert w.room_of([x, y]) == "kitchen"


def test_load_by_path_and_json(tmp_path: Path) -> None:
    path = tmp_path / "flat.json"
    path.write_text(json.dumps(apartment_data()))
    assert len(load_world(path).objects) == len(load_world("apartment").objects)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d["objects"][4].update(colour="bleu"), "objects[4] 'counter_plate': colour 'bleu'"),
        (lambda d: d["objects"][0].update(on="nowhere"), "objects[0] 'red_apple': 'on' names 'nowhere'"),
        (lambda d: d["objects"][0].update(at=[5.0, 0.0]), "lies off 'kitchen_counter'"),
        (lambda d: d["furniture"][1].update(label="tabel"), "furniture[1] 'kitchen_table': label 'tabel'"),
        (lambda d: d["doors"][0].update(rooms=["kitchen", "attic"]), "room 'attic' does not exist"),
        (lambda d: d["objects"][1].update(id="red_apple"), "id already used by objects[0]"),
        (lambda d: d["objects"][2].update(weight=3), "objects[2]"),
        (lambda d: d["user"].update(position=[50.0, 50.0]), "user.position"),
        (lambda d: d["furniture"][0].update(position=[0.1, 1.6]), "furniture[0] 'kitchen_counter': footprint"),
    ],
)
def test_bad_entries_are_named(mutate: Any, message: str) -> None:
    data = apartment_data()
    mutate(data)
    with pytest.raises(WorldError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        world_from_data(data, "apartment.toml")


def test_unknown_world_lists_the_shipped_ones() -> None:
    with pytest.raises(WorldError, match="apartment"):
        load_world("atlantis")
