"""Pipeline step: the model's relations as evidence, and the published relation set (model ∪ geometry ∪ rooms)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from services.mapstore.events import EventLog
from services.mapstore.graph import (
    IN_ROOM,
    EvidenceParams,
    GeometryParams,
    RelationEvidence,
    RelKey,
    geometric_relations,
    without_pairs,
)
from services.mapstore.settings import CoreSettings
from services.mapstore.tracks import Track, TrackTable
from shared.messages import MapEvent, MapObject, MapRelation, Relation


class Relations:
    """The relation evidence of the model's predicates and the relation set published from it."""

    def __init__(self, settings: CoreSettings, log: EventLog) -> None:
        self.settings = settings
        self.log = log
        self.evidence = RelationEvidence(
            EvidenceParams(alpha=settings.relation_alpha, add=settings.relation_add, remove=settings.relation_remove)
        )
        self.published: dict[RelKey, MapRelation] = {}
        self._sorted: list[MapRelation] | None = None  # the published values by key; None: stale
        self._geom = GeometryParams(on_tolerance_m=settings.on_tolerance_m, next_to_m=settings.next_to_m)
        self._geometry: set[RelKey] = set()
        self._geometry_generation = 0  # bumped whenever the geometric relation set changes
        self._inputs: tuple[object, ...] = ()  # what the relation set was last computed from

    def sorted(self) -> list[MapRelation]:
        """The published relations in key order (sorted once per change of the set)."""
        if self._sorted is None:
            self._sorted = [self.published[k] for k in sorted(self.published)]
        return self._sorted

    def restore(self, evidence: Mapping[RelKey, float], active: set[RelKey], published: list[MapRelation]) -> None:
        """The state :meth:`sorted` and the evidence had when stored."""
        self.evidence.evidence = dict(evidence)
        self.evidence.active = set(active)
        self.published = {(r.subject, r.predicate, r.object): r for r in published}
        self._sorted = None
        self.log.geometry_stale = True

    def observe(self, relations: Sequence[Relation], entity_track: Mapping[int, Track], table: TrackTable) -> None:
        """One frame's relations between its entities (``entity_track``: entity index -> its track) as evidence
        for the confirmed objects seen in it."""
        s = self.settings
        reported: dict[RelKey, float] = {}
        for r in relations:
            if r.score < s.relation_min_score:
                continue
            a, b = entity_track.get(r.subject), entity_track.get(r.object)
            if a is None or b is None or a.id is None or b.id is None or a.id == b.id:
                continue
            if a.key not in table.tracks or b.key not in table.tracks:
                continue  # merged into another object this frame
            if a.state == "held" or b.state == "held":
                continue  # in the gripper it stands on nothing (geometry leaves it out too)
            key = (a.id, r.predicate, b.id)
            reported[key] = max(reported.get(key, 0.0), r.score)
        seen_ids = {t.id for t in entity_track.values() if t.id is not None and t.key in table.tracks}
        active_before = set(self.evidence.active)
        self.evidence.observe_ids(seen_ids, reported)
        if self.evidence.active != active_before:
            self.log.relations_stale = True

    def refresh(self, objs: Sequence[MapObject], now: int) -> list[MapEvent]:
        """Recompute the relation set from the published objects ``objs``; emit the difference.

        The set is a function of the geometric relations, the model evidence's keys and active set, and the
        published objects' ids and rooms: when none of those changed since the last refresh, neither did it.
        """
        if not self.log.relations_stale:
            return []
        self.log.relations_stale = False
        s = self.settings
        if self.log.geometry_stale:
            self.log.geometry_stale = False
            placed = [o for o in objs if o.state != "held"]
            geometry = (
                geometric_relations(
                    [o.id for o in placed],
                    np.asarray([o.position for o in placed], dtype=np.float64),
                    np.asarray([o.extent for o in placed], dtype=np.float64),
                    [o.room for o in placed],
                    self._geom,
                )
                if len(placed) >= 2
                else set()
            )
            if geometry != self._geometry:
                self._geometry = geometry
                self._geometry_generation += 1
        inputs = (
            self._geometry_generation,
            frozenset(self.evidence.evidence),
            frozenset(self.evidence.active),
            tuple(sorted((o.id, o.room or "") for o in objs)),
        )
        if inputs == self._inputs:
            return []
        self._inputs = inputs
        ids = {o.id for o in objs}
        want: dict[RelKey, float] = {}
        for key in self.evidence.active:
            if key[0] in ids and key[2] in ids:
                want[key] = round(self.evidence.evidence.get(key, s.relation_add), 3)
        if self._geometry:
            for key in without_pairs(self._geometry, self.evidence.pairs()):
                if key[0] in ids and key[2] in ids:
                    want.setdefault(key, s.geometric_confidence)
        for o in objs:
            if o.room is not None:
                want[(o.id, IN_ROOM, o.room)] = 1.0
        events: list[MapEvent] = []
        self._sorted = None
        for key in sorted(self.published.keys() - want.keys()):
            events += self.log.emit("relation_removed", self.published.pop(key), now)
        for key in sorted(want.keys() - self.published.keys()):
            rel = MapRelation(subject=key[0], predicate=key[1], object=key[2], confidence=want[key])
            self.published[key] = rel
            events += self.log.emit("relation_added", rel, now)
        return events
