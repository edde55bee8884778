"""MapCore: the semantic map that Detections and RobotState messages update, emitting revision-ordered MapEvents.

Pure (numpy + scipy, no transport). One call per message; each call returns the events it produced, each
event carrying the revision it produced. The snapshot always equals the state reached by applying every
event up to its revision (objects and relations are published records, refreshed only by events).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence

import msgspec
import numpy as np

from services.mapstore.events import EventLog, Publisher, replay
from services.mapstore.existence import update_existence, visibility_params
from services.mapstore.filter_update import update_matched
from services.mapstore.graph import RoomGraph
from services.mapstore.holding import Holding
from services.mapstore.identity import Identity
from services.mapstore.lifecycle import Lifecycle
from services.mapstore.matching import association_params, match
from services.mapstore.persistence import STATE_VERSION, CoreState, restore_tracks, track_states
from services.mapstore.projection import FrameView, observe
from services.mapstore.relations import Relations
from services.mapstore.settings import CoreSettings, FilterMode
from services.mapstore.tracks import Track, TrackTable
from services.mapstore.validate import LabelFilter
from shared.messages import Detections, MapEvent, MapObject, MapSnapshot, RobotState, Room

__all__ = ["CoreSettings", "FilterMode", "MapCore", "replay"]

_BY_ID = operator.attrgetter("id")


class MapCore:
    """Tracks, semantic graph and revision counter of one robot's map: the facade over the pipeline steps.

    ``rng`` drives the particle filters; ``clock_ns`` (default: the newest input stamp) stamps snapshots.
    """

    def __init__(
        self,
        rooms: list[Room],
        settings: CoreSettings,
        rng: np.random.Generator,
        clock_ns: Callable[[], int] | None = None,
    ) -> None:
        self.settings = settings
        self.rooms = RoomGraph(rooms)
        self._clock = clock_ns
        self._last_stamp_ns = 0
        self._table = TrackTable(settings, rng)
        self._log = EventLog()
        self._publisher = Publisher(settings, self._table, self.rooms, self._log)
        self._relations = Relations(settings, self._log)
        self._identity = Identity(self._table, self._publisher, self._relations.evidence, self._log)
        self._lifecycle = Lifecycle(self._table, self._publisher, self._relations.evidence, self._identity)
        self._holding = Holding(self._table, self._publisher, self._identity)
        self._labels = LabelFilter(settings.min_score, settings.label_map, settings.max_entities_per_frame)
        self._assoc = association_params(settings)
        self._vis = visibility_params(settings)

    @property
    def revision(self) -> int:
        """The revision of the latest event."""
        return self._log.revision

    @revision.setter
    def revision(self, value: int) -> None:
        self._log.revision = value

    @property
    def needs_snapshot(self) -> bool:
        """An event since the last export that :meth:`replay_updates` cannot redo from the journal alone: the
        journal must take a fresh :meth:`export_state` with it. Cleared by whoever stored the export."""
        return self._log.needs_snapshot

    @needs_snapshot.setter
    def needs_snapshot(self, value: bool) -> None:
        self._log.needs_snapshot = value

    @property
    def _tracks(self) -> dict[int, Track]:
        return self._table.tracks

    # ------------------------------------------------------------------------- public reads

    def snapshot(self) -> MapSnapshot:
        """The map at the current revision."""
        objects = sorted((p for t in self._tracks.values() if (p := t.published) is not None), key=_BY_ID)
        stamp = self._clock() if self._clock is not None else self._last_stamp_ns
        return MapSnapshot(
            revision=self.revision,
            stamp_ns=stamp,
            rooms=self.rooms.rooms,
            objects=objects,
            relations=self._relations.sorted(),
        )

    def shortest_room_path(self, a: str, b: str) -> list[str]:
        """Room ids from ``a`` to ``b`` through doors; [] if unreachable."""
        return self.rooms.shortest_room_path(a, b)

    def track_count(self) -> int:
        """Live tracks, tentative ones included."""
        return len(self._table)

    @property
    def labels(self) -> LabelFilter:
        """What the map made of the detector's labels: counts of those outside the vocabulary and dropped."""
        return self._labels

    # ------------------------------------------------------------------------- updates

    def apply_detections(self, det: Detections) -> list[MapEvent]:
        """Fold one processed frame into the map; returns the events it produced, revision-ordered.

        The pipeline: validate -> project into the frame's view -> associate -> update the matched filters
        -> lifecycle (create, existence, confirm / missing / remove, one id per thing) -> events of the
        changed objects -> relations.
        """
        s = self.settings
        table = self._table
        now = det.stamp_ns
        self._last_stamp_ns = max(self._last_stamp_ns, now)
        view = FrameView.of(det)
        obs = observe(view, self._labels.usable(det), s.min_range_m, s.max_range_m)
        tracks = table.live()
        near = view.near(table.bank.mean[TrackTable.slots(tracks)], s.max_range_m)
        matches = match(view, obs, tracks, near, table, self._assoc)
        update_matched(table, matches, obs, now)
        matched_keys = {t.key: di for t, di in matches}
        entity_track = {obs.entities[di].index: t for t, di in matches}
        entity_track.update(self._lifecycle.create(obs, {di for _, di in matches}, now))
        live = [
            t
            for k, t in enumerate(tracks)
            if t.state != "held" and t.key in table.tracks and (near[k] or t.key in matched_keys)
        ]
        hit = np.fromiter((t.key in matched_keys for t in live), dtype=bool, count=len(live))
        update_existence(table, live, hit, view, self._vis, now)
        touched = {t.key for t in live} | {t.key for t in entity_track.values()}
        events = self._lifecycle.advance(touched, matched_keys, now)
        events += self._identity.merge_duplicates(sorted(touched), now)
        confirmed = [table.tracks[k] for k in sorted(touched) if k in table.tracks and table.tracks[k].id]
        events += self._publisher.publish_changed(confirmed, now)
        self._relations.observe(det.relations, entity_track, table)
        return events + self._refresh_relations(now)

    def apply_state(self, state: RobotState) -> list[MapEvent]:
        """Follow the gripper: a newly held label becomes ``held``; a released one is placed at the gripper."""
        self._last_stamp_ns = max(self._last_stamp_ns, state.stamp_ns)
        events = self._holding.apply(state)
        return events + self._refresh_relations(state.stamp_ns)

    def remove_object(self, object_id: str) -> list[MapEvent]:
        """Delete an object by id (admin); [] when no such object."""
        for t in list(self._tracks.values()):
            if t.id == object_id:
                now = self._clock() if self._clock is not None else self._last_stamp_ns
                events = self._lifecycle.remove(t, now)
                return events + self._refresh_relations(now)
        return []

    def _refresh_relations(self, now: int) -> list[MapEvent]:
        objs = [t.published for t in self._tracks.values() if t.published is not None and t.id is not None]
        return self._relations.refresh(objs, now)

    # ------------------------------------------------------------------------- persistence

    def export_state(self) -> bytes:
        """msgpack of everything needed to resume: tracks (mean, std, evidence), relations, revision."""
        evidence = self._relations.evidence
        state = CoreState(
            version=STATE_VERSION,
            revision=self.revision,
            next_key=self._table.next_key,
            id_counters=dict(self._lifecycle.id_counters),
            holding=self._holding.label,
            held_key=self._table.held_key,
            last_stamp_ns=self._last_stamp_ns,
            tracks=track_states(self._table),
            evidence=[(k[0], k[1], k[2], v) for k, v in sorted(evidence.evidence.items())],
            active=sorted(evidence.active),
            relations=list(self._relations.sorted()),
            graveyard=list(self._lifecycle.graveyard),
        )
        return msgspec.msgpack.encode(state)

    @classmethod
    def import_state(
        cls,
        data: bytes,
        rooms: list[Room],
        settings: CoreSettings,
        rng: np.random.Generator,
        clock_ns: Callable[[], int] | None = None,
    ) -> MapCore:
        """Rebuild a core from :meth:`export_state`; particles are re-drawn from each track's mean and std."""
        state = msgspec.msgpack.decode(data, type=CoreState)
        if state.version != STATE_VERSION:
            raise ValueError(f"map state version {state.version}, this core reads {STATE_VERSION}")
        core = cls(rooms, settings, rng, clock_ns)
        core.revision = state.revision
        core._table.next_key = state.next_key
        core._lifecycle.restore(state.graveyard, state.id_counters)
        core._holding.label = state.holding
        core._table.held_key = state.held_key
        core._last_stamp_ns = state.last_stamp_ns
        restore_tracks(core._table, state.tracks)
        core._relations.restore(
            {(s, p, o): v for s, p, o, v in state.evidence}, {(s, p, o) for s, p, o in state.active}, state.relations
        )
        return core

    def replay_updates(self, events: Sequence[MapEvent]) -> None:
        """Re-apply journalled events after :meth:`import_state`: the restore of a state older than the journal.

        Only what :attr:`needs_snapshot` lets the journal hold without a fresh state: ``object_updated`` events
        keeping the object's state and attributes. Each payload becomes its track's published record and sets
        the track's filter (re-drawn at its position and std), surface points (shifted along), extent,
        existence and timestamps, so the snapshot equals the one at the last event's revision. Raises
        ValueError on a gap in revisions or an event it cannot redo.
        """
        by_id = {t.id: t for t in self._tracks.values() if t.id is not None}
        for ev in sorted(events, key=lambda e: e.revision):
            obj = ev.payload
            if ev.revision != self.revision + 1:
                raise ValueError(f"journal gap: event {ev.revision} after revision {self.revision}")
            t = by_id.get(obj.id) if isinstance(obj, MapObject) and ev.kind == "object_updated" else None
            pub = None if t is None else t.published
            if t is None or pub is None or not isinstance(obj, MapObject) or _kept(obj) != _kept(pub):
                raise ValueError(f"event {ev.revision} ({ev.kind}) cannot be re-applied to the stored state")
            position = np.asarray(obj.position, dtype=np.float64)
            self._table.move(t, position)
            self._table.bank.reset(t.slot, position, np.asarray(obj.std, dtype=np.float64))
            t.extent = np.asarray(obj.extent, dtype=np.float64)
            p = min(max(obj.confidence, 1e-3), 1.0 - 1e-3)
            t.logodds = min(math.log(p / (1.0 - p)), self.settings.logodds_max)
            t.last_seen_ns = obj.last_seen_ns
            t.hits = obj.observations
            t.published = obj
            self.revision = ev.revision
            self._last_stamp_ns = max(self._last_stamp_ns, ev.stamp_ns)
        self._log.geometry_stale = True


def _kept(obj: MapObject) -> tuple[str, dict[str, str]]:
    """What an ``object_updated`` the journal can redo keeps of its object: its state and attributes."""
    return obj.state, obj.attributes
