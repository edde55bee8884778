"""The pipeline's last step: revision-ordered MapEvents, and the object records published from tracks."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from services.mapstore.dynamics import probability
from services.mapstore.graph import RelKey, RoomGraph
from services.mapstore.settings import CoreSettings
from services.mapstore.tracks import TENTATIVE, Track, TrackTable
from shared.messages import EventKind, MapEvent, MapObject, MapRelation, ObjectState


class EventLog:
    """The revision counter and what its events leave stale.

    ``needs_snapshot``: an event since the last export that the journal cannot redo from events alone (an
    object added, moved, removed, changing state or colour, any relation event); cleared by whoever stored
    the export. ``relations_stale``: the relation set must be recomputed (an object event, or a change of the
    model's evidence, since its last refresh); ``geometry_stale``: an object moved, changed size or state, so
    the geometric relations must be too.
    """

    def __init__(self) -> None:
        self.revision = 0
        self.needs_snapshot = False
        self.relations_stale = False
        self.geometry_stale = False

    def emit(
        self,
        kind: EventKind,
        payload: MapObject | MapRelation,
        now: int,
        from_position: list[float] | None = None,
        from_room: str | None = None,
        replayable: bool = False,
    ) -> list[MapEvent]:
        """One event at the next revision; ``replayable``: an update the journal can redo from its payload."""
        self.revision += 1
        if not replayable:
            self.needs_snapshot = True
        if isinstance(payload, MapObject):
            self.relations_stale = True
            if kind != "object_updated":
                self.geometry_stale = True
        return [
            MapEvent(
                revision=self.revision,
                kind=kind,
                payload=payload,
                stamp_ns=now,
                from_position=from_position,
                from_room=from_room,
            )
        ]


class Publisher:
    """Turns tracks into published :class:`MapObject` records, emitting an event when one changed enough."""

    def __init__(self, settings: CoreSettings, table: TrackTable, rooms: RoomGraph, log: EventLog) -> None:
        self.settings = settings
        self.table = table
        self.rooms = rooms
        self.log = log

    def object_of(self, t: Track) -> MapObject:
        """``t``'s record as it stands now (``t`` is confirmed)."""
        assert t.id is not None
        mean = self.table.bank.mean[t.slot]
        std = self.table.bank.std[t.slot]
        colour = t.colour
        state: ObjectState = "present" if t.state == TENTATIVE else t.state  # type: ignore[assignment]
        return MapObject(
            id=t.id,
            label=t.label,
            room=self.rooms.room_of(mean[:2]),
            position=[round(float(v), 4) for v in mean],
            std=[round(float(v), 4) for v in std],
            extent=[round(float(v), 4) for v in t.extent],
            confidence=round(float(probability(t.logodds)), 3),
            state=state,
            first_seen_ns=t.first_seen_ns,
            last_seen_ns=t.last_seen_ns,
            observations=t.hits,
            attributes={"colour": colour} if colour else {},
        )

    def publish(
        self,
        t: Track,
        now: int,
        kind: EventKind | None = None,
        from_position: list[float] | None = None,
        from_room: str | None = None,
        changed: bool = False,
    ) -> list[MapEvent]:
        """Emit an object event when ``t``'s public record changed enough (always when ``kind`` is given);
        ``changed``: :meth:`changed_many` already found that it did."""
        s = self.settings
        pub = t.published
        if kind is None and not changed and pub is not None and t.state == pub.state and not self._changed(t, pub):
            return []
        obj = self.object_of(t)
        if kind is None:
            if pub is None:
                kind = "object_added"
            else:
                moved = math.dist(obj.position, pub.position)
                ratio = [max(a, 1e-4) / max(b, 1e-4) for a, b in zip(obj.std, pub.std, strict=True)]
                if moved >= s.move_event_min_m and t.state != "held":
                    kind, from_position, from_room = "object_moved", list(pub.position), pub.room
                elif (
                    moved >= s.publish_min_move_m
                    or obj.state != pub.state
                    or obj.room != pub.room
                    or obj.attributes != pub.attributes
                    or any(r > s.publish_std_ratio or r < 1.0 / s.publish_std_ratio for r in ratio)
                    or abs(obj.confidence - pub.confidence) >= s.publish_confidence_step
                    or obj.last_seen_ns - pub.last_seen_ns >= s.publish_max_age_s * 1e9
                ):
                    kind = "object_updated"
                else:
                    return []
        if (
            pub is not None
            and kind == "object_updated"
            and (
                obj.state != pub.state
                or obj.room != pub.room
                or max(abs(a - b) for a, b in zip(obj.position + obj.extent, pub.position + pub.extent, strict=True))
                >= 0.01
            )
        ):
            self.log.geometry_stale = True
        # an update keeping state and attributes is redone exactly from its payload (MapCore.replay_updates)
        replayable = (
            kind == "object_updated" and pub is not None and (obj.state, obj.attributes) == (pub.state, pub.attributes)
        )
        t.published = obj
        return self.log.emit(kind, obj, now, from_position, from_room, replayable)

    def removed(self, t: Track, now: int) -> list[MapEvent]:
        """``object_removed`` of ``t``'s record ([] if it was never published)."""
        return [] if t.published is None else self.log.emit("object_removed", t.published, now)

    def publish_changed(self, tracks: Sequence[Track], now: int) -> list[MapEvent]:
        """:meth:`publish` of those confirmed ``tracks`` whose record changed enough, tested all at once."""
        events: list[MapEvent] = []
        for k in np.flatnonzero(self.changed_many(tracks)).tolist():
            events += self.publish(tracks[k], now, changed=True)
        return events

    def changed_many(self, tracks: Sequence[Track]) -> NDArray[np.bool_]:
        """Vectorised :meth:`_changed` over tracks (True also where never published or the state differs)."""
        s = self.settings
        if not tracks:
            return np.zeros(0, dtype=bool)
        fresh = np.fromiter(
            (
                (p := t.published) is None or p.state != t.state or t.colour != p.attributes.get("colour")
                for t in tracks
            ),
            dtype=bool,
            count=len(tracks),
        )  # where never published, the per-slot numbers below are a former track's or zeros: fresh decides
        ps, bank = self.table.per_slot, self.table.bank
        slots = TrackTable.slots(tracks)
        published = ps.published[slots]
        pos, std, conf = published[:, :3], published[:, 3:6], published[:, 6]
        seen = ps.published_seen[slots]
        moved = np.sqrt(np.sum((bank.mean[slots] - pos) ** 2, axis=1)) >= s.publish_min_move_m
        ratio = np.maximum(bank.std[slots], 1e-4) / np.maximum(std, 1e-4)
        spread = np.any((ratio > s.publish_std_ratio) | (ratio < 1.0 / s.publish_std_ratio), axis=1)
        lo = ps.logodds[slots]
        confident = np.abs(probability(lo) - conf) >= s.publish_confidence_step
        last = ps.last_seen_ns[slots]
        stale = (last - seen) >= s.publish_max_age_s * 1e9
        out: NDArray[np.bool_] = fresh | moved | spread | confident | stale
        return out

    def _changed(self, t: Track, pub: MapObject) -> bool:
        """Cheap test (no MapObject built) of whether ``t`` differs enough from its published record."""
        s = self.settings
        mean, std = self.table.bank.mean[t.slot], self.table.bank.std[t.slot]
        if float(np.linalg.norm(mean - np.asarray(pub.position))) >= s.publish_min_move_m:
            return True
        ratio = np.maximum(std, 1e-4) / np.maximum(np.asarray(pub.std), 1e-4)
        if bool(np.any((ratio > s.publish_std_ratio) | (ratio < 1.0 / s.publish_std_ratio))):
            return True
        if abs(float(probability(t.logodds)) - pub.confidence) >= s.publish_confidence_step:
            return True
        if t.last_seen_ns - pub.last_seen_ns >= s.publish_max_age_s * 1e9:
            return True
        return t.colour != pub.attributes.get("colour")


def replay(events: Sequence[MapEvent]) -> tuple[dict[str, MapObject], dict[RelKey, MapRelation]]:
    """Objects and relations after applying ``events`` in order (what a subscriber to map events holds)."""
    objects: dict[str, MapObject] = {}
    relations: dict[RelKey, MapRelation] = {}
    for ev in sorted(events, key=lambda e: e.revision):
        p = ev.payload
        if isinstance(p, MapObject):
            if ev.kind == "object_removed":
                objects.pop(p.id, None)
            else:
                objects[p.id] = p
        else:
            key = (p.subject, p.predicate, p.object)
            if ev.kind == "relation_removed":
                relations.pop(key, None)
            else:
                relations[key] = p
    return objects, relations
