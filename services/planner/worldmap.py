"""What the planner takes from a world file: the user's position, furniture obstacles, and a
"perfect map" of the world (for the benchmark and for running without a map store) (pure)."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from services.planner.approach import F64, Facing
from shared.messages import MapObject, MapRelation, MapSnapshot
from shared.world import Furniture, World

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
DEFAULT_SIZE_M = (0.10, 0.10, 0.10)  # a label of a deployment's own vocabulary


def furniture_boxes(world: World) -> F64:
    """(M, 4) map-frame ``[xmin, ymin, xmax, ymax]`` of every furniture footprint (yaw included)."""
    rows = []
    for f in world.furniture:
        corners = f.footprint()
        rows.append([corners[:, 0].min(), corners[:, 1].min(), corners[:, 0].max(), corners[:, 1].max()])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def facings(world: World) -> list[Facing]:
    """From which side each seat and shelf of the world can be seen into (:class:`Facing`)."""
    out = [Facing.of(f.id, f.label, f.footprint(), f.yaw) for f in world.furniture]
    return [f for f in out if f is not None]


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
        size = OBJECT_SIZE_M.get(o.label, DEFAULT_SIZE_M)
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


LOOK_HEIGHT_M = 1.0  # a search looks at a support's top surface, at most this high (shelves: see look_heights)
LOOK_SPAN_M = 0.3  # one look covers shelf boards this far apart (the 49 degree camera sees 0.5 m at 0.55 m)
LOOK_ABOVE_M = 0.1  # a look aims this far above the boards it covers: at the things standing on them
# One look covers this much of a surface's length: the 63 degree camera sees 0.73 m of a shelf from the
# search's approach, 0.6 m away, and more of a deeper table; a 2 m shelf's ends were out of a single look
# at its middle. In bench/look.py's probe, parts of 0.9 m left as many objects out of sight as 1.2 m.
LOOK_WIDTH_M = 1.2
CAMERA_HEIGHT_M = 1.4  # the simulated robot's camera, above the floor
# Rendered (tests/planner/test_facing.py, 320x240): a cup on a board 0.12 m above a 1.4 m camera shows
# 651 pixels from the search's approach pose; on a board 0.4 m above it, none: the board hides it.
SEE_ABOVE_M = 0.2


def look_heights(board_heights: list[float], camera_height_m: float = CAMERA_HEIGHT_M) -> list[float]:
    """Where a search aims to see every board of a shelf, lowest first: consecutive boards within
    ``LOOK_SPAN_M`` of a look's lowest board share that look, aimed above their middle. A single
    surface is looked at where it is, capped at ``LOOK_HEIGHT_M``. Boards more than ``SEE_ABOVE_M``
    above the camera are not looked at: what stands on them cannot be seen (none when all are)."""
    if len(board_heights) == 1:
        return (
            [min(board_heights[0], LOOK_HEIGHT_M)] if board_heights[0] <= camera_height_m + SEE_ABOVE_M + 1e-9 else []
        )
    groups: list[list[float]] = []
    for h in sorted(h for h in board_heights if h <= camera_height_m + SEE_ABOVE_M + 1e-9):
        if groups and h - groups[-1][0] <= LOOK_SPAN_M:
            groups[-1].append(h)
        else:
            groups.append([h])
    return [round((g[0] + g[-1]) / 2 + LOOK_ABOVE_M, 2) for g in groups]


def landmarks(world: World, camera_height_m: float = CAMERA_HEIGHT_M) -> list[MapObject]:
    """The world's furniture as map objects for a search to visit, each positioned where a look should
    aim (see :func:`look_heights`). Furniture longer than ``LOOK_WIDTH_M`` is looked at in as many
    equal parts along its long side, ``<id>/1``, ``<id>/2``, ... (each with its own approach). A shelf
    whose boards need several looks gives one landmark per look: the lowest keeps the (part's) id,
    the others are ``<id>@<height>m`` at the same footprint. :func:`furniture_of` undoes the naming."""
    out = []
    for obj, f in zip(furniture_objects(world, 0), world.furniture, strict=True):
        heights = look_heights([sup.centre[2] for sup in f.supports()], camera_height_m)
        for part, xy, extent in _parts(f, obj):
            for k, z in enumerate(heights):
                oid = part if k == 0 else f"{part}@{z:.1f}m"
                out.append(msgspec.structs.replace(obj, id=oid, position=[xy[0], xy[1], z], extent=extent))
    return out


def furniture_of(landmark_id: str) -> str:
    """The furniture id of a :func:`landmarks` id (``shelf/2@1.4m`` -> ``shelf``)."""
    return landmark_id.split("@")[0].split("/")[0]


def _parts(f: Furniture, obj: MapObject) -> list[tuple[str, tuple[float, float], list[float]]]:
    """(id, centre x, y, map-frame extent) of each part of ``f`` a look covers, along its long side."""
    sx, sy = f.size[0], f.size[1]
    n = math.ceil(max(sx, sy) / LOOK_WIDTH_M - 1e-9)
    if n <= 1:
        return [(f.id, (obj.position[0], obj.position[1]), list(obj.extent))]
    c, s = math.cos(f.yaw), math.sin(f.yaw)
    along = (c, s) if sx >= sy else (-s, c)  # the long local axis in the map frame
    length, depth = max(sx, sy), min(sx, sy)
    out = []
    for i in range(n):
        u = -length / 2 + (i + 0.5) * length / n
        x, y = f.position[0] + u * along[0], f.position[1] + u * along[1]
        # the part's footprint, length / n by depth, rotated: its axis-aligned extent
        ex = abs(along[0]) * length / n + abs(along[1]) * depth
        ey = abs(along[1]) * length / n + abs(along[0]) * depth
        out.append((f"{f.id}/{i + 1}", (x, y), [ex, ey, obj.extent[2]]))
    return out
