"""MapSnapshot → the compact, deterministic text a planner puts into an LLM prompt (pure)."""

from __future__ import annotations

from collections import defaultdict

from services.mapstore.graph import IN_ROOM
from shared.messages import MapObject, MapSnapshot

NO_ROOM = "(no room)"


def _age(now_ns: int, then_ns: int) -> str:
    s = max(0.0, (now_ns - then_ns) / 1e9)
    if s < 90:
        return f"{s:.0f}s ago"
    if s < 5400:
        return f"{s / 60:.0f}min ago"
    return f"{s / 3600:.1f}h ago"


def _object_line(o: MapObject, now_ns: int) -> str:
    colour = o.attributes.get("colour")
    name = f"{colour} {o.label}" if colour else o.label
    x, y, z = o.position
    sx, sy, sz = o.std
    pos = f"({x:.2f}, {y:.2f}, {z:.2f}) ±({sx:.2f}, {sy:.2f}, {sz:.2f}) m"
    state = "" if o.state == "present" else f", {o.state.upper()}"
    return f"- {o.id}: {name} at {pos}, seen {_age(now_ns, o.last_seen_ns)}, conf {o.confidence:.2f}{state}"


def render_map(snapshot: MapSnapshot, now_ns: int | None = None, max_objects: int = 200) -> str:
    """Rooms (with doors), then objects grouped by room (id, colour + label, position ± std, last-seen age,
    confidence, state when not present), then object relations. Sorted by id, so equal snapshots give equal text.

    ``now_ns`` (default: the snapshot's stamp) sets the ages; at most ``max_objects`` objects are listed,
    most recently seen first, and the text says how many were left out.
    """
    now = snapshot.stamp_ns if now_ns is None else now_ns
    lines = [f"Map revision {snapshot.revision}: {len(snapshot.rooms)} rooms, {len(snapshot.objects)} objects."]
    if snapshot.rooms:
        lines.append("Rooms (doors to):")
        for r in sorted(snapshot.rooms, key=lambda r: r.id):
            doors = ", ".join(sorted(r.connected)) or "none"
            label = r.id if r.name in ("", r.id) else f"{r.id} ({r.name})"
            lines.append(f"- {label}: {doors}")
    keep = sorted(snapshot.objects, key=lambda o: (-o.last_seen_ns, o.id))[:max_objects]
    kept = {o.id for o in keep}
    by_room: dict[str, list[MapObject]] = defaultdict(list)
    for o in keep:
        by_room[o.room or NO_ROOM].append(o)
    if keep:
        lines.append("Objects (id: colour label at x, y, z ± std, last seen, confidence):")
        for room in sorted(by_room):
            lines.append(f"In {room}:")
            lines.extend(_object_line(o, now) for o in sorted(by_room[room], key=lambda o: o.id))
    left_out = len(snapshot.objects) - len(keep)
    if left_out:
        lines.append(f"({left_out} older objects not listed)")
    rels = sorted(
        (r for r in snapshot.relations if r.predicate != IN_ROOM and r.subject in kept and r.object in kept),
        key=lambda r: (r.subject, r.predicate, r.object),
    )
    if rels:
        lines.append("Relations:")
        lines.extend(f"- {r.subject} {r.predicate} {r.object} ({r.confidence:.2f})" for r in rels)
    return "\n".join(lines)
