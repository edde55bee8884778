"""The semantic graph's rooms and relations: room lookup and paths, predicate evidence, geometric predicates (pure)."""

from __future__ import annotations

import heapq
import logging
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shared.messages import Room

F64 = NDArray[np.float64]
RelKey = tuple[str, str, str]  # (subject id, predicate, object id)

IN_ROOM = "in"  # predicate of the object → room edge (a map predicate, not a model one)
log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------ rooms


class RoomGraph:
    """Rooms from the world/map file: polygons (map-frame x, y) and door edges (``Room.connected``)."""

    def __init__(self, rooms: Sequence[Room]) -> None:
        ids = [r.id for r in rooms]
        if len(set(ids)) != len(ids):
            raise ValueError(f"room ids are not unique: {ids}")
        self.rooms: list[Room] = sorted(rooms, key=lambda r: r.id)
        self._by_id = {r.id: r for r in self.rooms}
        self._centroid = {r.id: np.asarray(r.polygon, dtype=np.float64).mean(axis=0) for r in self.rooms}
        self._edges_xy = [_polygon_edges(r.polygon) for r in self.rooms]
        self._edge_rows = [[tuple(map(float, e)) for e in edges] for edges in self._edges_xy]  # one point: no numpy
        self._edges: dict[str, set[str]] = {r.id: set() for r in self.rooms}
        for r in self.rooms:
            for other in r.connected:
                if other not in self._by_id:
                    log.warning("room %s connects to unknown room %s; edge ignored", r.id, other)
                    continue
                self._edges[r.id].add(other)
                self._edges[other].add(r.id)

    def neighbours(self, room_id: str) -> list[str]:
        return sorted(self._edges[room_id])

    def rooms_of(self, xy: F64) -> list[str | None]:
        """Exactly one room per (N, 2) map-frame point: the first polygon (by id) holding it, else the nearest.

        None only when there are no rooms.
        """
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if not self.rooms:
            return [None] * pts.shape[0]
        inside = np.stack([_inside(pts, edges) for edges in self._edges_xy], axis=1)
        best = np.argmax(inside, axis=1)
        outside = np.flatnonzero(~inside.any(axis=1))
        if outside.size:
            dist = np.stack([_distance_to_polygon(pts[outside], r.polygon) for r in self.rooms], axis=1)
            best[outside] = np.argmin(dist, axis=1)
        return [self.rooms[int(i)].id for i in best]

    def room_of(self, xy: Sequence[float] | F64) -> str | None:
        """:meth:`rooms_of` for one point (once per published object): plain Python, 2.7 µs against 85 µs."""
        x, y = float(xy[0]), float(xy[1])
        for room, rows in zip(self.rooms, self._edge_rows, strict=True):
            if _inside_one(x, y, rows):
                return room.id
        return self.rooms_of(np.asarray([x, y], dtype=np.float64))[0]  # outside every room: the nearest

    def shortest_room_path(self, a: str, b: str) -> list[str]:
        """Room ids from ``a`` to ``b`` through doors (Dijkstra over room-centroid distances); [] if unreachable."""
        for r in (a, b):
            if r not in self._by_id:
                raise KeyError(f"unknown room {r!r} (known: {sorted(self._by_id)})")
        best: dict[str, float] = {a: 0.0}
        prev: dict[str, str] = {}
        heap: list[tuple[float, str]] = [(0.0, a)]
        while heap:
            d, r = heapq.heappop(heap)
            if r == b:
                break
            if d > best[r]:
                continue
            for n in sorted(self._edges[r]):
                nd = d + float(np.linalg.norm(self._centroid[r] - self._centroid[n]))
                if nd < best.get(n, np.inf):
                    best[n], prev[n] = nd, r
                    heapq.heappush(heap, (nd, n))
        if b not in best:
            return []
        path = [b]
        while path[-1] != a:
            path.append(prev[path[-1]])
        return path[::-1]


def _polygon_edges(polygon: Sequence[Sequence[float]]) -> F64:
    """(E, 4) edges x0, y0, x1, y1 of a closed polygon."""
    a = np.asarray(polygon, dtype=np.float64)
    return np.concatenate([a, np.roll(a, -1, axis=0)], axis=1)


def _inside_one(x: float, y: float, rows: list[tuple[float, ...]]) -> bool:
    """:func:`_inside` for one point."""
    inside = False
    for x0, y0, x1, y1 in rows:
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def _inside(pts: F64, edges: F64) -> NDArray[np.bool_]:
    """Even-odd test of (N, 2) points against precomputed edges (same rule as shared.geometry.points_in_polygon)."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    x0, y0, x1, y1 = edges[:, 0], edges[:, 1], edges[:, 2], edges[:, 3]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    out: NDArray[np.bool_] = (np.count_nonzero(crosses & (x < x_at), axis=1) % 2) == 1
    return out


def _distance_to_polygon(pts: F64, polygon: Sequence[Sequence[float]]) -> F64:
    """Distance (m) from (N, 2) points to the polygon's boundary segments."""
    poly = np.asarray(polygon, dtype=np.float64)
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    ap = pts[:, None, :] - a[None, :, :]
    t = np.clip(np.sum(ap * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    out: F64 = np.linalg.norm(pts[:, None, :] - closest, axis=2).min(axis=1)
    return out


# ---------------------------------------------------------------------------- model relations


@dataclass(frozen=True)
class EvidenceParams:
    alpha: float  # EMA step per frame where both ends are seen
    add: float  # hysteresis thresholds on the evidence
    remove: float


class RelationEvidence:
    """Model predicates between object ids, as an evidence EMA with hysteresis.

    In a frame where both ends of a pair are observed, every known predicate of that pair moves toward its
    reported score (0 when not reported). A relation becomes active at ``add`` and stays until it falls
    below ``remove``, so a predicate reported every other frame does not toggle.
    """

    def __init__(self, params: EvidenceParams) -> None:
        self.params = params
        self.evidence: dict[RelKey, float] = {}
        self.active: set[RelKey] = set()

    def observe(self, seen_pairs: set[tuple[str, str]], reported: Mapping[RelKey, float]) -> None:
        """One frame: ``seen_pairs`` (subject, object) had both ends observed; ``reported`` the model's scores."""
        self._observe(lambda s, o: (s, o) in seen_pairs, reported)

    def observe_ids(self, seen_ids: set[str], reported: Mapping[RelKey, float]) -> None:
        """:meth:`observe` where every ordered pair of distinct ``seen_ids`` was seen (no pair set built)."""
        self._observe(lambda s, o: s != o and s in seen_ids and o in seen_ids, reported)

    def _observe(self, seen: Callable[[str, str], bool], reported: Mapping[RelKey, float]) -> None:
        a = self.params.alpha
        for key in self.evidence.keys() | reported.keys():
            s, _, o = key
            if key not in reported and not seen(s, o):
                continue
            e = self.evidence.get(key, 0.0)
            e = (1.0 - a) * e + a * reported.get(key, 0.0)
            if key in self.active:
                if e < self.params.remove:
                    self.active.discard(key)
            elif e >= self.params.add:
                self.active.add(key)
            if e < 0.01 and key not in self.active:
                self.evidence.pop(key, None)
            else:
                self.evidence[key] = e

    def pairs(self) -> set[tuple[str, str]]:
        """Unordered-pair view of everything the model has said something about (suppresses geometry)."""
        out: set[tuple[str, str]] = set()
        for s, _, o in self.evidence:
            out.add((min(s, o), max(s, o)))
        return out

    def forget(self, object_id: str) -> None:
        for key in [k for k in self.evidence if object_id in (k[0], k[2])]:
            self.evidence.pop(key, None)
            self.active.discard(key)

    def rename(self, old: str, new: str) -> None:
        """Move evidence of ``old`` onto ``new`` (a merged track)."""
        for key in [k for k in self.evidence if old in (k[0], k[2])]:
            e = self.evidence.pop(key)
            nk = (new if key[0] == old else key[0], key[1], new if key[2] == old else key[2])
            self.evidence[nk] = max(e, self.evidence.get(nk, 0.0))
            if key in self.active:
                self.active.discard(key)
                self.active.add(nk)


# ------------------------------------------------------------------------ geometric relations


@dataclass(frozen=True)
class GeometryParams:
    on_tolerance_m: float
    next_to_m: float


def geometric_relations(
    ids: Sequence[str], positions: F64, extents: F64, rooms: Sequence[str | None], params: GeometryParams
) -> set[RelKey]:
    """``on`` / ``inside`` / ``next to`` among objects from map-frame centres (T, 3) and AABB sizes (T, 3).

    - s on o: s's bottom within ``on_tolerance_m`` of o's top, s's centre over o's footprint, s smaller.
    - s inside o: s's centre inside o's box (shrunk by the tolerance), s smaller in volume, not on.
    - s next to o: same room, boxes overlapping in height, footprints within ``next_to_m``, neither
      on/inside the other; one edge per unordered pair, subject the smaller id.
    """
    n = len(ids)
    out: set[RelKey] = set()
    if n < 2:
        return out
    p, e = positions, np.maximum(extents, 1e-3)
    half = 0.5 * e
    d = p[:, None, :] - p[None, :, :]  # s - o
    over = (np.abs(d[..., 0]) <= half[None, :, 0]) & (np.abs(d[..., 1]) <= half[None, :, 1])
    area = e[:, 0] * e[:, 1]
    vol = area * e[:, 2]
    bottom = p[:, 2] - half[:, 2]
    top = p[:, 2] + half[:, 2]
    tol = params.on_tolerance_m
    on = over & (np.abs(bottom[:, None] - top[None, :]) <= tol) & (area[:, None] < area[None, :])
    shrunk = np.maximum(half - tol, 0.0)
    inside = np.all(np.abs(d) <= shrunk[None, :, :], axis=2) & (vol[:, None] < vol[None, :]) & ~on
    gap = np.maximum(np.abs(d[..., :2]) - (half[:, None, :2] + half[None, :, :2]), 0.0)
    z_overlap = np.abs(d[..., 2]) <= half[:, None, 2] + half[None, :, 2]
    room = np.asarray([r or "" for r in rooms], dtype=object)
    same_room = room[:, None] == room[None, :]
    linked = on | inside | on.T | inside.T
    idarr = np.asarray(ids, dtype=object)
    smaller = idarr[:, None] < idarr[None, :]
    near = same_room & z_overlap & (gap.max(axis=2) <= params.next_to_m) & ~linked & smaller
    np.fill_diagonal(on, False)
    np.fill_diagonal(inside, False)
    np.fill_diagonal(near, False)
    for pred, mat in (("on", on), ("inside", inside), ("next to", near)):
        for s, o in zip(*np.nonzero(mat), strict=True):
            out.add((ids[int(s)], pred, ids[int(o)]))
    return out


def without_pairs(keys: Iterable[RelKey], pairs: set[tuple[str, str]]) -> set[RelKey]:
    """Drop relations over unordered pairs the model has evidence about."""
    return {k for k in keys if (min(k[0], k[2]), max(k[0], k[2])) not in pairs}
