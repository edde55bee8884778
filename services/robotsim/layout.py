"""Furniture layout randomisation for dataset exports: the same rooms, furnished differently.

:func:`vary_layout` resizes every piece of furniture, slides it along the wall it stands against, and moves
tables and chairs anywhere in their room at a new heading. A piece keeps inside its room and clear of the
others, of the doorways and of objects standing on the floor; when no new place fits after a few draws it
stays as written. Objects on a piece keep their relative place on its (resized) surface.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import NDArray

from shared.geometry import points_in_polygon
from shared.world import Furniture, ObjectSpec, World

FREE_STANDING = frozenset({"table", "chair"})  # moved anywhere in the room; the rest keep to their wall
SIZE_LOW, SIZE_HIGH = (0.75, 0.8, 0.9), (1.3, 1.2, 1.12)  # uniform factors on length, depth and height
SLIDE_SD_M = 0.3  # along the wall (local x)
NUDGE_SD_M = 0.05  # away from or towards the wall (local y)
TURN_SD_DEG = 4.0
RELOCATE_P = 0.5  # share of free-standing pieces moved anywhere in their room
CLEARANCE_M = 0.05  # kept between two pieces
DOOR_DEPTH_M = 0.5  # kept clear on each side of a doorway
FLOOR_OBJECT_M = 0.3  # footprint side kept clear around an object standing on the floor
TRIES = 12


def _rectangle(centre: NDArray[np.float64], half: NDArray[np.float64], yaw: float) -> NDArray[np.float64]:
    """The four corners (4, 2) of a rectangle with half sizes ``half`` along axes turned by ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * half
    corners: NDArray[np.float64] = centre + local @ np.array([[c, s], [-s, c]])
    return corners


def _clearance(f: Furniture) -> NDArray[np.float64]:
    """``f``'s footprint grown by half the clearance kept between two pieces."""
    sx, sy, sz = f.size
    return msgspec.structs.replace(f, size=[sx + CLEARANCE_M, sy + CLEARANCE_M, sz]).footprint()


def _overlap(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    """Whether two convex polygons (N, 2) overlap (separating-axis test; touching edges do not)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, 0) - poly
        for nx, ny in np.stack([-edges[:, 1], edges[:, 0]], 1):
            pa, pb = a @ (nx, ny), b @ (nx, ny)
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def _keep_out(world: World) -> list[NDArray[np.float64]]:
    """Areas no piece may cover: doorways (both sides) and objects standing on the floor."""
    out = []
    for d in world.doors:
        side = max(d.width_m / 2, DOOR_DEPTH_M)
        out.append(_rectangle(np.array(d.position, dtype=np.float64), np.array([side, side]), 0.0))
    for o in world.objects:
        if o.position is not None:
            half = np.full(2, FLOOR_OBJECT_M / 2)
            out.append(_rectangle(np.array(o.position[:2], dtype=np.float64), half, math.radians(o.yaw_deg)))
    return out


def _candidate(f: Furniture, room: list[list[float]], rng: np.random.Generator) -> Furniture:
    size = [float(v) for v in np.asarray(f.size) * rng.uniform(SIZE_LOW, SIZE_HIGH)]
    if f.label in FREE_STANDING and rng.random() < RELOCATE_P:
        xy = rng.uniform(np.min(room, 0), np.max(room, 0))
        yaw_deg = f.yaw_deg + 90.0 * int(rng.integers(4)) + float(rng.normal(0.0, TURN_SD_DEG))
    else:
        du, dv = rng.normal(0.0, SLIDE_SD_M), rng.normal(0.0, NUDGE_SD_M)
        c, s = math.cos(f.yaw), math.sin(f.yaw)
        xy = np.array(f.position) + np.array([c * du - s * dv, s * du + c * dv])
        yaw_deg = f.yaw_deg + float(rng.normal(0.0, TURN_SD_DEG))
    return msgspec.structs.replace(f, position=[float(xy[0]), float(xy[1])], size=size, yaw_deg=yaw_deg)


def _fits(f: Furniture, room: list[list[float]], others: list[NDArray[np.float64]]) -> bool:
    if not points_in_polygon(f.footprint(), room).all():
        return False
    mine = _clearance(f)
    return not any(_overlap(mine, other) for other in others)


def _moved_object(o: ObjectSpec, old: Furniture, new: Furniture) -> ObjectSpec:
    """``o`` at the same relative place on ``new``'s support as it had on ``old``'s."""
    before, after = old.supports()[o.level], new.supports()[o.level]
    at = [o.at[k] * after.half[k] / before.half[k] if before.half[k] > 0 else 0.0 for k in range(2)]
    return msgspec.structs.replace(o, at=[float(at[0]), float(at[1])])


def vary_layout(world: World, rng: np.random.Generator) -> World:
    """``world`` with its furniture resized, slid along its walls and (tables, chairs) rearranged."""
    rooms = {r.id: r.polygon for r in world.room_specs}
    keep_out = _keep_out(world)
    placed = list(world.furniture)  # each piece is replaced in turn, so it is checked against the others' new places
    areas = [_clearance(f) for f in placed]
    for k, f in enumerate(world.furniture):
        room = rooms[str(world.room_of(f.position))]  # a validated world's furniture stands in a room
        others = areas[:k] + areas[k + 1 :] + keep_out
        for _ in range(TRIES):
            candidate = _candidate(f, room, rng)
            if _fits(candidate, room, others):
                placed[k], areas[k] = candidate, _clearance(candidate)
                break
    by_id = {f.id: (f, g) for f, g in zip(world.furniture, placed, strict=True)}
    objects = [o if o.on is None else _moved_object(o, *by_id[o.on]) for o in world.objects]
    return msgspec.structs.replace(world, furniture=placed, objects=objects)
