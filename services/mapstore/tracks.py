"""The track table every pipeline step reads and writes: tracks by key, their filters and per-slot arrays."""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.mapstore.association import TrackPoints
from services.mapstore.settings import CoreSettings
from services.mapstore.tracking import ParticleBank
from shared.messages import Entity, MapObject
from shared.vocabulary import THING_CLASSES

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

TENTATIVE = "tentative"  # a track's state before it is confirmed; then an ObjectState


class PerSlot:
    """Per-slot arrays of what a frame's vectorised steps read and write of every track (grown with the
    particle bank); a :class:`Track` reads and writes its row through :class:`SlotField` attributes."""

    def __init__(self, capacity: int, points_per_track: int) -> None:
        n = capacity
        self.points = np.zeros((n, points_per_track, 3))  # map-frame surface points, the first points_n real
        self.points_n = np.zeros(n, dtype=np.int64)
        self.extent = np.zeros((n, 3))
        self.code = np.zeros(n, dtype=np.int64)  # the label's code (TrackTable.code)
        self.published = np.zeros((n, 7))  # the published record's position, std and confidence
        self.published_seen = np.zeros(n, dtype=np.int64)  # and its last_seen_ns
        self.logodds = np.zeros(n)
        self.last_seen_ns = np.zeros(n, dtype=np.int64)
        self.hits = np.zeros(n, dtype=np.int64)
        self.tentative_misses = np.zeros(n, dtype=np.int64)
        self.miss_streak = np.zeros(n, dtype=np.int64)
        self.empty_streak = np.zeros(n, dtype=np.int64)
        self.seen_apparent = np.zeros(n)  # inf: never seen at a known size

    def grow(self, capacity: int) -> None:
        for name, old in list(vars(self).items()):
            if old.shape[0] < capacity:
                setattr(
                    self, name, np.concatenate([old, np.zeros((capacity - old.shape[0], *old.shape[1:]), old.dtype)])
                )


class SlotField:
    """A :class:`Track` attribute kept in its row of the same-named :class:`PerSlot` array, read back as
    ``kind`` (a plain Python number)."""

    def __init__(self, kind: type[int] | type[float]) -> None:
        self.kind = kind

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, t: Track | None, owner: type | None = None) -> Any:
        if t is None:  # looked up on the class
            return self
        return self.kind(getattr(t.per_slot, self.name)[t.slot])

    def __set__(self, t: Track, value: float) -> None:
        getattr(t.per_slot, self.name)[t.slot] = value


@dataclass(eq=False)
class Track:
    """One tracked thing; ``id`` is None until the track is confirmed. Its numbers that every frame updates
    (existence log-odds, hits, misses, extent, last sighting, the published record's numbers) live in its
    row of ``per_slot``: :class:`TrackTable` opens it and sets ``logodds``, ``last_seen_ns`` and ``extent``."""

    key: int
    label: str
    slot: int
    state: str  # TENTATIVE or an ObjectState
    first_seen_ns: int
    per_slot: PerSlot = field(repr=False)
    id: str | None = None
    miss_at_ns: int = -1  # sensor stamp of the last miss counted against existence (-1: none yet)
    miss_cam: F64 | None = None  # camera position (map frame) at that miss
    colours: dict[str, float] = field(default_factory=dict)  # colour -> decayed evidence; change via add_colour(s)
    agreed: bool = False  # the last measurement agreed with the filter (a tentative track confirms only then)
    held_from: list[float] | None = None
    held_from_room: str | None = None
    _published: MapObject | None = field(init=False, default=None)
    colour: str | None = field(init=False, default=None)  # the colour with the most evidence (ties: alphabetical)

    logodds = SlotField(float)
    last_seen_ns = SlotField(int)
    hits = SlotField(int)
    tentative_misses = SlotField(int)
    miss_streak = SlotField(int)  # consecutive frames expected visible but not detected
    empty_streak = SlotField(int)  # consecutive such frames that saw its place empty (not stored: it is brief)

    def __post_init__(self) -> None:
        self.colour = best_colour(self.colours)
        self.hits, self.tentative_misses, self.miss_streak, self.empty_streak, self.seen_apparent = 1, 0, 0, 0, None

    @property
    def seen_apparent(self) -> float | None:
        """The smallest apparent size (extent / image width) it was detected at (None: not yet)."""
        v = float(self.per_slot.seen_apparent[self.slot])
        return None if v == math.inf else v

    @seen_apparent.setter
    def seen_apparent(self, value: float | None) -> None:
        self.per_slot.seen_apparent[self.slot] = math.inf if value is None else value

    @property
    def extent(self) -> F64:
        """The box size (m), x/y/z; a view into the per-slot array (copy it to keep it)."""
        out: F64 = self.per_slot.extent[self.slot]
        return out

    @extent.setter
    def extent(self, value: F64 | Sequence[float]) -> None:
        self.per_slot.extent[self.slot] = value

    @property
    def published(self) -> MapObject | None:
        """The record of it last announced (None: never announced)."""
        return self._published

    @published.setter
    def published(self, obj: MapObject | None) -> None:
        self._published = obj
        if obj is not None:
            self.per_slot.published[self.slot] = (*obj.position, *obj.std, obj.confidence)
            self.per_slot.published_seen[self.slot] = obj.last_seen_ns

    def add_colour(self, colour: str, decay: float) -> None:
        """One sighting of ``colour``; the earlier evidence decays by ``decay``."""
        for c in self.colours:
            self.colours[c] *= decay
        self.colours[colour] = self.colours.get(colour, 0.0) + 1.0
        self.colour = colour if len(self.colours) == 1 else best_colour(self.colours)

    def saw(self, apparent: float | None) -> None:
        """A detection of it at ``apparent`` size (largest extent / image width; None: no sighting)."""
        if apparent is not None and (self.seen_apparent is None or apparent < self.seen_apparent):
            self.seen_apparent = apparent

    def add_colours(self, colours: dict[str, float]) -> None:
        """Another track's colour evidence (the same object seen as a second track)."""
        for c, v in colours.items():
            self.colours[c] = self.colours.get(c, 0.0) + v
        self.colour = best_colour(self.colours)


class TrackTable:
    """Every live track by key, with the particle bank that holds their filters and the per-slot arrays.

    ``held_key`` is the track in the gripper (None: nothing held); dropping it clears it.
    """

    def __init__(self, settings: CoreSettings, rng: np.random.Generator) -> None:
        self.settings = settings
        self.bank = ParticleBank(settings, rng)
        self.per_slot = PerSlot(self.bank.capacity, settings.points_per_track)
        self.tracks: dict[int, Track] = {}
        self.next_key = 1
        self.held_key: int | None = None
        # labels as small ints, cheaper to compare in the per-slot arrays; a label the vocabulary lacks
        # gets the next code when its first track opens
        self._codes = {label: k for k, label in enumerate(THING_CLASSES)}

    def __len__(self) -> int:
        return len(self.tracks)

    def live(self) -> list[Track]:
        """The tracks in key order of creation."""
        return list(self.tracks.values())

    def get(self, key: int | None) -> Track | None:
        return None if key is None else self.tracks.get(key)

    def held(self) -> Track | None:
        return self.get(self.held_key)

    def code(self, label: str) -> int:
        """The label's small-int code (stable for the life of the table)."""
        return self._codes.setdefault(label, len(self._codes))

    def codes(self, labels: Iterable[str]) -> I64:
        return np.fromiter((self.code(label) for label in labels), dtype=np.int64)

    @staticmethod
    def slots(tracks: Sequence[Track]) -> I64:
        return np.fromiter((t.slot for t in tracks), dtype=np.int64, count=len(tracks))

    def mean(self, t: Track) -> F64:
        """Its filtered position (m, map frame); a view into the bank."""
        out: F64 = self.bank.mean[t.slot]
        return out

    # -- opening and closing

    def open(self, e: Entity, depth_m: float, now: int) -> Track:
        """A tentative track at entity ``e``'s centroid, seen at camera depth ``depth_m``."""
        slot = self.bank.add_measured(np.asarray(e.centroid, dtype=np.float64), depth_m)
        self._ensure_capacity()
        self.store_points([slot], [e])
        t = self._track(key=self.next_key, label=e.label, slot=slot, state=TENTATIVE, first_seen_ns=now)
        t.logodds, t.last_seen_ns, t.extent = self.settings.logodds_init, now, e.extent
        colour = e.attributes.get("colour")
        if colour:
            t.add_colour(colour, 1.0)
        self.next_key += 1
        self.tracks[t.key] = t
        return t

    def restore(self, key: int, label: str, mean: F64, std: F64, points: F64, **fields: Any) -> Track:
        """A track as it was stored: its filter re-drawn from ``mean`` and ``std``, ``points`` (K, 3) map frame."""
        slot = self.bank.add(mean, std)
        self._ensure_capacity()
        self.per_slot.points[slot, : points.shape[0]] = points
        self.per_slot.points_n[slot] = points.shape[0]
        t = self.tracks[key] = self._track(key=key, label=label, slot=slot, **fields)
        return t

    def _track(self, **fields: Any) -> Track:
        t = Track(per_slot=self.per_slot, **fields)
        self.per_slot.code[t.slot] = self.code(t.label)
        return t

    def drop(self, t: Track) -> None:
        """Forget a track silently (tentative, merged or removed)."""
        self.tracks.pop(t.key, None)
        self.bank.free(t.slot)
        self.per_slot.points_n[t.slot] = 0
        if self.held_key == t.key:
            self.held_key = None

    def _ensure_capacity(self) -> None:
        self.per_slot.grow(self.bank.capacity)

    # -- surface points

    def store_points(self, slots: Sequence[int], ents: Sequence[Entity]) -> None:
        """Keep up to ``points_per_track`` of each entity's map-frame surface points (or its centroid) in its
        slot (one decode of all their points, a slice each)."""
        k = self.settings.points_per_track
        bufs = [e.points for e in ents]
        every = np.frombuffer(b"".join(bufs), dtype="<f4").reshape(-1, 3)
        at = 0
        for slot, e, buf in zip(slots, ents, bufs, strict=True):
            n = len(buf) // 12
            pts = every[at : at + n]
            at += n
            if n == 0:
                self.per_slot.points[slot, 0] = e.centroid
                n = 1
            elif n > k:
                self.per_slot.points[slot] = pts[_spread(n, k)]
                n = k
            else:
                self.per_slot.points[slot, :n] = pts
            self.per_slot.points_n[slot] = n

    def points_of(self, slots: I64) -> TrackPoints:
        """The stored points of ``slots``, gathered flat by index (a boolean mask of the padded rows is 4x slower)."""
        n = self.per_slot.points_n[slots]
        owner = np.repeat(np.arange(slots.size), n)
        index = np.repeat(slots * self.per_slot.points.shape[1] - (np.cumsum(n) - n), n) + np.arange(owner.size)
        return TrackPoints(self.per_slot.points.reshape(-1, 3).take(index, axis=0), owner, slots.size)

    def points(self, t: Track) -> F64:
        """Its stored surface points (K, 3), map frame; a view."""
        out: F64 = self.per_slot.points[t.slot, : self.per_slot.points_n[t.slot]]
        return out

    def move(self, t: Track, to: F64) -> None:
        """Shift its filter and surface points rigidly so that its mean is at ``to``."""
        delta = np.asarray(to, dtype=np.float64) - self.bank.mean[t.slot]
        self.bank.translate(t.slot, delta)
        self.per_slot.points[t.slot, : self.per_slot.points_n[t.slot]] += delta

    def take_filter(self, into: Track, source: Track) -> None:
        """``into`` takes ``source``'s filter (re-drawn at its mean and std), surface points and extent."""
        mean, std = self.bank.mean[source.slot].copy(), self.bank.std[source.slot].copy()
        self.bank.reset(into.slot, mean, std)
        n = int(self.per_slot.points_n[source.slot])
        self.per_slot.points[into.slot, :n] = self.per_slot.points[source.slot, :n]
        self.per_slot.points_n[into.slot] = n
        into.extent = source.extent.copy()


@functools.lru_cache(maxsize=1024)
def _spread(n: int, k: int) -> NDArray[np.int64]:
    """``k`` indices spread evenly over ``range(n)``, first and last included."""
    return np.linspace(0, n - 1, k).astype(np.int64)


def best_colour(colours: dict[str, float]) -> str | None:
    """The colour with the most evidence (ties: alphabetical), or None."""
    if not colours:
        return None
    best = max(colours.values())
    return min(c for c, v in colours.items() if v == best)


def same_colour(a: str | None, b: str | None) -> bool:
    """Re-identification needs attribute agreement: two colours with evidence must be the same; an object
    whose colour was never seen agrees with any."""
    return a is None or b is None or a == b
