"""Pipeline step 4: matched tracks take their entity's measurement (filter, extent, surface points, colour)."""

from __future__ import annotations

import numpy as np

from services.mapstore.matching import Match
from services.mapstore.projection import Observations
from services.mapstore.tracks import TrackTable


def update_matched(table: TrackTable, matches: list[Match], obs: Observations, now: int) -> None:
    """Fold each match's entity into its track: one vectorised filter update of the tracks not held (a held
    track follows the gripper, not the camera), then the sighting's hit, time, apparent size and colour."""
    s = table.settings
    ps = table.per_slot
    upd = [(t, di) for t, di in matches if t.state != "held"]
    if upd:
        slots = TrackTable.slots([t for t, _ in upd])
        z = np.asarray([obs.entities[di].centroid for _, di in upd], dtype=np.float64)
        depth_m = np.asarray([obs.depth_m[di] for _, di in upd], dtype=np.float64)
        outcome = table.bank.update(slots, z, depth_m)
        used = outcome.in_gate | outcome.reinit
        measured = np.asarray([obs.entities[di].extent for _, di in upd], dtype=np.float64)
        old = ps.extent[slots]
        extent = np.where(outcome.reinit[:, None], measured, 0.7 * old + 0.3 * measured)
        ps.extent[slots[used]] = extent[used]
        for (t, _), u in zip(upd, used.tolist(), strict=True):
            t.agreed = u
        table.store_points(slots[used].tolist(), [obs.entities[di] for (_, di), u in zip(upd, used, strict=True) if u])
    if matches:
        hit_slots = TrackTable.slots([t for t, _ in matches])
        # what Track.saw does, for all at once: the smallest apparent size yet
        ps.seen_apparent[hit_slots] = np.fmin(ps.seen_apparent[hit_slots], [obs.apparent[di] for _, di in matches])
        ps.hits[hit_slots] += 1
        ps.last_seen_ns[hit_slots] = now
        ps.tentative_misses[hit_slots] = 0
    for t, di in matches:
        colour = obs.entities[di].attributes.get("colour")
        if colour:
            t.add_colour(colour, s.colour_decay)
