"""World files: rooms, doors, furniture with support surfaces, objects and the user (map frame z up, metres).

A world is a TOML (or JSON) file. :func:`load_world` decodes it into a frozen :class:`World` and
validates it, raising :class:`WorldError` with a message that names the file and the bad entry
(``objects[4] 'blue_bottle': colour 'bleu' is not one of ...``). The simulator builds its scene
from it; the map store takes its rooms, doors and room connectivity from :meth:`World.rooms`.

Furniture frame: origin at the centre of the footprint on the floor, local x along ``size[0]``,
local y along ``size[1]``, z up; ``yaw_deg`` turns local x towards map y. Sofas, chairs and beds
have their back (head board) on the local +y side and face local -y; shelves are open on local -y.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, NoReturn

import msgspec
import numpy as np
from msgspec import Meta, Struct
from numpy.typing import NDArray

from shared.geometry import points_in_polygon, polygon_area
from shared.messages import Room
from shared.vocabulary import COLOURS, FURNITURE_CLASSES, OBJECT_CLASSES

WORLDS_DIR = Path(__file__).resolve().parent.parent / "services" / "robotsim" / "worlds"
WORLD_SUFFIXES = (".toml", ".json")

Vec2 = Annotated[list[float], Meta(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]
Positive = Annotated[float, Meta(gt=0.0)]

# Height of the sitting or lying surface of soft furniture, metres (the rest of the height is the back).
SEAT_HEIGHT_M: dict[str, float] = {"sofa": 0.45, "chair": 0.46, "bed": 0.55}
# Depth of the back rest or head board on the local +y side, metres.
BACK_DEPTH_M: dict[str, float] = {"sofa": 0.22, "chair": 0.06, "bed": 0.08}
PANEL_M = 0.03  # shelf side panels and boards
LOWEST_BOARD_M = 0.08  # a shelf's bottom board


class WorldError(ValueError):
    """A world file that cannot be used; the message names the file and the entry."""


class RoomSpec(Struct, frozen=True, forbid_unknown_fields=True):
    id: str
    name: str
    polygon: Annotated[list[Vec2], Meta(min_length=3)]  # map-frame x, y vertices


class Door(Struct, frozen=True, forbid_unknown_fields=True):
    """An opening in the wall between two rooms, centred at ``position`` on the shared wall."""

    rooms: Annotated[list[str], Meta(min_length=2, max_length=2)]
    position: Vec2
    width_m: Positive = 0.9


class Support(Struct, frozen=True):
    """A horizontal rectangle something can stand on: centre on the surface, half sizes along the furniture axes."""

    furniture: str
    level: int
    centre: Vec3  # map frame, z is the surface height
    half: Vec2  # half extents along the furniture's local x and y, metres
    yaw: float  # radians

    def to_map(self, uv: NDArray[np.floating] | list[float]) -> NDArray[np.float64]:
        """Offsets (..., 2) in the support's axes (metres from its centre) to map-frame x, y."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        p = np.asarray(uv, dtype=np.float64)
        return np.stack(
            [self.centre[0] + c * p[..., 0] - s * p[..., 1], self.centre[1] + s * p[..., 0] + c * p[..., 1]], -1
        )

    def to_local(self, xy: NDArray[np.floating] | list[float]) -> NDArray[np.float64]:
        """Map-frame x, y (..., 2) to offsets in the support's axes."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        p = np.asarray(xy, dtype=np.float64)
        dx, dy = p[..., 0] - self.centre[0], p[..., 1] - self.centre[1]
        return np.stack([c * dx + s * dy, -s * dx + c * dy], -1)

    def contains(self, xy: NDArray[np.floating] | list[float], margin_m: float = 0.0) -> NDArray[np.bool_]:
        """Whether map-frame points (..., 2) lie over the surface, shrunk by ``margin_m``."""
        uv = self.to_local(xy)
        inside: NDArray[np.bool_] = (np.abs(uv[..., 0]) <= self.half[0] - margin_m) & (
            np.abs(uv[..., 1]) <= self.half[1] - margin_m
        )
        return inside


class Furniture(Struct, frozen=True, forbid_unknown_fields=True):
    """A static piece of furniture: footprint centre, size (local x, local y, height) and yaw."""

    id: str
    label: str
    position: Vec2
    size: Vec3
    yaw_deg: float = 0.0
    colour: str = "brown"
    levels: Annotated[int, Meta(ge=1, le=8)] = 1  # shelf boards that carry things (shelves only)

    @property
    def yaw(self) -> float:
        return math.radians(self.yaw_deg)

    def supports(self) -> list[Support]:
        """The surfaces things can stand on, lowest first (a shelf has ``levels`` boards, the top board last)."""
        sx, sy, sz = self.size
        yaw = self.yaw
        c, s = math.cos(yaw), math.sin(yaw)
        if self.label == "shelf":
            if self.levels == 1:
                heights = [sz]
            else:
                heights = [LOWEST_BOARD_M + k * (sz - LOWEST_BOARD_M) / (self.levels - 1) for k in range(self.levels)]
            half = [sx / 2 - PANEL_M, sy / 2 - PANEL_M]
            return [
                Support(self.id, k, [self.position[0], self.position[1], h], half, yaw) for k, h in enumerate(heights)
            ]
        if self.label in SEAT_HEIGHT_M:
            back = BACK_DEPTH_M[self.label]
            # the seat is the footprint minus the back rest on local +y
            off = -back / 2
            centre = [self.position[0] - s * off, self.position[1] + c * off, min(sz, SEAT_HEIGHT_M[self.label])]
            return [Support(self.id, 0, centre, [sx / 2, (sy - back) / 2], yaw)]
        return [Support(self.id, 0, [self.position[0], self.position[1], sz], [sx / 2, sy / 2], yaw)]

    def footprint(self) -> NDArray[np.float64]:
        """The four map-frame x, y corners of the footprint, counter-clockwise."""
        sx, sy = self.size[0] / 2, self.size[1] / 2
        base = Support(self.id, 0, [self.position[0], self.position[1], 0.0], [sx, sy], self.yaw)
        return base.to_map(np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]))


class ObjectSpec(Struct, frozen=True, forbid_unknown_fields=True):
    """A small movable object, standing on a furniture support (``on``) or at a map-frame ``position``.

    ``at`` is the offset in metres from the support's centre along the furniture's local axes;
    ``position`` is the map-frame centre of the object's base (z = 0 on the floor).
    """

    id: str
    label: str
    colour: str
    on: str | None = None
    at: Vec2 = msgspec.field(default_factory=lambda: [0.0, 0.0])
    level: Annotated[int, Meta(ge=0)] = 0
    position: Vec3 | None = None
    yaw_deg: float = 0.0


class RobotStart(Struct, frozen=True, forbid_unknown_fields=True):
    pose: Vec3  # x, y metres, yaw degrees


class UserSpec(Struct, frozen=True, forbid_unknown_fields=True):
    """The person the robot hands things to (stands still)."""

    position: Vec2
    name: str = "user"


class World(Struct, frozen=True, forbid_unknown_fields=True):
    """One validated world (build it with :func:`load_world`)."""

    name: str
    robot: RobotStart
    user: UserSpec
    room_specs: list[RoomSpec] = msgspec.field(name="rooms", default_factory=list)  # "rooms" in the file
    doors: list[Door] = msgspec.field(default_factory=list)
    furniture: list[Furniture] = msgspec.field(default_factory=list)
    objects: list[ObjectSpec] = msgspec.field(default_factory=list)
    description: str = ""
    wall_height_m: Positive = 2.5

    # -- map store view
    def rooms(self) -> list[Room]:
        """Rooms as wire messages, ``connected`` listing the rooms a door leads to (sorted)."""
        links: dict[str, set[str]] = {r.id: set() for r in self.room_specs}
        for d in self.doors:
            a, b = d.rooms
            links[a].add(b)
            links[b].add(a)
        return [
            Room(id=r.id, name=r.name, polygon=[list(v) for v in r.polygon], connected=sorted(links[r.id]))
            for r in self.room_specs
        ]

    # -- lookups
    def room_of(self, xy: NDArray[np.floating] | list[float]) -> str | None:
        """Id of the first room whose polygon holds map-frame point ``xy``, or None."""
        p = np.asarray(xy, dtype=np.float64).reshape(1, 2)
        for r in self.room_specs:
            if points_in_polygon(p, r.polygon)[0]:
                return r.id
        return None

    def rooms_of(self, xy: NDArray[np.floating]) -> list[str | None]:
        """Room id of each (N, 2) map-frame point (None outside every room)."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out: list[str | None] = [None] * len(p)
        for r in reversed(self.room_specs):
            for i in np.flatnonzero(points_in_polygon(p, r.polygon)):
                out[int(i)] = r.id
        return out

    def furniture_by_id(self) -> dict[str, Furniture]:
        return {f.id: f for f in self.furniture}

    def supports(self) -> list[Support]:
        """Every support surface of every piece of furniture."""
        return [s for f in self.furniture for s in f.supports()]

    def object_base(self, obj: ObjectSpec) -> list[float]:
        """Map-frame centre of the object's base as the file places it: x, y, z (metres)."""
        if obj.position is not None:
            return [float(v) for v in obj.position]
        furniture = self.furniture_by_id()[str(obj.on)]
        support = furniture.supports()[obj.level]
        xy = support.to_map(obj.at)
        return [float(xy[0]), float(xy[1]), float(support.centre[2])]

    def bounds(self) -> tuple[float, float, float, float]:
        """x_min, y_min, x_max, y_max over every room polygon, metres."""
        pts = np.array([v for r in self.room_specs for v in r.polygon], dtype=np.float64)
        return float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())


def shipped_worlds() -> list[str]:
    """Names of the worlds that ship with the simulator."""
    return sorted({p.stem for p in WORLDS_DIR.iterdir() if p.suffix in WORLD_SUFFIXES}) if WORLDS_DIR.is_dir() else []


def find_world(path_or_name: str | Path) -> Path:
    """A world file's path from a path, or a shipped world's name (``apartment``)."""
    path = Path(path_or_name)
    if path.is_file():
        return path
    for suffix in WORLD_SUFFIXES:
        candidate = WORLDS_DIR / f"{path_or_name}{suffix}"
        if candidate.is_file():
            return candidate
    raise WorldError(
        f"no world file {str(path_or_name)!r} and no shipped world of that name (shipped: {shipped_worlds()})"
    )


def load_world(path_or_name: str | Path) -> World:
    """Decode and validate a world file (TOML or JSON) or a shipped world by name; raises WorldError."""
    path = find_world(path_or_name)
    try:
        raw: Any = json.loads(path.read_text()) if path.suffix == ".json" else tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise WorldError(f"world {path}: not valid {path.suffix[1:].upper()}: {e}") from e
    return world_from_data(raw, str(path))


def world_from_data(data: Any, where: str = "world") -> World:
    """Validate decoded file data (a dict) into a World; raises WorldError naming the bad entry."""
    try:
        world = msgspec.convert(data, World, strict=True)
    except msgspec.ValidationError as e:
        raise WorldError(f"{where}: {e}") from e
    validate_world(world, where)
    return world


def _distance_to_polygon_edges(p: NDArray[np.float64], polygon: list[list[float]]) -> float:
    a = np.asarray(polygon, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return float(np.linalg.norm(closest - p, axis=1).min())


def validate_world(world: World, where: str = "world") -> None:
    """Check ids, vocabulary, geometry and references; raises WorldError naming the first bad entry."""

    def fail(entry: str, problem: str) -> NoReturn:
        raise WorldError(f"{where}: {entry}: {problem}")

    if not world.name:
        fail("name", "is empty")
    if not world.room_specs:
        fail("rooms", "a world needs at least one room")
    seen: dict[str, str] = {}
    groups: tuple[tuple[str, Sequence[RoomSpec | Furniture | ObjectSpec]], ...] = (
        ("rooms", world.room_specs),
        ("furniture", world.furniture),
        ("objects", world.objects),
    )
    for kind, items in groups:
        for i, item in enumerate(items):
            entry = f"{kind}[{i}] {item.id!r}"
            if not item.id or any(c in item.id for c in "/*$?# "):
                fail(entry, "an id must be non-empty without / * $ ? # or spaces")
            if item.id in seen:
                fail(entry, f"id already used by {seen[item.id]}")
            seen[item.id] = entry
    room_ids = {r.id for r in world.room_specs}
    for i, r in enumerate(world.room_specs):
        if polygon_area(r.polygon) < 0.25:
            fail(f"rooms[{i}] {r.id!r}", f"polygon area {polygon_area(r.polygon):.3f} m² is too small")
        if not all(math.isfinite(v) for vertex in r.polygon for v in vertex):
            fail(f"rooms[{i}] {r.id!r}", "polygon holds a non-finite vertex")
    rooms = {r.id: r for r in world.room_specs}
    for i, d in enumerate(world.doors):
        entry = f"doors[{i}] {d.rooms}"
        for rid in d.rooms:
            if rid not in room_ids:
                fail(entry, f"room {rid!r} does not exist (rooms: {sorted(room_ids)})")
        if d.rooms[0] == d.rooms[1]:
            fail(entry, "a door joins two different rooms")
        p = np.asarray(d.position, dtype=np.float64)
        for rid in d.rooms:
            gap = _distance_to_polygon_edges(p, rooms[rid].polygon)
            if gap > 0.25:
                fail(entry, f"position {d.position} is {gap:.2f} m from the wall of room {rid!r} (at most 0.25)")
    for i, f in enumerate(world.furniture):
        entry = f"furniture[{i}] {f.id!r}"
        if f.label not in FURNITURE_CLASSES:
            fail(entry, f"label {f.label!r} is not a furniture class (one of {list(FURNITURE_CLASSES)})")
        if f.colour not in COLOURS:
            fail(entry, f"colour {f.colour!r} is not one of {list(COLOURS)}")
        if min(f.size) <= 0:
            fail(entry, f"size {f.size} must be positive")
        if f.levels > 1 and f.label != "shelf":
            fail(entry, "only a shelf has more than one level")
        room = world.room_of(f.position)
        if room is None:
            fail(entry, f"position {f.position} lies in no room")
        corners = f.footprint()
        inset = corners.mean(0) + (corners - corners.mean(0)) * 0.97  # a few mm of slack at the walls
        if not points_in_polygon(inset, rooms[room].polygon).all():
            fail(entry, f"footprint {np.round(corners, 2).tolist()} sticks out of room {room!r}")
    furniture = world.furniture_by_id()
    for i, o in enumerate(world.objects):
        entry = f"objects[{i}] {o.id!r}"
        if o.label not in OBJECT_CLASSES:
            fail(entry, f"label {o.label!r} is not an object class (one of {list(OBJECT_CLASSES)})")
        if o.colour not in COLOURS:
            fail(entry, f"colour {o.colour!r} is not one of {list(COLOURS)}")
        if (o.on is None) == (o.position is None):
            fail(entry, "give exactly one of 'on' (a furniture id) and 'position'")
        if o.on is not None:
            if o.on not in furniture:
                fail(entry, f"'on' names {o.on!r}, which is no furniture (furniture: {sorted(furniture)})")
            supports = furniture[o.on].supports()
            if o.level >= len(supports):
                fail(entry, f"level {o.level} but {o.on!r} has {len(supports)} support level(s)")
            s = supports[o.level]
            if abs(o.at[0]) > s.half[0] or abs(o.at[1]) > s.half[1]:
                fail(entry, f"'at' {o.at} lies off {o.on!r}'s surface (half size {[round(h, 3) for h in s.half]})")
        elif o.position is not None and world.room_of(o.position[:2]) is None:
            fail(entry, f"position {o.position} lies in no room")
    if world.room_of(world.robot.pose[:2]) is None:
        fail("robot.pose", f"{world.robot.pose} lies in no room")
    if world.room_of(world.user.position) is None:
        fail("user.position", f"{world.user.position} lies in no room")
