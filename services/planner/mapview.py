"""An indexed, read-only view of one MapSnapshot: lookups, phrases and the LLM prompt (pure)."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable

import msgspec
import numpy as np

from services.planner.skills import USER
from shared.geometry import points_in_polygon
from shared.messages import MapObject, MapRelation, MapSnapshot, Room
from shared.vocabulary import STUFF_CLASSES, Synonyms, shipped_synonyms

Point2 = tuple[float, float]


def normalise_name(name: str) -> str:
    """``"Living-Room"`` and ``"living room"`` compare equal."""
    return " ".join(name.lower().replace("-", " ").replace("_", " ").split())


class MapView:
    """Index of a snapshot, plus what the map does not hold: where the user is.

    ``now_ns`` is the clock ages are measured against (defaults to the snapshot's stamp); ``synonyms``
    what people call the map's labels (defaults to the shipped ``shared/synonyms.toml``).
    """

    def __init__(
        self,
        snapshot: MapSnapshot,
        user_xy: Point2 | None = None,
        now_ns: int | None = None,
        synonyms: Synonyms | None = None,
    ) -> None:
        self.snapshot = snapshot
        self.synonyms = synonyms or shipped_synonyms()
        self.user_xy = user_xy
        self.now_ns = snapshot.stamp_ns if now_ns is None else now_ns
        self.objects: dict[str, MapObject] = {o.id: o for o in snapshot.objects}
        self.rooms: dict[str, Room] = {r.id: r for r in snapshot.rooms}
        self._room_names = {normalise_name(r.name): r.id for r in snapshot.rooms}
        self._room_names.update({normalise_name(r.id): r.id for r in snapshot.rooms})
        self._relations: dict[str, list[MapRelation]] = defaultdict(list)
        for rel in snapshot.relations:
            self._relations[rel.subject].append(rel)

    def without(self, ids: set[str]) -> MapView:
        """The same view with the objects ``ids`` (and their relations) left out."""
        snapshot = msgspec.structs.replace(
            self.snapshot,
            objects=[o for o in self.snapshot.objects if o.id not in ids],
            relations=[r for r in self.snapshot.relations if r.subject not in ids and r.object not in ids],
        )
        return MapView(snapshot, self.user_xy, self.now_ns, self.synonyms)

    def using(self, synonyms: Synonyms) -> MapView:
        """The same view reading labels through ``synonyms``."""
        return self if synonyms is self.synonyms else MapView(self.snapshot, self.user_xy, self.now_ns, synonyms)

    def relabelled(self, object_id: str, label: str) -> MapView:
        """The same view with object ``object_id`` given class ``label``."""
        objects = [msgspec.structs.replace(o, label=label) if o.id == object_id else o for o in self.snapshot.objects]
        return MapView(
            msgspec.structs.replace(self.snapshot, objects=objects), self.user_xy, self.now_ns, self.synonyms
        )

    # ----------------------------------------------------------------------- lookups
    @property
    def revision(self) -> int:
        return self.snapshot.revision

    def ids(self) -> set[str]:
        """Every id a plan may name: objects, rooms and ``"user"``."""
        return set(self.objects) | set(self.rooms) | {USER}

    def room_named(self, name: str) -> Room | None:
        rid = self._room_names.get(normalise_name(name))
        return None if rid is None else self.rooms[rid]

    def room_names(self) -> list[str]:
        """Normalised room names and ids, longest first (so "living room" wins over "room")."""
        return sorted(self._room_names, key=len, reverse=True)

    def label(self, obj: MapObject) -> str:
        """The object's canonical label ("refrigerator" -> "fridge"), what phrases are compared with."""
        return self.synonyms.canonical(obj.label)

    def labels(self) -> set[str]:
        """The canonical labels of every object in the map."""
        return {self.label(o) for o in self.objects.values()}

    def relations_of(self, subject: str) -> list[MapRelation]:
        return self._relations.get(subject, [])

    def support_of(self, object_id: str) -> MapObject | None:
        """The furniture the object stands ``on``: the most confident ``on`` relation, else (a map with
        no such relation for it) the furniture under it whose top is within 0.3 m below its centre."""
        best: tuple[float, MapObject] | None = None
        for rel in self.relations_of(object_id):
            other = self.objects.get(rel.object)
            is_support = rel.predicate == "on" and other is not None and is_furniture(other)
            if is_support and other is not None and (best is None or rel.confidence > best[0]):
                best = (rel.confidence, other)
        if best is not None:
            return best[1]
        obj = self.objects.get(object_id)
        if obj is None or is_furniture(obj):
            return None
        under = self.furniture_under(obj.position)
        if under is None:
            return None
        top = under.position[2] + under.extent[2] / 2
        return under if -0.05 <= obj.position[2] - top <= 0.3 else None

    def room_at(self, xy: Point2) -> str | None:
        """Id of the room whose polygon contains the map-frame point, if any."""
        for room in self.rooms.values():
            if len(room.polygon) >= 3 and bool(points_in_polygon(np.asarray([xy]), room.polygon)[0]):
                return room.id
        return None

    def room_of(self, obj: MapObject) -> str | None:
        return obj.room if obj.room in self.rooms else self.room_at((obj.position[0], obj.position[1]))

    def furniture(self) -> list[MapObject]:
        return [o for o in self.objects.values() if is_furniture(o)]

    def furniture_under(self, position: Iterable[float], room: str | None = None) -> MapObject | None:
        """The furniture whose footprint (inflated by 5 cm) contains the x, y of ``position``."""
        x, y = list(position)[:2]
        best: tuple[float, MapObject] | None = None
        for f in self.furniture():
            if room is not None and f.room is not None and f.room != room:
                continue
            dx, dy = abs(x - f.position[0]), abs(y - f.position[1])
            if dx <= f.extent[0] / 2 + 0.05 and dy <= f.extent[1] / 2 + 0.05:
                d = math.hypot(dx, dy)
                if best is None or d < best[0]:
                    best = (d, f)
        return None if best is None else best[1]

    def age_s(self, obj: MapObject) -> float:
        """Seconds since the object was last observed (0 when the clock is behind)."""
        return max(0.0, (self.now_ns - obj.last_seen_ns) / 1e9)

    # ----------------------------------------------------------------------- phrases
    def room_name(self, room_id: str | None) -> str:
        if room_id is None or room_id not in self.rooms:
            return "an unknown room"
        return self.rooms[room_id].name

    def place_phrase(self, position: Iterable[float], room: str | None) -> str:
        """Where a map-frame position is, in words: "the kitchen table" or "the kitchen"."""
        under = self.furniture_under(position, room)
        if under is not None:
            return f"the {self.room_name(under.room or room)} {under.label}"
        return f"the {self.room_name(room)}"

    def name(self, obj: MapObject) -> str:
        """``"blue bottle"`` (colour when known)."""
        colour = obj.attributes.get("colour")
        return f"{colour} {obj.label}" if colour else obj.label

    def describe(self, obj_id: str) -> str:
        """A referring phrase for an id: "the blue bottle on the kitchen table", "the kitchen", "you"."""
        if obj_id == USER:
            return "you"
        if obj_id in self.rooms:
            return f"the {self.rooms[obj_id].name}"
        obj = self.objects.get(obj_id)
        if obj is None:
            return f"{obj_id!r}"
        if is_furniture(obj):
            return f"the {self.room_name(self.room_of(obj))} {obj.label}"
        support = self.support_of(obj_id)
        where = (
            f"on the {self.room_name(self.room_of(support))} {support.label}"
            if support is not None
            else f"in the {self.room_name(self.room_of(obj))}"
        )
        return f"the {self.name(obj)} {where}"

    # ------------------------------------------------------------------------ prompt
    def prompt(self) -> str:
        """A compact text form of the map for an LLM prompt (ids first, so plans can cite them)."""
        lines = [f"map revision {self.revision}", "rooms:"]
        for room in self.rooms.values():
            conn = ", ".join(room.connected) or "none"
            lines.append(f"- {room.id}: {room.name} (doors to: {conn})")
        lines.append("objects (id: label, colour, room, position m, std m, last seen, state):")
        for obj in sorted(self.objects.values(), key=lambda o: (is_furniture(o), o.id)):
            colour = obj.attributes.get("colour", "-")
            p = ", ".join(f"{v:.2f}" for v in obj.position)
            lines.append(
                f"- {obj.id}: {obj.label}, {colour}, {obj.room or '-'}, ({p}), ±{max(obj.std):.2f}, "
                f"{self.age_s(obj):.0f} s ago, {obj.state}"
            )
        lines.append("relations:")
        lines.extend(f"- {r.subject} {r.predicate} {r.object}" for r in self.snapshot.relations)
        where = "unknown" if self.user_xy is None else f"({self.user_xy[0]:.2f}, {self.user_xy[1]:.2f})"
        lines.append(f"user: id 'user' at {where}")
        return "\n".join(lines)


def is_furniture(obj: MapObject) -> bool:
    """Furniture (shared FURNITURE_CLASSES and synonyms.toml's ``[furniture]``): it stays where it is."""
    return shipped_synonyms().is_furniture(obj.label)


def is_graspable(obj: MapObject) -> bool:
    """Anything the map holds that is neither furniture nor floor or wall: the open vocabulary's objects."""
    return not is_furniture(obj) and obj.label not in STUFF_CLASSES
