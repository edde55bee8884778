"""Pipeline step 5b: one id per thing (a second track of an object is absorbed, duplicates merge, moves keep it)."""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray

from services.mapstore.events import EventLog, Publisher
from services.mapstore.graph import RelationEvidence
from services.mapstore.overlap import Boxes, coincide
from services.mapstore.tracks import Track, TrackTable, same_colour
from shared.messages import MapEvent

log = logging.getLogger(__name__)


class Identity:
    """Decides when two tracks are one object, and merges them keeping the older identity."""

    def __init__(self, table: TrackTable, publisher: Publisher, evidence: RelationEvidence, log: EventLog) -> None:
        self.settings = table.settings
        self.table = table
        self.publisher = publisher
        self.evidence = evidence
        self.log = log

    def boxes(self, tracks: list[Track]) -> Boxes:
        slots = TrackTable.slots(tracks)
        ps = self.table.per_slot
        return Boxes(centre=self.table.bank.mean[slots], extent=ps.extent[slots], code=ps.code[slots], slot=slots)

    def _coincide(self, rows: list[Track], cols: list[Track], same_label: bool = False) -> NDArray[np.bool_]:
        s = self.settings
        b = self.boxes(cols)
        a = b if rows is cols else self.boxes(rows)
        return coincide(a, b, s.duplicate_overlap, s.misread_iou, same_label=same_label, square=rows is cols)

    def coinciding(self, t: Track, same_label_only: bool = False) -> Track | None:
        """A confirmed object that ``t`` is part of or coincides with (:func:`coincide`); the same label
        first, then the one seen most."""
        others = [o for o in self.table.tracks.values() if o.id is not None and o.key != t.key and o.state != "held"]
        if not others:
            return None
        ok = self._coincide([t], others, same_label=same_label_only)[0]
        fits = [o for o, k in zip(others, ok, strict=True) if k]
        return max(fits, key=lambda o: (o.label == t.label, o.hits)) if fits else None

    def merge_duplicates(self, keys: list[int], now: int) -> list[MapEvent]:
        """:meth:`merge_duplicate` for the confirmed tracks of ``keys``, in key order. One pairwise test of
        every confirmed object against the others finds the few that coincide with another; a merge only
        removes tracks, so a track without a match in it has none afterwards either."""
        confirmed = [o for o in self.table.tracks.values() if o.id is not None and o.state != "held"]
        if len(confirmed) < 2:
            return []
        mine = set(keys)
        maybe = np.flatnonzero(self._coincide(confirmed, confirmed, same_label=True).any(axis=1)).tolist()
        events: list[MapEvent] = []
        for t in sorted((confirmed[k] for k in maybe if confirmed[k].key in mine), key=lambda t: t.key):
            if self.table.tracks.get(t.key) is t:
                events += self.merge_duplicate(t, now)
        return events

    def merge_duplicate(self, t: Track, now: int) -> list[MapEvent]:
        """Two confirmed objects of ``t``'s label whose boxes came to coincide (their filters converged on
        the same thing) are one: the one first seen keeps its id, the other is removed."""
        other = self.coinciding(t, same_label_only=True)
        if other is None:
            return []
        keep, gone = (other, t) if other.first_seen_ns <= t.first_seen_ns else (t, other)
        events = self.publisher.removed(gone, now)
        if gone.id is not None and keep.id is not None:
            self.evidence.rename(gone.id, keep.id)
        keep.hits += gone.hits
        keep.saw(gone.seen_apparent)
        keep.last_seen_ns = max(keep.last_seen_ns, gone.last_seen_ns)
        log.info("%s and %s are one %s: keeping %s", keep.id, gone.id, keep.label, keep.id)
        self.table.drop(gone)
        if keep.state == "missing":
            keep.state = "present"
            keep.logodds = max(keep.logodds, self.settings.logodds_init)
            events += self.publisher.publish(keep, now)
        self.log.relations_stale = True
        return events

    def absorb(self, known: Track, t: Track, now: int) -> list[MapEvent]:
        """``t`` is ``known`` seen again as a second track (a split mask, a missed association) or under
        another class (a mug read as a bottle): ``known`` keeps its id and gets the sighting, ``t`` goes."""
        known.hits += t.hits if known.label == t.label else 0
        known.last_seen_ns = max(known.last_seen_ns, t.last_seen_ns)
        if known.label == t.label:
            known.saw(t.seen_apparent)
        self.table.drop(t)
        log.debug("a new %s coincides with %s: the same object", t.label, known.id)
        if known.label == t.label and known.state == "missing":
            known.state = "present"
            known.miss_streak = 0
            known.logodds = max(known.logodds, self.settings.logodds_init)
            return self.publisher.publish(known, now)
        return []

    def take_over(self, old: Track, new: Track, now: int) -> list[MapEvent]:
        """``old`` (missing, same label) moved to where ``new`` is: ``old`` keeps its id and takes ``new``'s filter."""
        events: list[MapEvent] = []
        self.left_its_place(old)
        if new.id is not None and new.published is not None:
            events += self.publisher.removed(new, now)
            self.evidence.rename(new.id, old.id or new.id)
        pub = old.published
        self.table.take_filter(old, new)
        old.state = "present"
        old.miss_streak = 0
        old.logodds = max(new.logodds, self.settings.logodds_init)
        old.last_seen_ns = max(old.last_seen_ns, new.last_seen_ns)
        old.hits += new.hits
        old.saw(new.seen_apparent)
        old.add_colours(new.colours)
        self.table.drop(new)
        log.info("%s moved (seen again as a new %s)", old.id, old.label)
        events += self.publisher.publish(
            old,
            now,
            kind="object_moved",
            from_position=None if pub is None else list(pub.position),
            from_room=None if pub is None else pub.room,
        )
        return events

    def merge_moved(self, old: Track, now: int) -> list[MapEvent]:
        """``old`` is being missed where it should be seen: a same-label object of an agreeing colour first seen
        after ``old`` was last seen (within the window) is ``old``, moved. ``old`` keeps its id; the newer one is
        removed."""
        s = self.settings
        if old.label in s.static_labels:
            return []
        window_ns = s.moved_window_s * 1e9
        here = self.table.mean(old)
        colour = old.colour
        cands = [
            t
            for t in self.table.tracks.values()
            if t.id is not None
            and t.key != old.key
            and t.label == old.label
            and t.state == "present"
            and t.first_seen_ns >= old.last_seen_ns
            and now - t.first_seen_ns <= min(window_ns, s.move_recent_s * 1e9)
            and same_colour(t.colour, colour)
        ]
        if not cands:
            return []
        new = min(cands, key=lambda t: float(np.linalg.norm(self.table.mean(t) - here)))
        return self.take_over(old, new, now)

    def left_its_place(self, t: Track) -> None:
        """``t`` was picked up, or found again elsewhere: what the model said of it held at its old place,
        and the other end of a relation may never be seen with it again to wear that evidence down. (A
        short move the filter follows in view keeps it: the frames that see both ends weigh it.)"""
        if t.id is not None:
            self.evidence.forget(t.id)
