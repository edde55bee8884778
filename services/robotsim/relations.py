"""Ground-truth relations between visible segments, computed from the scene's geometry (map frame, metres).

Predicates come from shared.vocabulary.PREDICATES:

- ``on``: an object whose base rests on a furniture support, on the top of another object, or on the floor;
- ``inside``: an object whose base lies within an open container (bowl, cup, mug, box) below its rim;
- ``next to``: two objects on the same surface, or two pieces of furniture, with footprints closer than a gap,
  the nearest such neighbour of either (both directions);
- ``in front of``: a thing that hides part of another thing from the camera and is nearer to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.robotsim.scene import FLOOR_ID, Scene, Segment
from shared.vocabulary import FURNITURE_CLASSES, OBJECT_CLASSES

CONTAINERS = ("bowl", "cup", "mug", "box")
FLAT_TOPS = ("plate", "book", "box", "phone", "remote")
REST_TOL_M = 0.025
OBJECT_GAP_M = 0.12
FURNITURE_GAP_M = 0.3
NEXT_TO_NEIGHBOURS = 1
FRONT_MIN_DEPTH_M = 0.1
FRONT_MAX_DISTANCE_M = 1.5


@dataclass(frozen=True)
class Triple:
    subject: int  # segment id
    predicate: str
    object: int


def _gap_xy(a: Segment, b: Segment) -> float:
    """Distance between two map-frame axis-aligned footprints (0 when they overlap)."""
    dx = max(a.aabb_min[0] - b.aabb_max[0], b.aabb_min[0] - a.aabb_max[0], 0.0)
    dy = max(a.aabb_min[1] - b.aabb_max[1], b.aabb_min[1] - a.aabb_max[1], 0.0)
    return float(np.hypot(dx, dy))


def _centre(s: Segment) -> NDArray[np.float64]:
    centre: NDArray[np.float64] = (np.asarray(s.aabb_min) + np.asarray(s.aabb_max)) / 2
    return centre


def _rests_on(a: Segment, b: Segment) -> str | None:
    """'on' or 'inside' if object a stands on or in b (furniture or object), else None."""
    c = _centre(a)
    if b.label in FURNITURE_CLASSES:
        for sup in b.supports:
            if abs(a.base_z - sup.centre[2]) < REST_TOL_M and bool(sup.contains(c[:2])):
                return "on"
        return None
    inside_xy = b.aabb_min[0] <= c[0] <= b.aabb_max[0] and b.aabb_min[1] <= c[1] <= b.aabb_max[1]
    if not inside_xy:
        return None
    if b.label in CONTAINERS and b.base_z - 0.005 <= a.base_z < b.aabb_max[2] - 0.01:
        return "inside"
    if b.label in FLAT_TOPS and abs(a.base_z - b.aabb_max[2]) < REST_TOL_M:
        return "on"
    return None


def relations(scene: Scene, instance: NDArray[np.uint16], depth_m: NDArray[np.float32], min_area: int) -> list[Triple]:
    """Relations among the segments with at least ``min_area`` pixels in ``instance``.

    ``depth_m`` is the exact depth of the same render (camera z, metres), used for ``in front of``.
    """
    ids, areas = np.unique(instance, return_counts=True)
    visible = {int(i): int(n) for i, n in zip(ids, areas, strict=True) if i != 0 and n >= min_area}
    segs = {i: scene.segments[i] for i in visible if scene.segments[i].label is not None}
    objects = [s for s in segs.values() if s.label in OBJECT_CLASSES]
    furniture = [s for s in segs.values() if s.label in FURNITURE_CLASSES]
    out: list[Triple] = []
    related: set[frozenset[int]] = set()

    def add(a: int, p: str, b: int) -> None:
        out.append(Triple(a, p, b))
        related.add(frozenset((a, b)))

    for a in objects:
        placed = False
        for b in [*objects, *furniture]:  # containers and flat tops before the furniture under them
            if b.id == a.id:
                continue
            pred = _rests_on(a, b)
            if pred is not None:
                add(a.id, pred, b.id)
                placed = True
                break
        if not placed and a.base_z < REST_TOL_M and FLOOR_ID in segs:
            add(a.id, "on", FLOOR_ID)
    for group, gap in ((objects, OBJECT_GAP_M), (furniture, FURNITURE_GAP_M)):
        # a pair is "next to" when one is the other's nearest close neighbour on the same level
        near: dict[int, list[tuple[float, int]]] = {s.id: [] for s in group}
        for i, a in enumerate(group):
            for b in group[i + 1 :]:
                if frozenset((a.id, b.id)) in related:
                    continue
                same_level = group is furniture or abs(a.base_z - b.base_z) < REST_TOL_M
                d = _gap_xy(a, b)
                if same_level and d < gap:
                    near[a.id].append((d, b.id))
                    near[b.id].append((d, a.id))
        keep: set[frozenset[int]] = set()
        for a_id, cands in near.items():
            keep.update(frozenset((a_id, b_id)) for _, b_id in sorted(cands)[:NEXT_TO_NEIGHBOURS])
        for pair in sorted(keep, key=sorted):
            a_id, b_id = sorted(pair)
            add(a_id, "next to", b_id)
            add(b_id, "next to", a_id)
    things = [*objects, *furniture]
    if len(things) < 2:
        return out
    # a hides b: b's bounding box in the image overlaps a's mask and a is nearer there
    boxes: dict[int, tuple[int, int, int, int]] = {}
    median_z: dict[int, float] = {}
    for s in things:
        ys, xs = np.nonzero(instance == s.id)
        boxes[s.id] = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
        median_z[s.id] = float(np.nanmedian(depth_m[ys, xs]))
    for a in things:
        for b in things:
            if a.id == b.id or frozenset((a.id, b.id)) in related:
                continue
            if median_z[b.id] - median_z[a.id] < FRONT_MIN_DEPTH_M:
                continue
            if np.linalg.norm(_centre(a) - _centre(b)) > FRONT_MAX_DISTANCE_M:
                continue
            ax0, ay0, ax1, ay1 = boxes[a.id]
            bx0, by0, bx1, by1 = boxes[b.id]
            x0, y0, x1, y1 = max(ax0, bx0), max(ay0, by0), min(ax1, bx1), min(ay1, by1)
            if x1 <= x0 or y1 <= y0:
                continue
            # a's pixels inside b's box that border b's pixels: a really covers part of b
            window = instance[y0:y1, x0:x1]
            a_mask = window == a.id
            b_mask = window == b.id
            if not a_mask.any() or not b_mask.any():
                continue
            grown = b_mask.copy()
            grown[1:, :] |= b_mask[:-1, :]
            grown[:-1, :] |= b_mask[1:, :]
            grown[:, 1:] |= b_mask[:, :-1]
            grown[:, :-1] |= b_mask[:, 1:]
            if (grown & a_mask).sum() >= 3:
                add(a.id, "in front of", b.id)
    return out
