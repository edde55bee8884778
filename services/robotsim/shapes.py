"""What each object and furniture class looks like: parts made of boxes, cylinders and spheres (metres).

Every part is given in the owner's frame: origin at the centre of its base on the surface it stands
on, x and y along its local axes, z up. ``role`` says which colour a part takes: ``body`` the
owner's colour (its ``colour`` attribute), the others fixed materials, so a blue bottle has a
blue body and a white cap and is still named blue.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from shared.world import BACK_DEPTH_M, LOWEST_BOARD_M, PANEL_M, SEAT_HEIGHT_M, Furniture


class Kind(IntEnum):
    BOX = 0
    CYLINDER = 1  # vertical axis
    SPHERE = 2
    QUAD = 3  # vertical rectangle (walls), seen from both sides


# Linear RGB albedo (0..1) of each colour name; perception's colour bins are tuned to these hues.
COLOUR_RGB: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.08, 0.08),
    "orange": (0.95, 0.48, 0.05),
    "yellow": (0.95, 0.85, 0.10),
    "green": (0.15, 0.62, 0.18),
    "blue": (0.08, 0.28, 0.85),
    "purple": (0.48, 0.14, 0.68),
    "pink": (0.96, 0.52, 0.72),
    "brown": (0.48, 0.29, 0.14),
    "black": (0.05, 0.05, 0.05),
    "white": (0.92, 0.92, 0.90),
    "grey": (0.50, 0.50, 0.50),
}

# Fixed materials for the parts of an object that do not carry its colour.
MATERIAL_RGB: dict[str, tuple[float, float, float]] = {
    "cap": (0.90, 0.90, 0.88),
    "dark": (0.08, 0.08, 0.09),
    "pot": (0.62, 0.33, 0.20),
    "leg": (0.20, 0.20, 0.22),
    "pillow": (0.95, 0.95, 0.93),
    "screen": (0.04, 0.05, 0.07),
    "skin": (0.80, 0.62, 0.50),
    "trousers": (0.15, 0.17, 0.25),
}


@dataclass(frozen=True)
class Part:
    """One primitive of an owner: kind, centre offset (x, y, z) and half sizes (x, y, z), metres.

    A cylinder's half sizes are (radius, radius, half height); a sphere's (r, r, r).
    ``hollow`` darkens a cylinder's top cap so cups and bowls read as open.
    """

    kind: Kind
    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    role: str = "body"
    hollow: bool = False


def _box(x: float, y: float, z0: float, sx: float, sy: float, sz: float, role: str = "body") -> Part:
    """A box with its base at height z0 and full sizes sx, sy, sz."""
    return Part(Kind.BOX, (x, y, z0 + sz / 2), (sx / 2, sy / 2, sz / 2), role)


def _cyl(r: float, z0: float, h: float, role: str = "body", hollow: bool = False, x: float = 0.0) -> Part:
    return Part(Kind.CYLINDER, (x, 0.0, z0 + h / 2), (r, r, h / 2), role, hollow)


# Small objects: parts and a grasp-relevant size; sizes are typical household ones.
OBJECT_PARTS: dict[str, tuple[Part, ...]] = {
    "bottle": (_cyl(0.034, 0.0, 0.19), _cyl(0.016, 0.19, 0.05), _cyl(0.018, 0.24, 0.02, "cap")),
    "cup": (_cyl(0.038, 0.0, 0.095, hollow=True),),
    "mug": (_cyl(0.042, 0.0, 0.10, hollow=True), _box(0.055, 0.0, 0.025, 0.025, 0.012, 0.055)),
    "bowl": (_cyl(0.075, 0.0, 0.06, hollow=True),),
    "plate": (_cyl(0.11, 0.0, 0.018),),
    "apple": (Part(Kind.SPHERE, (0.0, 0.0, 0.038), (0.038, 0.038, 0.038)),),
    "banana": (_box(0.0, 0.0, 0.0, 0.19, 0.04, 0.035), _box(0.1, 0.0, 0.005, 0.015, 0.015, 0.02, "dark")),
    "book": (  # covers and spine in the book's colour, pale pages showing on three sides
        _box(0.0, 0.0, 0.0, 0.16, 0.23, 0.004),
        _box(0.0, 0.0, 0.031, 0.16, 0.23, 0.004),
        _box(-0.078, 0.0, 0.004, 0.004, 0.23, 0.027),
        _box(0.0, 0.0, 0.004, 0.15, 0.222, 0.027, "cap"),
    ),
    "phone": (_box(0.0, 0.0, 0.0, 0.075, 0.155, 0.009), _box(0.0, 0.0, 0.009, 0.065, 0.14, 0.0015, "screen")),
    "remote": (_box(0.0, 0.0, 0.0, 0.05, 0.19, 0.022),),
    "box": (_box(0.0, 0.0, 0.0, 0.22, 0.16, 0.13),),
    "plant": (
        _cyl(0.065, 0.0, 0.12, "pot"),
        Part(Kind.SPHERE, (0.0, 0.0, 0.2), (0.1, 0.1, 0.1)),
    ),
}


# The user: a standing person, void in the panoptic output (no vocabulary class); body = shirt colour.
PERSON_RADIUS_M = 0.25
PERSON_PARTS: tuple[Part, ...] = (
    Part(Kind.BOX, (0.0, 0.0, 0.43), (0.12, 0.17, 0.43), "trousers"),
    Part(Kind.CYLINDER, (0.0, 0.0, 1.15), (0.19, 0.19, 0.3)),
    Part(Kind.SPHERE, (0.0, 0.0, 1.58), (0.11, 0.11, 0.11), "skin"),
)


def object_parts(label: str) -> tuple[Part, ...]:
    return OBJECT_PARTS[label]


def object_extent(label: str) -> tuple[float, float, float]:
    """Axis-aligned size (x, y, z) of an object class in its own frame, metres."""
    parts = OBJECT_PARTS[label]
    lo = [min(p.centre[i] - p.half[i] for p in parts) for i in range(3)]
    hi = [max(p.centre[i] + p.half[i] for p in parts) for i in range(3)]
    return (hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])


def object_centre_height(label: str) -> float:
    """Height of the object's bounding-box centre above its base, metres."""
    parts = OBJECT_PARTS[label]
    lo = min(p.centre[2] - p.half[2] for p in parts)
    hi = max(p.centre[2] + p.half[2] for p in parts)
    return (lo + hi) / 2


def furniture_parts(f: Furniture) -> tuple[Part, ...]:
    """Parts of a piece of furniture in its own frame (origin at the footprint centre on the floor)."""
    sx, sy, sz = f.size
    leg = 0.05
    if f.label in ("table", "desk"):
        top = 0.04
        if f.label == "desk":
            sides = tuple(_box(s * (sx / 2 - 0.015), 0.0, 0.0, 0.03, sy - 0.04, sz - top) for s in (-1.0, 1.0))
        else:
            sides = tuple(
                _box(s * (sx / 2 - leg), t * (sy / 2 - leg), 0.0, leg, leg, sz - top, "leg")
                for s in (-1.0, 1.0)
                for t in (-1.0, 1.0)
            )
        return (_box(0.0, 0.0, sz - top, sx, sy, top), *sides)
    if f.label in ("counter", "cabinet"):
        plinth = 0.08
        return (
            _box(0.0, 0.0, plinth, sx, sy, sz - plinth),
            _box(0.0, 0.0, 0.0, sx - 0.06, sy - 0.06, plinth, "leg"),
        )
    if f.label == "shelf":
        supports = f.supports()
        parts = [_box(s * (sx / 2 - PANEL_M / 2), 0.0, 0.0, PANEL_M, sy, sz) for s in (-1.0, 1.0)]
        parts.append(_box(0.0, sy / 2 - 0.01, 0.0, sx, 0.02, sz))
        for h in sorted({round(s.centre[2], 6) for s in supports} | {LOWEST_BOARD_M}):
            parts.append(_box(0.0, 0.0, h - PANEL_M, sx - 2 * PANEL_M, sy - 0.02, PANEL_M))
        return tuple(parts)
    seat = min(sz, SEAT_HEIGHT_M[f.label])
    back = BACK_DEPTH_M[f.label]
    if f.label == "sofa":
        return (
            _box(0.0, -back / 2, 0.0, sx, sy - back, seat),
            _box(0.0, sy / 2 - back / 2, 0.0, sx, back, sz),
        )
    if f.label == "bed":
        return (
            _box(0.0, -back / 2, 0.0, sx, sy - back, seat),
            _box(0.0, sy / 2 - back / 2, 0.0, sx, back, sz, "leg"),
            _box(0.0, sy / 2 - back - 0.22, seat, sx * 0.7, 0.35, 0.1, "pillow"),
        )
    # chair: seat, four legs, back rest on local +y
    slab = 0.05
    legs = tuple(
        _box(s * (sx / 2 - 0.03), t * (sy / 2 - 0.03), 0.0, 0.035, 0.035, seat - slab, "leg")
        for s in (-1.0, 1.0)
        for t in (-1.0, 1.0)
    )
    return (_box(0.0, 0.0, seat - slab, sx, sy, slab), _box(0.0, sy / 2 - back / 2, seat, sx, back, sz - seat), *legs)
