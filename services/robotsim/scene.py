"""A renderable scene: a world's walls, floor, furniture and objects as primitive arrays (map frame, metres).

:class:`SceneBuilder` turns a :class:`shared.world.World` and the current object states into a
:class:`Scene` the renderer draws. Segment ids: 1 is the floor, 2 the walls (the two stuff
segments), then furniture, then objects; distractors (shapes outside the vocabulary) get ids
whose segment has ``label=None`` and are void in the panoptic output.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from services.robotsim.shapes import (
    COLOUR_RGB,
    MATERIAL_RGB,
    Kind,
    Part,
    furniture_parts,
    object_parts,
)
from shared.geometry import points_in_polygon
from shared.world import Support, World

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

FLOOR_ID = 1
WALL_ID = 2
FLOOR_RES_M = 0.05
WALL_INSET_M = 0.01  # walls sit just inside each room, so back-to-back walls never fight
DOOR_HEIGHT_M = 2.05


class Texture:
    PLAIN = 0
    STRIPES = 1
    CHECKER = 2
    GRAIN = 3


@dataclass(frozen=True)
class Segment:
    """What one instance id stands for."""

    id: int
    label: str | None  # None: a distractor, void in the panoptic output
    isthing: bool
    object_id: str | None = None  # world id of an object or piece of furniture
    colour: str | None = None
    aabb_min: tuple[float, float, float] = (0.0, 0.0, 0.0)  # map frame
    aabb_max: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_z: float = 0.0  # height of the surface it stands on
    supports: tuple[Support, ...] = ()  # furniture surfaces


@dataclass(frozen=True)
class ObjectState:
    """A small object as the simulator holds it: base centre (x, y, z) in the map frame and yaw (rad)."""

    id: str
    label: str
    colour: str
    base: tuple[float, float, float]
    yaw: float = 0.0
    held: bool = False  # held by the robot or the user: not drawn

    def moved(self, base: Sequence[float], yaw: float | None = None) -> ObjectState:
        return replace(
            self, base=(float(base[0]), float(base[1]), float(base[2])), yaw=self.yaw if yaw is None else yaw
        )


@dataclass(frozen=True)
class Distractor:
    """A shape that is in no class of the vocabulary (void): part list in its own frame at ``base``."""

    parts: tuple[Part, ...]
    rgb: tuple[float, float, float]
    base: tuple[float, float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class Lighting:
    """A directional light, ambient and a fill light from the camera; ``direction`` points from the light
    into the scene (map frame)."""

    direction: tuple[float, float, float] = (0.35, 0.25, -0.9)
    ambient: float = 0.45
    diffuse: float = 0.6
    fill: float = 0.25
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    background: tuple[float, float, float] = (0.1, 0.1, 0.12)


@dataclass(frozen=True)
class Look:
    """Surface pattern of one owner: texture kind, spatial frequency (rad/m), amplitude and brightness."""

    texture: int = Texture.PLAIN
    frequency: float = 40.0
    amplitude: float = 0.0
    brightness: float = 1.0
    axis: int = 0


@dataclass(frozen=True)
class Appearance:
    """Colours, textures and light of a scene; :meth:`random` is the domain randomisation."""

    lighting: Lighting = Lighting()
    wall_rgb: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # per room id
    floor_rgb: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    floor_texture: dict[str, int] = field(default_factory=dict)
    furniture_colour: dict[str, str] = field(default_factory=dict)  # overrides the world's colour names
    looks: dict[str, Look] = field(default_factory=dict)  # per owner id
    random_looks: bool = False
    seed: int = 0

    @staticmethod
    def random(world: World, rng: np.random.Generator) -> Appearance:
        """Randomised light, wall and floor colours, furniture colours and textures (from ``rng``)."""
        from shared.vocabulary import COLOURS

        d = rng.normal(0.0, 1.0, 3)
        d[2] = -abs(d[2]) - 0.6
        d /= np.linalg.norm(d)
        lighting = Lighting(
            direction=(float(d[0]), float(d[1]), float(d[2])),
            ambient=float(rng.uniform(0.35, 0.6)),
            diffuse=float(rng.uniform(0.35, 0.8)),
            fill=float(rng.uniform(0.1, 0.35)),
            tint=triple(rng.uniform(0.88, 1.0, 3)),
            background=triple(rng.uniform(0.0, 0.3, 3)),
        )

        def pale() -> tuple[float, float, float]:
            base = rng.uniform(0.55, 0.95)
            return triple(np.clip(base + rng.normal(0, 0.06, 3), 0, 1))

        rooms = [r.id for r in world.room_specs]
        furniture_names = [c for c in COLOURS if c not in ("pink", "purple")]
        return Appearance(
            lighting=lighting,
            wall_rgb={r: pale() for r in rooms},
            floor_rgb={r: triple(rng.uniform(0.2, 0.75, 3)) for r in rooms},
            floor_texture={r: int(rng.integers(0, 4)) for r in rooms},
            furniture_colour={
                f.id: str(rng.choice(furniture_names)) if rng.random() < 0.5 else f.colour for f in world.furniture
            },
            random_looks=True,
            seed=int(rng.integers(0, 2**31)),
        )

    def colour_of_furniture(self, fid: str, default: str) -> str:
        return self.furniture_colour.get(fid, default)

    def look(self, owner: str, label: str) -> Look:
        if owner in self.looks:
            return self.looks[owner]
        h = zlib.crc32(f"{self.seed}:{owner}".encode())
        rng = np.random.default_rng(h)
        if self.random_looks:
            return Look(
                texture=int(rng.integers(0, 4)),
                frequency=float(rng.uniform(15.0, 120.0)),
                amplitude=float(rng.uniform(0.0, 0.18)),
                brightness=float(rng.uniform(0.9, 1.08)),
                axis=int(rng.integers(0, 3)),
            )
        if label in ("table", "desk", "shelf", "cabinet", "counter", "chair"):
            return Look(Texture.GRAIN, float(rng.uniform(50, 80)), 0.06, 1.0, int(rng.integers(0, 2)))
        if label == "box":
            return Look(Texture.GRAIN, 90.0, 0.05)
        return Look(Texture.PLAIN, 40.0, 0.0, float(rng.uniform(0.96, 1.03)))


@dataclass(frozen=True)
class Scene:
    """Primitive arrays in the map frame, ready to ray-cast; N primitives.

    ``half`` holds box half sizes, (radius, radius, half height) for cylinders, (r, r, r) for
    spheres and (half width, 0, half height) for quads; ``yaw`` turns a primitive's local x
    towards map y. ``floor_rgb`` (Gy, Gx, 3) is NaN outside every room.
    """

    kind: NDArray[np.int8]  # (N,) shapes.Kind
    centre: F64  # (N, 3)
    half: F64  # (N, 3)
    yaw: F64  # (N,)
    albedo: F32  # (N, 3) 0..1
    segment: NDArray[np.uint16]  # (N,) instance id
    texture: NDArray[np.int8]  # (N,)
    tex_frequency: F32  # (N,) rad/m
    tex_amplitude: F32  # (N,)
    tex_axis: NDArray[np.int8]  # (N,)
    hollow: NDArray[np.bool_]  # (N,)
    occluder: NDArray[np.bool_]  # (N,) walls: drawn first so what lies behind them is culled
    floor_rgb: F32  # (Gy, Gx, 3)
    floor_origin: tuple[float, float]  # map x, y of cell (0, 0)'s corner
    floor_res_m: float
    segments: dict[int, Segment]
    lighting: Lighting

    @property
    def size(self) -> int:
        return int(self.kind.shape[0])

    def segment_of_object(self, object_id: str) -> int | None:
        for s in self.segments.values():
            if s.object_id == object_id and s.label is not None:
                return s.id
        return None


@dataclass
class _Prims:
    kind: list[int] = field(default_factory=list)
    centre: list[list[float]] = field(default_factory=list)
    half: list[list[float]] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    albedo: list[tuple[float, float, float]] = field(default_factory=list)
    segment: list[int] = field(default_factory=list)
    look: list[Look] = field(default_factory=list)
    hollow: list[bool] = field(default_factory=list)
    occluder: list[bool] = field(default_factory=list)

    def add(
        self,
        kind: int,
        centre: Sequence[float],
        half: Sequence[float],
        yaw: float,
        albedo: tuple[float, float, float],
        segment: int,
        look: Look,
        hollow: bool = False,
        occluder: bool = False,
    ) -> None:
        self.kind.append(kind)
        self.centre.append([float(v) for v in centre])
        self.half.append([float(v) for v in half])
        self.yaw.append(float(yaw))
        self.albedo.append(albedo)
        self.segment.append(segment)
        self.look.append(look)
        self.hollow.append(hollow)
        self.occluder.append(occluder)

    def extend(self, other: _Prims) -> None:
        for name in ("kind", "centre", "half", "yaw", "albedo", "segment", "look", "hollow", "occluder"):
            getattr(self, name).extend(getattr(other, name))

    def add_parts(
        self,
        parts: Sequence[Part],
        base: Sequence[float],
        yaw: float,
        body: tuple[float, float, float],
        segment: int,
        look: Look,
    ) -> tuple[F64, F64]:
        """Place parts at ``base`` turned by ``yaw``; returns the map-frame AABB (min, max)."""
        c, s = math.cos(yaw), math.sin(yaw)
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for p in parts:
            cx, cy, cz = p.centre
            centre = [base[0] + c * cx - s * cy, base[1] + s * cx + c * cy, base[2] + cz]
            rgb = body if p.role == "body" else MATERIAL_RGB[p.role]
            self.add(p.kind, centre, p.half, yaw, _scaled(rgb, look.brightness), segment, look, p.hollow)
            hx, hy, hz = p.half
            if p.kind == Kind.BOX:
                ex, ey = abs(c) * hx + abs(s) * hy, abs(s) * hx + abs(c) * hy
            else:
                ex, ey = hx, hy
            lo = np.minimum(lo, [centre[0] - ex, centre[1] - ey, centre[2] - hz])
            hi = np.maximum(hi, [centre[0] + ex, centre[1] + ey, centre[2] + hz])
        return lo, hi


def _scaled(rgb: tuple[float, float, float], k: float) -> tuple[float, float, float]:
    return (min(rgb[0] * k, 1.0), min(rgb[1] * k, 1.0), min(rgb[2] * k, 1.0))


def _ccw(polygon: list[list[float]]) -> F64:
    p = np.asarray(polygon, dtype=np.float64)
    signed = 0.5 * float(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))
    return p if signed > 0 else p[::-1].copy()


class FloorCells:
    """Which room each floor cell (FLOOR_RES_M square, map frame) lies in; -1 outside every room."""

    def __init__(self, world: World) -> None:
        x0, y0, x1, y1 = world.bounds()
        x0, y0 = x0 - 0.2, y0 - 0.2
        gx, gy = math.ceil((x1 + 0.2 - x0) / FLOOR_RES_M), math.ceil((y1 + 0.2 - y0) / FLOOR_RES_M)
        self.origin = (x0, y0)
        self.x, self.y = np.meshgrid(x0 + (np.arange(gx) + 0.5) * FLOOR_RES_M, y0 + (np.arange(gy) + 0.5) * FLOOR_RES_M)
        pts = np.stack([self.x.ravel(), self.y.ravel()], 1)
        room = np.full(len(pts), -1, dtype=np.int16)
        for k in reversed(range(len(world.room_specs))):
            room[points_in_polygon(pts, world.room_specs[k].polygon)] = k
        self.room = room.reshape(gy, gx)  # (Gy, Gx) index into world.room_specs


class SceneBuilder:
    """Builds scenes of one world: walls, floor and furniture once, objects per call.

    ``floor_cells`` may be shared between builders of the same world (it only depends on the rooms).
    """

    def __init__(
        self, world: World, appearance: Appearance | None = None, floor_cells: FloorCells | None = None
    ) -> None:
        self.world = world
        self.appearance = appearance or Appearance()
        self.floor_cells = floor_cells or FloorCells(world)
        self._static = _Prims()
        self._looks: dict[tuple[str, str], Look] = {}
        self._segments: dict[int, Segment] = {
            FLOOR_ID: Segment(FLOOR_ID, "floor", False),
            WALL_ID: Segment(WALL_ID, "wall", False),
        }
        self._add_walls()
        self._add_furniture()
        self._floor_rgb, self._floor_origin = self._floor_grid()
        self.first_object_id = max(self._segments) + 1

    def _look(self, owner: str, label: str) -> Look:
        key = (owner, label)
        if key not in self._looks:
            self._looks[key] = self.appearance.look(owner, label)
        return self._looks[key]

    # -- static parts
    def _add_walls(self) -> None:
        a = self.appearance
        height = self.world.wall_height_m
        for w in wall_pieces(self.world):
            rgb = a.wall_rgb.get(w.room, (0.86, 0.85, 0.81))
            look = Look() if not a.random_looks else self._look(f"wall:{w.room}", "wall")
            if w.door:
                if height <= DOOR_HEIGHT_M:
                    continue
                zc, hz = (height + DOOR_HEIGHT_M) / 2, (height - DOOR_HEIGHT_M) / 2  # the lintel over a door
            else:
                zc, hz = height / 2, height / 2
            mid = (w.start + w.end) / 2 + w.inward * WALL_INSET_M
            yaw = math.atan2(w.end[1] - w.start[1], w.end[0] - w.start[0])
            half_width = float(np.linalg.norm(w.end - w.start)) / 2
            self._static.add(
                Kind.QUAD, [mid[0], mid[1], zc], [half_width, 0.0, hz], yaw, rgb, WALL_ID, look, occluder=True
            )

    def _add_furniture(self) -> None:
        next_id = WALL_ID + 1
        for f in self.world.furniture:
            colour = self.appearance.colour_of_furniture(f.id, f.colour)
            look = self._look(f.id, f.label)
            lo, hi = self._static.add_parts(
                furniture_parts(f), [f.position[0], f.position[1], 0.0], f.yaw, COLOUR_RGB[colour], next_id, look
            )
            self._segments[next_id] = Segment(
                next_id, f.label, True, f.id, colour, _t(lo), _t(hi), 0.0, tuple(f.supports())
            )
            next_id += 1

    def _floor_grid(self) -> tuple[F32, tuple[float, float]]:
        cells = self.floor_cells
        grid = np.full((cells.room.size, 3), np.nan, dtype=np.float32)
        a = self.appearance
        room_of_cell = cells.room.reshape(-1)
        for k_room, room in enumerate(self.world.room_specs):
            inside = room_of_cell == k_room
            rgb = np.asarray(a.floor_rgb.get(room.id, (0.55, 0.45, 0.35)), dtype=np.float32)
            kind = a.floor_texture.get(room.id, Texture.STRIPES)
            px, py = cells.x.reshape(-1)[inside], cells.y.reshape(-1)[inside]
            h = zlib.crc32(f"{a.seed}:floor:{room.id}".encode())
            if kind == Texture.STRIPES:  # planks with a brightness per plank
                plank = np.floor(py / 0.2).astype(np.int64)
                k = 0.9 + 0.2 * ((plank * 2654435761 + h) % 1000) / 1000.0
            elif kind == Texture.CHECKER:  # tiles with grout lines
                fx, fy = np.mod(px, 0.5), np.mod(py, 0.5)
                k = np.where((fx < 0.05) | (fy < 0.05), 0.75, 1.0)
            elif kind == Texture.GRAIN:
                k = 1.0 + 0.06 * np.sin(px * 23.0 + np.sin(py * 7.0) * 2.0)
            else:
                k = np.ones_like(px)
            grid[inside] = np.clip(rgb[None, :] * np.asarray(k, dtype=np.float32)[:, None], 0.0, 1.0)
        return grid.reshape(*cells.room.shape, 3), cells.origin

    # -- per scene
    def build(self, objects: Sequence[ObjectState], distractors: Sequence[Distractor] = ()) -> Scene:
        """A scene with the static parts, every object not held, and the distractors."""
        prims = _Prims()
        prims.extend(self._static)
        segments = dict(self._segments)
        next_id = self.first_object_id
        for o in objects:
            if o.held:
                continue
            look = self._look(o.id, o.label)
            lo, hi = prims.add_parts(object_parts(o.label), o.base, o.yaw, COLOUR_RGB[o.colour], next_id, look)
            segments[next_id] = Segment(next_id, o.label, True, o.id, o.colour, _t(lo), _t(hi), o.base[2])
            next_id += 1
        for d in distractors:
            look = self._look(f"distractor:{next_id}", "distractor")
            lo, hi = prims.add_parts(d.parts, d.base, d.yaw, d.rgb, next_id, look)
            segments[next_id] = Segment(next_id, None, True, None, None, _t(lo), _t(hi), d.base[2])
            next_id += 1
        looks = prims.look
        return Scene(
            kind=np.asarray(prims.kind, dtype=np.int8),
            centre=np.asarray(prims.centre, dtype=np.float64).reshape(-1, 3),
            half=np.asarray(prims.half, dtype=np.float64).reshape(-1, 3),
            yaw=np.asarray(prims.yaw, dtype=np.float64),
            albedo=np.asarray(prims.albedo, dtype=np.float32).reshape(-1, 3),
            segment=np.asarray(prims.segment, dtype=np.uint16),
            texture=np.asarray([lk.texture for lk in looks], dtype=np.int8),
            tex_frequency=np.asarray([lk.frequency for lk in looks], dtype=np.float32),
            tex_amplitude=np.asarray([lk.amplitude for lk in looks], dtype=np.float32),
            tex_axis=np.asarray([lk.axis for lk in looks], dtype=np.int8),
            hollow=np.asarray(prims.hollow, dtype=bool),
            occluder=np.asarray(prims.occluder, dtype=bool),
            floor_rgb=self._floor_rgb,
            floor_origin=self._floor_origin,
            floor_res_m=FLOOR_RES_M,
            segments=segments,
            lighting=self.appearance.lighting,
        )


def triple(v: Sequence[float] | NDArray[np.floating]) -> tuple[float, float, float]:
    """Three numbers as a tuple of Python floats (colours, positions)."""
    return (float(v[0]), float(v[1]), float(v[2]))


def _t(v: F64) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


@dataclass(frozen=True)
class WallPiece:
    """A straight piece of a room's wall on its polygon edge (map frame x, y); ``door`` marks an opening."""

    room: str
    start: F64  # (2,)
    end: F64  # (2,)
    inward: F64  # (2,) unit normal into the room
    door: bool


def wall_pieces(world: World) -> list[WallPiece]:
    """Every room's walls, split where a door cuts them; door openings are pieces with ``door=True``."""
    out: list[WallPiece] = []
    for room in world.room_specs:
        poly = _ccw(room.polygon)
        doors = [d for d in world.doors if room.id in d.rooms]
        for i in range(len(poly)):
            p0, p1 = poly[i], poly[(i + 1) % len(poly)]
            length = float(np.linalg.norm(p1 - p0))
            if length < 1e-6:
                continue
            u = (p1 - p0) / length
            inward = np.array([-u[1], u[0]])
            cuts: list[tuple[float, float]] = []
            for d in doors:
                q = np.asarray(d.position) - p0
                along = float(q @ u)
                if abs(float(q @ inward)) < 0.3 and -d.width_m / 2 < along < length + d.width_m / 2:
                    cuts.append((max(along - d.width_m / 2, 0.0), min(along + d.width_m / 2, length)))
            for s0, s1 in _subtract(0.0, length, cuts):
                out.append(WallPiece(room.id, p0 + u * s0, p0 + u * s1, inward, False))
            for s0, s1 in cuts:
                if s1 > s0:
                    out.append(WallPiece(room.id, p0 + u * s0, p0 + u * s1, inward, True))
    return out


def _subtract(start: float, end: float, cuts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The parts of [start, end] left after removing the intervals ``cuts`` (pieces under 1 cm dropped)."""
    pieces = [(start, end)]
    for c0, c1 in cuts:
        out = []
        for p0, p1 in pieces:
            if c1 <= p0 or c0 >= p1:
                out.append((p0, p1))
                continue
            if c0 > p0:
                out.append((p0, c0))
            if c1 < p1:
                out.append((c1, p1))
        pieces = out
    return [(p0, p1) for p0, p1 in pieces if p1 - p0 > 0.01]


def objects_from_world(world: World) -> list[ObjectState]:
    """The world file's objects at their initial places."""
    return [
        ObjectState(o.id, o.label, o.colour, triple(world.object_base(o)), math.radians(o.yaw_deg))
        for o in world.objects
    ]
