"""Pipeline step 5c: a track's life: created tentative, confirmed (new, moved here, or back), missing, removed."""

from __future__ import annotations

import logging
import math
from collections.abc import Collection, Mapping

import msgspec
import numpy as np

from services.mapstore.events import Publisher
from services.mapstore.graph import RelationEvidence
from services.mapstore.identity import Identity
from services.mapstore.projection import Observations
from services.mapstore.tracks import TENTATIVE, Track, TrackTable, same_colour
from shared.messages import MapEvent, MapObject

log = logging.getLogger(__name__)


class Grave(msgspec.Struct, frozen=True):
    """A removed object's last record, kept for ``moved_window_s``: seen again, it keeps its id."""

    obj: MapObject
    removed_ns: int


class Lifecycle:
    """Creates, confirms, marks missing and removes tracks; gives confirmed ones their ids."""

    def __init__(self, table: TrackTable, publisher: Publisher, evidence: RelationEvidence, identity: Identity) -> None:
        self.settings = table.settings
        self.table = table
        self.publisher = publisher
        self.evidence = evidence
        self.identity = identity
        self.graveyard: list[Grave] = []
        self.id_counters: dict[str, int] = {}

    def create(self, obs: Observations, matched: Collection[int], now: int) -> dict[int, Track]:
        """Tentative tracks for the entities not ``matched`` (indices into ``obs``), except that the held
        object seen in the gripper stays the held track; returns each such entity's track by entity index."""
        s = self.settings
        held = self.table.held()
        out: dict[int, Track] = {}
        for di, e in enumerate(obs.entities):
            if di in matched:
                continue
            if (
                held is not None
                and e.label == held.label
                and np.linalg.norm(np.asarray(e.centroid) - self.table.mean(held)) <= s.held_absorb_radius_m
            ):
                out[e.index] = held
                held.last_seen_ns = now
                continue
            t = self.table.open(e, obs.depth_m[di], now)
            t.saw(obs.apparent[di])
            out[e.index] = t
        return out

    def advance(self, touched: set[int], matched: Collection[int], now: int) -> list[MapEvent]:
        """Drop or confirm the tentative tracks, then let the touched objects (keys) go missing (existence
        below ``missing_below``, or their place seen empty ``empty_frames_missing`` frames in a row), be
        removed, be recognised as moved, or come back (``matched``: keys of the tracks detected in this frame)."""
        s = self.settings
        ps = self.table.per_slot
        events: list[MapEvent] = []
        for t in list(self.table.tracks.values()):
            if t.state == TENTATIVE:
                if t.tentative_misses >= s.tentative_max_misses or now - t.first_seen_ns > s.tentative_timeout_s * 1e9:
                    self.table.drop(t)
                elif t.hits >= s.confirm_observations and t.agreed:
                    events += self.confirm(t, now)
                    touched.add(t.key)
        # Until one of them changes, only the few that are unlikely, missed in a row or missing can; after a
        # change (which can touch other tracks) every one is looked at.
        order = sorted(touched)
        known = [self.table.tracks[tk] for tk in order if tk in self.table.tracks]
        k_slots = TrackTable.slots(known)
        worry = (
            (ps.logodds[k_slots] < _logit(max(s.remove_below, s.missing_below)) + 1e-6)
            | (ps.miss_streak[k_slots] >= s.move_min_misses)
            | (ps.empty_streak[k_slots] >= s.empty_frames_missing)
        )
        check = {t.key for t, w in zip(known, worry.tolist(), strict=True) if w or t.state == "missing"}
        changed_one = False
        for tk in order:
            if tk not in self.table.tracks or not (changed_one or tk in check):
                continue
            t = self.table.tracks[tk]
            if t.id is None or t.state == "held":
                continue
            p = 1.0 / (1.0 + math.exp(-t.logodds))
            if p < s.remove_below:
                events += self.remove(t, now)
                changed_one = True
            elif t.state == "present" and (p < s.missing_below or t.empty_streak >= s.empty_frames_missing):
                # its place seen empty frame after frame: missing now, and removed after a few more
                t.logodds = min(t.logodds, _logit(s.missing_below))
                t.state = "missing"
                events += self.publisher.publish(t, now)
                events += self.identity.merge_moved(t, now)
                changed_one = True
            elif (
                t.state == "present"
                and t.miss_streak >= s.move_min_misses
                and now - t.miss_at_ns <= s.move_recent_s * 1e9
                and t.key not in matched
            ):
                events += self.identity.merge_moved(t, now)
                changed_one = True
            elif t.state == "missing" and t.key in matched and p >= s.missing_below:
                t.state = "present"
                events += self.publisher.publish(t, now)
                changed_one = True
        return events

    def confirm(self, t: Track, now: int) -> list[MapEvent]:
        """A tentative track becomes an object, or is recognised as one that moved here.

        It is a moved object when a same-label object is ``missing``, or was expected visible and missed in
        the last ``move_min_misses`` frames, or was removed within the window, and their colours agree
        (:func:`same_colour`).
        """
        s = self.settings
        known = self.identity.coinciding(t)
        if known is not None and (known.label == t.label or known.hits >= t.hits):
            return self.identity.absorb(known, t, now)
        here = self.table.mean(t)
        movable = t.label not in s.static_labels  # a second shelf is another shelf, not the first one moved
        best = self._moved_from(t, now) if movable else None
        if best is not None:
            return self.identity.take_over(best, t, now)
        window_ns = s.moved_window_s * 1e9
        colour = t.colour
        graves = [
            g
            for g in self.graveyard
            if g.obj.label == t.label
            and now - g.removed_ns <= window_ns
            and movable
            and same_colour(g.obj.attributes.get("colour"), colour)
        ]
        if graves:
            g = min(graves, key=lambda g: float(np.linalg.norm(np.asarray(g.obj.position) - here)))
            self.graveyard.remove(g)
            t.id = g.obj.id
            t.first_seen_ns = min(t.first_seen_ns, g.obj.first_seen_ns)
            t.hits += g.obj.observations
            t.state = "present"
            t.published = g.obj
            gap = float(np.linalg.norm(np.asarray(g.obj.position) - here))
            log.info("%s reappeared %.2f m from where it was removed", t.id, gap)
            return self.publisher.publish(
                t, now, kind="object_moved", from_position=list(g.obj.position), from_room=g.obj.room
            )
        n = self.id_counters.get(t.label, 0) + 1
        self.id_counters[t.label] = n
        t.id = f"{t.label}-{n}"
        t.state = "present"
        return self.publisher.publish(t, now)

    def _moved_from(self, t: Track, now: int) -> Track | None:
        """The nearest same-label object of an agreeing colour that is missing, or was just looked for in vain."""
        s = self.settings
        here = self.table.mean(t)
        best: Track | None = None
        best_d = np.inf
        for o in self.table.tracks.values():
            if o.id is None or o.label != t.label or o.state == "held" or o.key == t.key:
                continue
            if not same_colour(o.colour, t.colour):
                continue
            if o.state != "missing" and (
                o.miss_streak < s.move_min_misses or now - o.miss_at_ns > s.move_recent_s * 1e9
            ):
                continue  # still present and not just looked for in vain: the new one is another object
            d = float(np.linalg.norm(self.table.mean(o) - here))
            if d < best_d:
                best, best_d = o, d
        return best

    def remove(self, t: Track, now: int) -> list[MapEvent]:
        """``t`` is gone: removed from the map, its record kept in the graveyard for the moved window."""
        events: list[MapEvent] = []
        if t.published is not None and t.id is not None:
            events += self.publisher.removed(t, now)
            self.graveyard.append(Grave(obj=t.published, removed_ns=now))
            window_ns = self.settings.moved_window_s * 1e9
            self.graveyard = [g for g in self.graveyard if now - g.removed_ns <= window_ns]
            self.evidence.forget(t.id)
        self.table.drop(t)
        return events

    def restore(self, graveyard: list[Grave], id_counters: Mapping[str, int]) -> None:
        self.graveyard = list(graveyard)
        self.id_counters = dict(id_counters)


def _logit(p: float) -> float:
    """log(p / (1 − p)), ±inf at 1 and 0."""
    return math.inf if p >= 1.0 else -math.inf if p <= 0.0 else math.log(p / (1.0 - p))
