"""The map store's engine: Zenoh inputs -> MapCore -> journal -> MapEvents, and cached snapshots.

One worker thread applies Detections and RobotState in arrival order under a lock. Detections are
the latest evidence of what the camera sees: at most ``detections_queued`` wait (the oldest gives way to
a newer one, counted as dropped ``overwritten``), so a publisher faster than mapping costs neither memory
nor latency; RobotState waits without a bound (it is small, and a pick or release must not be lost). A
Detections the core refuses (ValueError) is counted as dropped ``rejected``. Each batch of
events is committed to the journal before it is published on Zenoh or handed to HTTP/SSE clients, so
an acknowledged revision always survives a crash. The core's full state goes with a batch only when
the batch holds an event the journal cannot redo (MapCore.needs_snapshot), or every
``snapshot_every_revisions`` revisions / ``snapshot_interval_s`` seconds; a restore loads it and
re-applies the journalled events after it. Readers never take the mapping lock: after each batch the
worker swaps in the new immutable snapshot, and its JSON is encoded once per revision, on first read.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import msgspec
import numpy as np

from services.mapstore.core import MapCore
from services.mapstore.settings import CoreSettings
from services.mapstore.store import JournalReader, MapStore
from shared.bus import Bus
from shared.messages import Detections, MapEvent, MapSnapshot, RobotState, Room
from shared.topics import DETECTIONS, MAP_EVENTS, MAP_QUERY, STATE

log = logging.getLogger("timesight.mapstore")

EventListener = Callable[[list[MapEvent]], None]
Input = Detections | RobotState


class Inbox:
    """The worker's queue, fed from Zenoh's threads: inputs in arrival order, at most ``max_detections``
    Detections among them (a new one then pushes out the oldest); RobotState is never dropped."""

    def __init__(self, max_detections: int) -> None:
        self._detections: deque[tuple[int, Detections]] = deque()
        self._states: deque[tuple[int, RobotState]] = deque()
        self._max_detections = max_detections
        self._arrival = itertools.count()
        self._cond = threading.Condition()
        self._closed = False

    def put_detections(self, det: Detections) -> bool:
        """Queue ``det`` and return at once; True when it pushed out an older Detections."""
        with self._cond:
            overwritten = len(self._detections) >= self._max_detections
            if overwritten:
                self._detections.popleft()
            self._detections.append((next(self._arrival), det))
            self._cond.notify()
            return overwritten

    def put_state(self, state: RobotState) -> None:
        """Queue ``state`` and return at once."""
        with self._cond:
            self._states.append((next(self._arrival), state))
            self._cond.notify()

    def get(self) -> Input | None:
        """The oldest input (blocks); None once closed."""
        with self._cond:
            while not self._detections and not self._states and not self._closed:
                self._cond.wait()
            if self._detections and (not self._states or self._detections[0][0] < self._states[0][0]):
                return self._detections.popleft()[1]
            if self._states:
                return self._states.popleft()[1]
            return None

    def pending(self) -> int:
        """Inputs waiting (Detections and RobotState)."""
        with self._cond:
            return len(self._detections) + len(self._states)

    def close(self) -> None:
        """Let the worker finish: :meth:`get` hands out what is queued, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class MappingCounts(msgspec.Struct, frozen=True):
    """What the mapping worker holds and what its core left out or renamed, for /metrics."""

    queued: int = 0  # inputs waiting for the worker
    outside_vocabulary: int = 0  # entities mapped under a label the shared vocabulary lacks
    labels_dropped: int = 0  # entities whose label the deployment's label map drops
    over_frame_cap: int = 0  # entities beyond max_entities_per_frame in their frame, not mapped


@dataclass(frozen=True)
class CachedSnapshot:
    snapshot: MapSnapshot
    json: bytes


class MapSource(Protocol):
    """What the HTTP API reads and asks of the map: :class:`MapRunner` in this process, or
    :class:`services.mapstore.mapper.MapperProcess`, its handle on a MapRunner in a child process."""

    @property
    def store(self) -> JournalReader: ...
    @property
    def robot_state(self) -> RobotState | None: ...
    @property
    def frames_applied(self) -> int: ...
    @property
    def last_apply_ms(self) -> float: ...

    def cached(self) -> CachedSnapshot: ...
    def snapshot(self) -> MapSnapshot: ...
    def counts(self) -> MappingCounts: ...
    def path(self, a: str, b: str) -> list[str]: ...
    def add_listener(self, listener: EventListener) -> None: ...
    def remove_listener(self, listener: EventListener) -> None: ...
    def remove_object(self, object_id: str) -> list[MapEvent]: ...
    def reset(self, rooms: list[Room] | None = None) -> list[MapEvent]: ...


class MapRunner:
    """Owns the core and the journal of one robot's map; thread-safe.

    ``snapshot_every_revisions`` and ``snapshot_interval_s`` bound how many journalled events a restore
    re-applies on top of the stored state (both at most; a structural event stores the state at once).
    ``detections_queued`` Detections at most wait to be mapped.
    """

    def __init__(
        self,
        rooms: list[Room],
        core_settings: CoreSettings,
        store: MapStore,
        seed: int = 0,
        snapshot_every_revisions: int = 200,
        snapshot_interval_s: float = 5.0,
        detections_queued: int = 2,
    ) -> None:
        self.rooms = rooms
        self.core_settings = core_settings
        self.store = store
        self.seed = seed
        self.snapshot_every_revisions = snapshot_every_revisions
        self.snapshot_interval_s = snapshot_interval_s
        self._lock = threading.RLock()
        self._state_revision: int | None = None  # revision of the stored core state (None: none stored)
        self._state_at = time.monotonic()
        self.core = self._restore()
        self._snapshot = self.core.snapshot()  # swapped whole by the worker; readers take no lock
        self._encoded: CachedSnapshot = CachedSnapshot(self._snapshot, msgspec.json.encode(self._snapshot))
        self._encode_lock = threading.Lock()
        self._listeners: list[EventListener] = []
        self.inbox = Inbox(detections_queued)
        self._worker: threading.Thread | None = None
        self._publish: Callable[[MapEvent], None] | None = None
        self.last_apply_ms = 0.0
        self.frames_applied = 0
        self.robot_state: RobotState | None = None
        self._counts = MappingCounts()  # of the core, swapped after each Detections like the snapshot
        self.input_listener: Callable[[Input], None] | None = None  # after each input is applied

    def _restore(self) -> MapCore:
        saved = self.store.latest_state()
        rng = np.random.default_rng(self.seed)
        if saved is None:
            log.info("starting an empty map")
            return MapCore(self.rooms, self.core_settings, rng)
        revision, state = saved
        core = MapCore.import_state(state, self.rooms, self.core_settings, rng)
        later = self.store.events_after(revision, limit=1 << 62)
        core.replay_updates(later)
        self._state_revision = revision
        log.info(
            "restored the map at revision %d (%d objects; state of revision %d + %d journalled events)",
            core.revision, len(core.snapshot().objects), revision, len(later),
        )  # fmt: skip
        return core

    # ------------------------------------------------------------------------- wiring

    def attach(self, bus: Bus) -> None:
        """Subscribe to Detections and RobotState, publish MapEvents, serve the map queryable."""
        publisher = bus.publisher(MAP_EVENTS)
        self._publish = publisher.put

        def on_detections(det: Detections) -> None:
            if self.inbox.put_detections(det):
                bus.reject(DETECTIONS, "overwritten", "a newer Detections replaced it before it was mapped")

        bus.subscribe(DETECTIONS, on_detections)
        bus.subscribe(STATE, self.inbox.put_state)
        bus.serve(MAP_QUERY, self.query)
        self._worker = threading.Thread(target=self._work, args=(bus,), name="mapstore-worker", daemon=True)
        self._worker.start()

    def stop(self) -> None:
        """Stop the worker and store the core's state, so the next start re-applies nothing."""
        if self._worker is not None:
            self.inbox.close()
            self._worker.join(timeout=5)
            self._worker = None
        with self._lock:
            if self._state_revision is not None and self._state_revision != self.core.revision:
                self.store.commit([], self.core.revision, self.core.export_state())
                self._state_revision = self.core.revision

    def add_listener(self, listener: EventListener) -> None:
        """``listener(events)`` runs on the worker thread after each committed batch; it must not block."""
        with self._lock:
            self._listeners.append(listener)

    def remove_listener(self, listener: EventListener) -> None:
        with self._lock:
            self._listeners.remove(listener)

    # ------------------------------------------------------------------------- mapping

    def _work(self, bus: Bus) -> None:
        while (msg := self.inbox.get()) is not None:
            try:
                self.apply(msg)
            except ValueError as e:  # an input the core refuses (e.g. a mask of another size than its frame)
                bus.reject(DETECTIONS if isinstance(msg, Detections) else STATE, "rejected", str(e))
            except Exception:
                log.exception("failed to apply %s; the map is unchanged by it", type(msg).__name__)

    def apply(self, msg: Input) -> list[MapEvent]:
        """Fold one input into the map, journal and announce the events (blocks for the commit)."""
        t0 = time.perf_counter()
        with self._lock:
            if isinstance(msg, Detections):
                events = self.core.apply_detections(msg)
                self.frames_applied += 1
                labels = self.core.labels
                self._counts = MappingCounts(
                    0, labels.outside_vocabulary.total(), labels.dropped.total(), labels.over_cap
                )
            else:
                events = self.core.apply_state(msg)
                self.robot_state = msg
            self._commit(events)
        self.last_apply_ms = (time.perf_counter() - t0) * 1000
        if self.input_listener is not None:
            self.input_listener(msg)
        return events

    def _commit(self, events: list[MapEvent], force: bool = False) -> None:
        """With the lock held: journal (with the core state when due or ``force``), publish, tell listeners."""
        if not events and not force:
            return
        core = self.core
        now = time.monotonic()
        due = (
            force
            or core.needs_snapshot
            or self._state_revision is None
            or core.revision - self._state_revision >= self.snapshot_every_revisions
            or now - self._state_at >= self.snapshot_interval_s
        )
        state = core.export_state() if due else None
        self.store.commit(events, core.revision, state)
        if state is not None:
            core.needs_snapshot = False
            self._state_revision, self._state_at = core.revision, now
        self._snapshot = core.snapshot()  # before announcing: whoever hears of a revision can read it
        if self._publish is not None:
            for e in events:
                self._publish(e)
        for listener in self._listeners:
            listener(events)

    # ------------------------------------------------------------------------- reads

    def cached(self) -> CachedSnapshot:
        """The latest committed snapshot and its JSON (encoded once per revision; never waits for mapping)."""
        snap = self._snapshot
        encoded = self._encoded
        if encoded.snapshot is not snap:
            with self._encode_lock:
                snap, encoded = self._snapshot, self._encoded  # the newest, should another reader have won
                if encoded.snapshot is not snap:
                    encoded = self._encoded = CachedSnapshot(snap, msgspec.json.encode(snap))
        return encoded

    def snapshot(self) -> MapSnapshot:
        """The latest committed snapshot (never waits for mapping)."""
        return self._snapshot

    def counts(self) -> MappingCounts:
        """The queue's length now and the core's entity counts after the latest Detections (no lock)."""
        return msgspec.structs.replace(self._counts, queued=self.inbox.pending())

    def query(self, params: Mapping[str, str]) -> MapSnapshot:
        """The MAP_QUERY answer: the snapshot, optionally narrowed by ``room=`` and ``label=``."""
        snap = self.snapshot()
        room, label = params.get("room"), params.get("label")
        if not room and not label:
            return snap
        objects = [o for o in snap.objects if (not room or o.room == room) and (not label or o.label == label)]
        ids = {o.id for o in objects}
        relations = [r for r in snap.relations if r.subject in ids]
        return msgspec.structs.replace(snap, objects=objects, relations=relations)

    def path(self, a: str, b: str) -> list[str]:
        with self._lock:
            return self.core.shortest_room_path(a, b)

    # ------------------------------------------------------------------------- admin

    def remove_object(self, object_id: str) -> list[MapEvent]:
        with self._lock:
            events = self.core.remove_object(object_id)
            self._commit(events)
            return events

    def reset(self, rooms: list[Room] | None = None) -> list[MapEvent]:
        """Remove every object (announced as events) and optionally switch to new rooms."""
        with self._lock:
            events: list[MapEvent] = []
            for obj in self.core.snapshot().objects:
                events += self.core.remove_object(obj.id)
            if rooms is not None:
                fresh = MapCore(rooms, self.core_settings, np.random.default_rng(self.seed))
                fresh.revision = self.core.revision
                self.rooms, self.core = rooms, fresh
            self._commit(events, force=True)
            return events


def world_rooms(world: str) -> list[Room]:
    """Rooms (and door connectivity) of a shipped world name or a world file path."""
    from shared.world import load_world

    return load_world(world).rooms()
