"""The stored form of a map core (msgpack): its tracks, identities, relation evidence and revision."""

from __future__ import annotations

import msgspec
import numpy as np

from services.mapstore.lifecycle import Grave
from services.mapstore.tracks import TrackTable
from shared.messages import MapObject, MapRelation

STATE_VERSION = 1


class TrackState(msgspec.Struct, frozen=True):
    key: int
    label: str
    state: str
    mean: list[float]
    std: list[float]
    logodds: float
    first_seen_ns: int
    last_seen_ns: int
    extent: list[float]
    points: bytes  # float32 (K, 3) map frame
    id: str | None
    hits: int
    tentative_misses: int
    miss_streak: int
    colours: dict[str, float]
    held_from: list[float] | None
    held_from_room: str | None
    published: MapObject | None
    agreed: bool = False
    miss_at_ns: int = -1
    miss_cam: list[float] | None = None
    seen_apparent: float | None = None


class CoreState(msgspec.Struct, frozen=True):
    version: int
    revision: int
    next_key: int
    id_counters: dict[str, int]
    holding: str | None
    held_key: int | None
    last_stamp_ns: int
    tracks: list[TrackState]
    evidence: list[tuple[str, str, str, float]]
    active: list[tuple[str, str, str]]
    relations: list[MapRelation]
    graveyard: list[Grave]


def track_states(table: TrackTable) -> list[TrackState]:
    """Every track of ``table`` as stored, in key order."""
    out = []
    bank = table.bank
    for t in sorted(table.tracks.values(), key=lambda t: t.key):
        out.append(
            TrackState(
                key=t.key,
                label=t.label,
                state=t.state,
                mean=bank.mean[t.slot].tolist(),
                std=bank.std[t.slot].tolist(),
                logodds=t.logodds,
                first_seen_ns=t.first_seen_ns,
                last_seen_ns=t.last_seen_ns,
                extent=t.extent.tolist(),
                points=table.points(t).astype("<f4").tobytes(),
                id=t.id,
                hits=t.hits,
                tentative_misses=t.tentative_misses,
                miss_streak=t.miss_streak,
                colours=dict(t.colours),
                held_from=t.held_from,
                held_from_room=t.held_from_room,
                published=t.published,
                agreed=t.agreed,
                miss_at_ns=t.miss_at_ns,
                miss_cam=None if t.miss_cam is None else t.miss_cam.tolist(),
                seen_apparent=t.seen_apparent,
            )
        )
    return out


def restore_tracks(table: TrackTable, states: list[TrackState]) -> None:
    """Open ``states``' tracks in ``table``; their particles are re-drawn from each stored mean and std."""
    for ts in states:
        pts = np.frombuffer(ts.points, dtype="<f4").reshape(-1, 3).astype(np.float64)
        t = table.restore(
            ts.key,
            ts.label,
            np.asarray(ts.mean),
            np.asarray(ts.std),
            pts,
            state=ts.state,
            first_seen_ns=ts.first_seen_ns,
            id=ts.id,
            colours=dict(ts.colours),
            held_from=ts.held_from,
            held_from_room=ts.held_from_room,
            agreed=ts.agreed,
            miss_at_ns=ts.miss_at_ns,
            miss_cam=None if ts.miss_cam is None else np.asarray(ts.miss_cam, dtype=np.float64),
        )
        t.logodds, t.last_seen_ns, t.extent, t.published = ts.logodds, ts.last_seen_ns, ts.extent, ts.published
        t.hits, t.tentative_misses, t.miss_streak = ts.hits, ts.tentative_misses, ts.miss_streak
        t.seen_apparent = ts.seen_apparent
