"""What the planner takes from a world file: the user's position, furniture obstacles, and a
"perfect map" of the world (for the benchmark and for running without a map store) (pure)."""

from __future__ import annotations

import msgspec
import numpy as np

from services.planner.approach import F64
from shared.messages import MapObject, MapRelation, MapSnapshot
from shared.world import World

# Typical sizes of the object classes (x, y, z metres), close to the simulator's shapes.
OBJECT_SIZE_M: dict[str, tuple[float, float, float]] = {
    "bottle": (0.07, 0.07, 0.24),
    "cup": (0.08, 0.08, 0.10),
    "mug": (0.11, 0.08, 0.10),
    "bowl": (0.16, 0.16, 0.07),
    "plate": (0.24, 0.24, 0.02),
    "apple": (0.08, 0.08, 0.08),
    "banana": (0.19, 0.05, 0.04),
    "book": (0.16, 0.23, 0.04),
    "phone": (0.08, 0.15, 0.01),
    "remote": (0.05, 0.18, 0.02),
    "box": (0.30, 0.22, 0.18),
    "plant": (0.22, 0.22, 0.40),
}


def furniture_boxes(world: World) -> F64:
    """(M, 4) map-frame ``[xmin, ymin, xmax, ymax]`` of every furniture footprint (yaw included)."""
    rows = []
    for f in world.furniture:
        corners = f.footprint()
        rows.append([corners[:, 0].min(), corners[:, 1].min(), corners[:, 0].max(), corners[:, 1].max()])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def user_xy(world: World) -> tuple[float, float]:
    return float(world.user.position[0]), float(world.user.position[1])


def furniture_objects(world: World, stamp_ns: int) -> list[MapObject]:
    """The world's furniture as map objects, in the world file's order (std 1 cm, just seen)."""
    out = []
    for f, box in zip(world.furniture, furniture_boxes(world), strict=True):
        extent = [float(box[2] - box[0]), float(box[3] - box[1]), float(f.size[2])]
        position = [float(f.position[0]), float(f.position[1]), float(f.size[2]) / 2]
        out.append(_object(f.id, f.label, f.colour, world.room_of(f.position), position, extent, stamp_ns))
    return out


def map_from_world(world: World, stamp_ns: int) -> MapSnapshot:
    """The map a perfect map store would hold for the world as its file places it (std 1 cm, just seen)."""
    objects = furniture_objects(world, stamp_ns)
    relations: list[MapRelation] = []
    for o in world.objects:
        size = OBJECT_SIZE_M[o.label]
        base = world.object_base(o)
        position = [base[0], base[1], base[2] + size[2] / 2]
        objects.append(_object(o.id, o.label, o.colour, world.room_of(base[:2]), position, list(size), stamp_ns))
        if o.on is not None:
            relations.append(MapRelation(subject=o.id, predicate="on", object=o.on, confidence=0.9))
    for obj in objects:
        if obj.room is not None:
            relations.append(MapRelation(subject=obj.id, predicate="in", object=obj.room, confidence=1.0))
    return MapSnapshot(revision=1, stamp_ns=stamp_ns, rooms=world.rooms(), objects=objects, relations=relations)


def _object(
    oid: str, label: str, colour: str, room: str | None, position: list[float], extent: list[float], stamp_ns: int
) -> MapObject:
    return MapObject(
        id=oid,
        label=label,
        room=room,
        position=position,
        std=[0.01, 0.01, 0.01],
        extent=extent,
        confidence=0.99,
        state="present",
        first_seen_ns=stamp_ns,
        last_seen_ns=stamp_ns,
        observations=1,
        attributes={"colour": colour},
    )


LOOK_HEIGHT_M = 1.0  # a search looks at a support's top surface, at most this high (shelves: their middle)


def landmarks(world: World) -> list[MapObject]:
    """The world's furniture as map objects for a search to visit, each positioned where a look should
    aim: the top surface (capped at ``LOOK_HEIGHT_M``) above the footprint's centre."""
    out = []
    for obj, f in zip(furniture_objects(world, 0), world.furniture, strict=True):
        top = max((sup.centre[2] for sup in f.supports()), default=f.size[2])
        out.append(msgspec.structs.replace(obj, position=[obj.position[0], obj.position[1], min(top, LOOK_HEIGHT_M)]))
    return out
