"""Step 5a, existence: detections raise it, a place seen empty lowers it, an occluded object keeps it."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from services.mapstore.existence import update_existence, visibility_params
from services.mapstore.projection import FrameView, observe
from services.mapstore.synthetic import Box
from services.mapstore.tracks import Track, TrackTable
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, EYE, TABLE

SECOND_NS = 1_000_000_000
# a person standing between the camera and the bottle
PERSON = Box("person", None, (1.3, 1.4, 1.0), (0.4, 0.4, 2.0))
UNDETECTED = Box("bottle", None, BOTTLE.centre, BOTTLE.size)  # there, its surface in the depth, not detected


def bottle_track(table: TrackTable, shoot: Callable[..., Detections], confirmed: bool = True) -> Track:
    det = shoot([TABLE, BOTTLE])
    obs = observe(FrameView.of(det), det.entities, 0.2, 4.0)
    t = table.open(obs.entities[1], obs.depth_m[1], 0)
    if confirmed:
        t.id, t.state = "bottle-1", "present"
    return t


def existence_after(table: TrackTable, t: Track, det: Detections, hit: bool) -> float:
    before = t.logodds
    update_existence(table, [t], np.asarray([hit]), FrameView.of(det), visibility_params(table.settings), det.stamp_ns)
    return t.logodds - before


def test_a_detection_raises_existence(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    t = bottle_track(table, shoot)
    assert existence_after(table, t, shoot([TABLE, BOTTLE], stamp_ns=SECOND_NS), hit=True) == table.settings.logodds_hit
    assert t.miss_streak == 0


def test_a_place_seen_empty_lowers_existence(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    t = bottle_track(table, shoot)
    assert existence_after(table, t, shoot([TABLE], stamp_ns=SECOND_NS), hit=False) < 0
    assert t.miss_streak == 1 and t.miss_at_ns == SECOND_NS


def test_an_occluded_object_keeps_its_existence(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    t = bottle_track(table, shoot)
    assert existence_after(table, t, shoot([TABLE, PERSON], stamp_ns=SECOND_NS), hit=False) == 0
    assert t.miss_streak == 0


def test_the_same_view_moments_later_counts_one_miss(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    """The detector failing twice from one viewpoint (the bottle still there) is one piece of evidence, not
    two; a tentative track (likely spurious) loses every time."""
    t = bottle_track(table, shoot)
    assert existence_after(table, t, shoot([TABLE, UNDETECTED], stamp_ns=SECOND_NS), hit=False) < 0
    assert existence_after(table, t, shoot([TABLE, UNDETECTED], stamp_ns=SECOND_NS + SECOND_NS // 5), hit=False) == 0
    assert existence_after(table, t, shoot([TABLE, UNDETECTED], stamp_ns=3 * SECOND_NS), hit=False) < 0
    moved_eye = (EYE[0], EYE[1] + 0.5, EYE[2])
    assert (
        existence_after(table, t, shoot([TABLE, UNDETECTED], eye=moved_eye, stamp_ns=3 * SECOND_NS + 1), hit=False) < 0
    )
    assert t.miss_streak == 4
    tentative = bottle_track(table, shoot, confirmed=False)
    assert existence_after(table, tentative, shoot([TABLE, UNDETECTED], stamp_ns=SECOND_NS), hit=False) < 0
    assert existence_after(table, tentative, shoot([TABLE, UNDETECTED], stamp_ns=SECOND_NS + 1), hit=False) < 0
    assert tentative.tentative_misses == 2


def test_a_place_seen_empty_counts_every_frame_and_a_detector_miss_does_not(
    table: TrackTable, shoot: Callable[..., Detections]
) -> None:
    """Depth seen through where the bottle stood counts frame after frame from one view; the bottle still
    there (its surface in the depth) but undetected counts once per miss_interval_s."""
    t = bottle_track(table, shoot)
    assert existence_after(table, t, shoot([TABLE, UNDETECTED], stamp_ns=SECOND_NS), hit=False) < 0
    assert existence_after(table, t, shoot([TABLE, UNDETECTED], stamp_ns=SECOND_NS + 1), hit=False) == 0
    assert t.empty_streak == 0
    for k in range(3):
        assert existence_after(table, t, shoot([TABLE], stamp_ns=SECOND_NS + 2 + k), hit=False) < 0
    assert t.empty_streak == 3 and t.miss_at_ns == SECOND_NS + 4
    existence_after(table, t, shoot([TABLE, BOTTLE], stamp_ns=2 * SECOND_NS), hit=True)
    assert t.empty_streak == 0
    existence_after(table, t, shoot([TABLE, PERSON], stamp_ns=3 * SECOND_NS), hit=False)  # hidden: says nothing
    assert t.empty_streak == 0


def test_furniture_is_never_found_gone_by_depth_alone(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    """A table seen from a new side shows depth beyond its stored points too: for furniture only the
    detector's rate-limited misses count."""
    det = shoot([TABLE, BOTTLE])
    obs = observe(FrameView.of(det), det.entities, 0.2, 4.0)
    t = table.open(obs.entities[0], obs.depth_m[0], 0)
    t.id, t.state = "table-1", "present"
    assert existence_after(table, t, shoot([BOTTLE], stamp_ns=SECOND_NS), hit=False) < 0
    assert existence_after(table, t, shoot([BOTTLE], stamp_ns=SECOND_NS + 1), hit=False) == 0
    assert t.empty_streak == 0
