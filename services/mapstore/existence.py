"""Pipeline step 5a: existence evidence of the tracks near the view (hits up, visible misses down, occluded kept)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from services.mapstore.dynamics import (
    VisibilityParams,
    apparent_fraction,
    expected_visibility,
    in_view,
    miss_weight,
    update_logodds,
)
from services.mapstore.projection import FrameView
from services.mapstore.settings import CoreSettings
from services.mapstore.tracks import TENTATIVE, Track, TrackTable

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


def visibility_params(s: CoreSettings) -> VisibilityParams:
    return VisibilityParams(
        min_range_m=s.min_range_m,
        max_range_m=s.max_range_m,
        image_margin_px=s.image_margin_px,
        occlusion_margin_m=s.occlusion_margin_m,
        min_unoccluded_fraction=s.min_unoccluded_fraction,
        min_apparent_fraction=s.min_apparent_fraction,
        empty_fraction=s.empty_fraction,
    )


def update_existence(
    table: TrackTable, live: list[Track], hit: B, view: FrameView, vis: VisibilityParams, now: int
) -> None:
    """Existence log-odds, miss streaks and tentative misses of ``live`` (tracks not held, near the view or
    detected; ``hit`` aligned with them): a detection raises existence, an expected-visible miss lowers it
    (weighted by the object's apparent size), an occluded or out-of-view one leaves it. A frame that sees
    the place of a movable object empty (depth beyond it) counts in full, however recently the last miss
    was counted: it is evidence of absence that does not depend on the detector."""
    if not live:
        return
    s = table.settings
    ps = table.per_slot
    bank = table.bank
    slots = TrackTable.slots(live)
    ext = ps.extent[slots].max(axis=1)
    # a miss is evidence of absence down to min_apparent_fraction, or down to the smallest size at which
    # the detector has already seen this very object
    seen = ps.seen_apparent[slots]
    visible = np.zeros(len(live), dtype=bool)  # expected seen: only a track not detected needs to know
    empty = np.zeros(len(live), dtype=bool)
    floor = np.minimum(s.min_apparent_fraction, seen)
    look = np.flatnonzero(~hit)  # not detected: was it expected seen? (out of view: no, whatever its points)
    static = frozenset(s.static_labels)
    look = look[in_view(view.camera, view.T_cam_map, bank.mean[slots[look]], ext[look], vis, floor[look])]
    if look.size:
        v = expected_visibility(
            view.camera, view.T_cam_map, bank.mean[slots[look]], table.points_of(slots[look]),
            ext[look], view.depth, view.grid, vis, min_apparent=floor[look],
        )  # fmt: skip
        # furniture stays put: a large piece seen from a new side is not a place seen empty
        movable = np.fromiter((live[k].label not in static for k in look.tolist()), dtype=bool, count=look.size)
        visible[look], empty[look] = v.visible, v.empty & movable
    counted = counted_misses(table, live, visible & ~hit, view.camera_position, now)
    for k in np.flatnonzero(empty & ~counted).tolist():
        live[k].miss_at_ns, live[k].miss_cam = now, view.camera_position.copy()
    counted |= empty
    weight = np.ones(len(live))
    if counted.any():
        apparent = apparent_fraction(view.camera, view.depth_of(bank.mean[slots]), ext)
        ramp = miss_weight(apparent, s.min_apparent_fraction, s.miss_full_apparent_fraction)
        weight = np.where((apparent >= seen) | empty, 1.0, ramp)
    ps.logodds[slots] = update_logodds(
        ps.logodds[slots], hit, counted, s.logodds_hit, s.logodds_miss * weight, s.logodds_max
    )
    missed = visible & ~hit
    ps.miss_streak[slots] = np.where(hit, 0, ps.miss_streak[slots] + missed)
    ps.empty_streak[slots] = np.where(
        empty, ps.empty_streak[slots] + 1, np.where(hit | missed, 0, ps.empty_streak[slots])
    )
    tentative = np.fromiter((t.state == TENTATIVE for t in live), dtype=bool, count=len(live))
    ps.tentative_misses[slots] += missed & tentative


def counted_misses(table: TrackTable, live: list[Track], missed: B, cam: F64, now: int) -> B:
    """Which visible misses count against existence: every one of a tentative track (a spurious detection
    goes fast), but for an object at most one per ``miss_interval_s`` of sensor time, unless the camera moved
    ``miss_viewpoint_m`` or turned ``miss_viewpoint_deg`` around the object since the last counted one.
    Records the counted ones' stamp and camera position on their tracks."""
    s = table.settings
    out = np.zeros(len(live), dtype=bool)
    cos_min = math.cos(math.radians(s.miss_viewpoint_deg))
    for k in np.flatnonzero(missed):
        t = live[int(k)]
        if t.id is not None and t.miss_cam is not None and now - t.miss_at_ns < s.miss_interval_s * 1e9:
            here = table.bank.mean[t.slot]
            a, b = cam - here, t.miss_cam - here
            na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
            same_place = float(np.linalg.norm(cam - t.miss_cam)) < s.miss_viewpoint_m
            if same_place and (na < 1e-6 or nb < 1e-6 or float(a @ b) >= cos_min * na * nb):
                continue  # the same view moments later: the detector's failure repeating
        out[k] = True
        t.miss_at_ns, t.miss_cam = now, cam.copy()
    return out
