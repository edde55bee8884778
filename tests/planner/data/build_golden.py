"""Writes the golden MapSnapshots of the three shipped worlds (apartment, office, hospital).

Run ``.venv/bin/python tests/planner/data/build_golden.py`` after editing the tables below; the
JSON files beside it are what the tests and bench/planner.py load (``GET /map`` JSON, exactly).
"""

from __future__ import annotations

import json
from pathlib import Path

import msgspec

from shared.messages import MapObject, MapRelation, MapSnapshot, Room

HERE = Path(__file__).parent
STAMP_NS = 1_765_000_000_000_000_000
SIZES = {
    "bottle": (0.07, 0.07, 0.25),
    "cup": (0.08, 0.08, 0.10),
    "mug": (0.09, 0.09, 0.10),
    "bowl": (0.16, 0.16, 0.07),
    "plate": (0.24, 0.24, 0.03),
    "apple": (0.08, 0.08, 0.08),
    "banana": (0.18, 0.06, 0.05),
    "book": (0.16, 0.23, 0.04),
    "phone": (0.08, 0.15, 0.01),
    "remote": (0.05, 0.18, 0.03),
    "box": (0.30, 0.25, 0.20),
    "plant": (0.30, 0.30, 0.50),
}
# world -> rooms (id, name, x0, y0, x1, y1, connected), furniture (id, label, room, x, y, w, d, h),
# objects (id, label, colour, support id or room id for the floor, dx, dy, extra), user and robot x, y
WORLDS: dict[str, dict] = {
    "apartment": {
        "rooms": [
            ("kitchen", "kitchen", 0, 0, 4, 4, ["living"]),
            ("living", "living room", 4, 0, 9, 5, ["kitchen", "bedroom", "bathroom"]),
            ("bedroom", "bedroom", 0, 4, 4, 8, ["living"]),
            ("bathroom", "bathroom", 4, 5, 6, 8, ["living"]),
        ],
        "furniture": [
            ("table-1", "table", "kitchen", 2.0, 2.0, 1.2, 0.8, 0.75),
            ("counter-1", "counter", "kitchen", 0.35, 2.5, 0.6, 2.0, 0.9),
            ("shelf-1", "shelf", "living", 8.7, 2.5, 0.4, 1.2, 1.0),
            ("table-2", "table", "living", 6.0, 2.5, 1.0, 0.6, 0.45),
            ("sofa-1", "sofa", "living", 6.0, 4.3, 2.0, 0.8, 0.45),
            ("bed-1", "bed", "bedroom", 1.1, 6.5, 1.6, 2.0, 0.55),
            ("desk-1", "desk", "bedroom", 3.4, 7.5, 1.0, 0.6, 0.75),
            ("cabinet-1", "cabinet", "bathroom", 5.7, 7.0, 0.5, 0.8, 0.9),
        ],
        "objects": [
            ("bottle-1", "bottle", "blue", "table-1", -0.3, 0.1, {}),
            ("bottle-2", "bottle", "red", "shelf-1", 0.0, -0.3, {}),
            ("bottle-3", "bottle", "white", "desk-1", 0.2, 0.0, {}),
            ("cup-1", "cup", "red", "table-1", 0.1, 0.15, {}),
            ("cup-2", "cup", "blue", "counter-1", 0.05, -0.5, {}),
            ("mug-1", "mug", "yellow", "table-2", 0.2, 0.0, {}),
            ("apple-1", "apple", "red", "counter-1", 0.0, 0.3, {}),
            ("banana-1", "banana", "yellow", "table-1", 0.35, -0.2, {}),
            ("book-1", "book", "blue", "desk-1", -0.25, 0.0, {}),
            ("book-2", "book", "red", "shelf-1", 0.0, 0.3, {}),
            ("phone-1", "phone", "black", "sofa-1", 0.4, 0.0, {"std": 0.25}),
            ("remote-1", "remote", "black", "table-2", -0.25, 0.1, {}),
            ("plant-1", "plant", "green", "living", 8.5, 0.5, {}),
            ("box-1", "box", "brown", "bedroom", 3.3, 4.6, {"extent": (0.5, 0.4, 0.4)}),
            ("box-2", "box", "brown", "living", 4.6, 4.4, {}),
            ("bowl-1", "bowl", "white", "counter-1", 0.0, 0.75, {}),
            ("plate-1", "plate", "white", "table-1", -0.1, -0.2, {"age_s": 400}),
        ],
        "user": (7.0, 1.2),
        "robot": (3.0, 1.0),
    },
    "office": {
        "rooms": [
            ("lobby", "lobby", 0, 0, 4, 4, ["open-office"]),
            ("open-office", "open office", 4, 0, 12, 6, ["lobby", "meeting", "kitchenette"]),
            ("meeting", "meeting room", 4, 6, 9, 10, ["open-office"]),
            ("kitchenette", "kitchenette", 9, 6, 12, 10, ["open-office"]),
        ],
        "furniture": [
            ("counter-1", "counter", "lobby", 2.0, 0.5, 2.0, 0.6, 1.0),
            ("chair-1", "chair", "lobby", 1.0, 3.0, 0.5, 0.5, 0.45),
            ("desk-1", "desk", "open-office", 6.0, 2.0, 1.4, 0.7, 0.75),
            ("desk-2", "desk", "open-office", 9.0, 2.0, 1.4, 0.7, 0.75),
            ("shelf-1", "shelf", "open-office", 11.7, 4.0, 0.4, 1.6, 1.2),
            ("table-1", "table", "meeting", 6.5, 8.0, 2.0, 1.0, 0.75),
            ("counter-2", "counter", "kitchenette", 11.6, 8.0, 0.6, 2.4, 0.9),
            ("cabinet-1", "cabinet", "kitchenette", 10.0, 9.6, 1.0, 0.5, 0.9),
        ],
        "objects": [
            ("mug-1", "mug", "white", "desk-1", 0.3, 0.0, {}),
            ("mug-2", "mug", "blue", "desk-2", -0.3, 0.1, {}),
            ("mug-3", "mug", "red", "counter-2", 0.0, 0.6, {}),
            ("cup-1", "cup", "white", "counter-2", 0.0, -0.4, {}),
            ("bottle-1", "bottle", "green", "table-1", 0.5, 0.0, {}),
            ("bottle-2", "bottle", "blue", "desk-2", 0.4, -0.1, {}),
            ("phone-1", "phone", "black", "desk-1", -0.4, 0.1, {}),
            ("book-1", "book", "red", "shelf-1", 0.0, -0.4, {}),
            ("book-2", "book", "green", "shelf-1", 0.0, 0.4, {}),
            ("box-1", "box", "brown", "lobby", 3.4, 3.4, {"extent": (0.6, 0.5, 0.5)}),
            ("box-2", "box", "brown", "counter-1", 0.6, 0.0, {}),
            ("plant-1", "plant", "green", "lobby", 0.5, 0.5, {}),
            ("apple-1", "apple", "green", "table-1", -0.4, 0.2, {}),
            ("remote-1", "remote", "grey", "table-1", 0.0, -0.3, {"std": 0.2}),
            ("bowl-1", "bowl", "red", "cabinet-1", 0.2, 0.0, {}),
            ("plate-1", "plate", "white", "cabinet-1", -0.25, 0.0, {}),
        ],
        "user": (8.0, 4.0),
        "robot": (2.0, 2.0),
    },
    "hospital": {
        "rooms": [
            ("corridor", "corridor", 0, 0, 16, 3, ["ward-a", "ward-b", "station"]),
            ("ward-a", "ward a", 0, 3, 5, 9, ["corridor"]),
            ("ward-b", "ward b", 5, 3, 10, 9, ["corridor"]),
            ("station", "nurse station", 10, 3, 16, 9, ["corridor"]),
        ],
        "furniture": [
            ("bed-1", "bed", "ward-a", 1.5, 6.5, 1.0, 2.0, 0.6),
            ("table-1", "table", "ward-a", 3.6, 5.0, 0.6, 0.6, 0.8),
            ("bed-2", "bed", "ward-b", 6.5, 6.5, 1.0, 2.0, 0.6),
            ("table-2", "table", "ward-b", 8.6, 5.0, 0.6, 0.6, 0.8),
            ("counter-1", "counter", "station", 13.0, 4.0, 3.0, 0.7, 1.0),
            ("cabinet-1", "cabinet", "station", 15.6, 7.0, 0.6, 1.2, 1.4),
            ("chair-1", "chair", "station", 11.0, 7.5, 0.5, 0.5, 0.45),
            ("shelf-1", "shelf", "corridor", 8.0, 0.3, 1.6, 0.4, 1.2),
        ],
        "objects": [
            ("cup-1", "cup", "white", "table-1", 0.0, 0.1, {}),
            ("cup-2", "cup", "white", "table-2", 0.1, 0.0, {}),
            ("cup-3", "cup", "blue", "counter-1", -1.0, 0.0, {}),
            ("bottle-1", "bottle", "blue", "table-1", -0.15, -0.1, {}),
            ("bottle-2", "bottle", "white", "counter-1", 0.8, 0.1, {}),
            ("bowl-1", "bowl", "white", "table-2", -0.15, 0.1, {}),
            ("plate-1", "plate", "white", "counter-1", 0.2, -0.1, {}),
            ("phone-1", "phone", "black", "counter-1", 1.2, 0.0, {}),
            ("book-1", "book", "green", "bed-2", 0.0, -0.5, {}),
            ("box-1", "box", "white", "cabinet-1", 0.0, 0.3, {}),
            ("box-2", "box", "brown", "shelf-1", -0.4, 0.0, {"extent": (0.4, 0.3, 0.3)}),
            ("remote-1", "remote", "grey", "bed-1", 0.3, 0.6, {}),
            ("apple-1", "apple", "red", "table-2", 0.1, -0.15, {"age_s": 900}),
            ("banana-1", "banana", "yellow", "table-1", 0.15, -0.15, {}),
            ("plant-1", "plant", "green", "corridor", 15.5, 2.5, {}),
        ],
        "user": (3.0, 7.5),
        "robot": (4.0, 1.5),
    },
}


def build(world: str) -> MapSnapshot:
    spec = WORLDS[world]
    rooms = [
        Room(id=rid, name=name, polygon=[[x0, y0], [x1, y0], [x1, y1], [x0, y1]], connected=conn)
        for rid, name, x0, y0, x1, y1, conn in spec["rooms"]
    ]
    objects: list[MapObject] = []
    relations: list[MapRelation] = []
    furniture = {}
    for fid, label, room, x, y, w, d, h in spec["furniture"]:
        furniture[fid] = (room, x, y, h)
        objects.append(_object(fid, label, room, [x, y, h / 2], [w, d, h], "brown" if label != "counter" else "white"))
        relations.append(MapRelation(subject=fid, predicate="inside", object=room, confidence=0.99))
    for oid, label, colour, where, dx, dy, extra in spec["objects"]:
        extent = list(extra.get("extent", SIZES[label]))
        if where in furniture:
            room, fx, fy, top = furniture[where]
            position = [fx + dx, fy + dy, top + extent[2] / 2]
            relations.append(MapRelation(subject=oid, predicate="on", object=where, confidence=0.9))
        else:
            room, position = where, [dx, dy, extent[2] / 2]
        objects.append(
            _object(oid, label, room, position, extent, colour, extra.get("std", 0.03), extra.get("age_s", 4.0))
        )
    by_id = {o.id: o for o in objects}
    small = [o for o in objects if o.id.split("-")[0] in SIZES]
    for a in small:
        for b in small:
            if a.id < b.id and a.room == b.room:
                d = ((a.position[0] - b.position[0]) ** 2 + (a.position[1] - b.position[1]) ** 2) ** 0.5
                if d < 0.45:
                    relations.append(MapRelation(subject=a.id, predicate="next to", object=b.id, confidence=0.8))
    assert len(by_id) == len(objects), "duplicate ids"
    return MapSnapshot(revision=100, stamp_ns=STAMP_NS, rooms=rooms, objects=objects, relations=relations)


def _object(
    oid: str,
    label: str,
    room: str,
    position: list[float],
    extent: list[float],
    colour: str,
    std: float = 0.02,
    age_s: float = 4.0,
) -> MapObject:
    return MapObject(
        id=oid,
        label=label,
        room=room,
        position=[round(v, 4) for v in position],
        std=[std, std, std / 2],
        extent=extent,
        confidence=0.95,
        state="present",
        first_seen_ns=STAMP_NS - 600_000_000_000,
        last_seen_ns=STAMP_NS - int(age_s * 1e9),
        observations=40,
        attributes={"colour": colour},
    )


def main() -> None:
    for world, spec in WORLDS.items():
        snap = build(world)
        (HERE / f"{world}.map.json").write_bytes(msgspec.json.format(msgspec.json.encode(snap), indent=1) + b"\n")
        scene = {"user_xy": list(spec["user"]), "robot_xy": list(spec["robot"])}
        (HERE / f"{world}.scene.json").write_text(json.dumps(scene, indent=1) + "\n")


if __name__ == "__main__":
    main()
