"""STAND-IN for the mapstore, fed by the simulator's ground truth: a perfect map for planner tests.

It subscribes to ``sim/truth``, keeps a MapSnapshot (rooms and furniture from the world file,
objects from the truth), serves it through :class:`GoldenMapServer`, and publishes the MapEvents a
perfect map store would (object_added / object_moved / object_removed) on ``map/events``. It lets
the planner's tests run against the real simulator before the perception + mapstore loop exists;
the e2e issue replaces it with the real mapstore.
"""

from __future__ import annotations

import math
import threading

from services.planner.worldmap import map_from_world
from shared.bus import Bus
from shared.messages import GroundTruth, MapEvent, MapObject, MapSnapshot
from shared.topics import MAP_EVENTS, SIM_TRUTH
from shared.vocabulary import FURNITURE_CLASSES
from shared.world import World
from tests.planner.map_server import GoldenMapServer

MOVED_M = 0.05


class TruthMap:
    def __init__(self, bus: Bus, world: World, server: GoldenMapServer) -> None:
        base = map_from_world(world, 0)
        self.furniture = [o for o in base.objects if o.label in FURNITURE_CLASSES]
        self.rooms = base.rooms
        self.server = server
        self.revision = 0
        self.objects: dict[str, MapObject] = {}
        self.events: list[MapEvent] = []
        self.first = threading.Event()
        self._lock = threading.Lock()
        self._publisher = bus.publisher(MAP_EVENTS)
        bus.subscribe(SIM_TRUTH, self._on_truth)

    def _on_truth(self, truth: GroundTruth) -> None:
        with self._lock:
            seen = set()
            events: list[MapEvent] = []
            for t in truth.objects:
                if t.attributes.get("holder") == "user":
                    continue  # handed over: no longer in the robot's world
                seen.add(t.id)
                obj = MapObject(
                    id=t.id,
                    label=t.label,
                    room=t.room,
                    position=list(t.position),
                    std=[0.01, 0.01, 0.01],
                    extent=list(t.extent),
                    confidence=0.99,
                    state="held" if t.held else "present",
                    first_seen_ns=0,
                    last_seen_ns=truth.stamp_ns,
                    observations=1,
                    attributes={"colour": t.attributes.get("colour", "")},
                )
                old = self.objects.get(t.id)
                self.objects[t.id] = obj
                if old is None:
                    events.append(self._event("object_added", obj, truth.stamp_ns))
                elif math.dist(old.position, obj.position) > MOVED_M or old.state != obj.state:
                    events.append(self._event("object_moved", obj, truth.stamp_ns, old.position, old.room))
            for gone in set(self.objects) - seen:
                events.append(self._event("object_removed", self.objects.pop(gone), truth.stamp_ns))
            snapshot = MapSnapshot(
                revision=self.revision,
                stamp_ns=truth.stamp_ns,
                rooms=self.rooms,
                objects=[*self.furniture, *self.objects.values()],
                relations=[],
            )
            self.server.set(snapshot)
            self.events.extend(events)
        for e in events:
            self._publisher.put(e)
        self.first.set()

    def _event(
        self,
        kind: str,
        obj: MapObject,
        stamp_ns: int,
        from_position: list[float] | None = None,
        from_room: str | None = None,
    ) -> MapEvent:
        self.revision += 1
        return MapEvent(
            revision=self.revision,
            kind=kind,  # type: ignore[arg-type]
            payload=obj,
            stamp_ns=stamp_ns,
            from_position=from_position,
            from_room=from_room,
        )
