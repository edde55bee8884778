"""Step 4, filter update: a matched track takes its entity's position, extent, points, sighting and colour."""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np

from services.mapstore.filter_update import update_matched
from services.mapstore.projection import FrameView, Observations, observe
from services.mapstore.tracks import Track, TrackTable
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE


def observed(det: Detections) -> Observations:
    return observe(FrameView.of(det), det.entities, 0.2, 4.0)


def first(table: TrackTable, det: Detections) -> Track:
    obs = observed(det)
    return table.open(obs.entities[0], obs.depth_m[0], det.stamp_ns)


def test_a_match_moves_the_filter_towards_its_entity_and_counts_the_sighting(
    table: TrackTable, shoot: Callable[..., Detections]
) -> None:
    t = first(table, shoot([BOTTLE]))
    det = shoot([BOTTLE], stamp_ns=7)
    e = det.entities[0]
    shifted = msgspec.structs.replace(
        e, centroid=[e.centroid[0] + 0.01, *e.centroid[1:]], extent=[0.1, 0.1, 0.3], attributes={"colour": "red"}
    )
    obs = observed(msgspec.structs.replace(det, entities=[shifted]))
    before = table.mean(t).copy()
    update_matched(table, [(t, 0)], obs, now=7)
    assert t.hits == 2 and t.last_seen_ns == 7 and t.agreed
    assert 0.0 < table.mean(t)[0] - before[0] < 0.01  # part of the way: the filter weighs both
    np.testing.assert_allclose(t.extent, 0.7 * np.asarray(BOTTLE.size) + 0.3 * np.asarray([0.1, 0.1, 0.3]))
    assert t.colours == {"blue": 0.9, "red": 1.0} and t.colour == "red"
    assert t.seen_apparent is not None and t.seen_apparent <= obs.apparent[0]


def test_a_held_track_counts_the_sighting_but_keeps_its_filter(
    table: TrackTable, shoot: Callable[..., Detections]
) -> None:
    t = first(table, shoot([BOTTLE]))
    t.state = "held"
    det = shoot([BOTTLE], stamp_ns=9)
    e = det.entities[0]
    away = msgspec.structs.replace(e, centroid=[e.centroid[0] + 0.2, *e.centroid[1:]])
    before = table.mean(t).copy()
    update_matched(table, [(t, 0)], observed(msgspec.structs.replace(det, entities=[away])), now=9)
    np.testing.assert_array_equal(table.mean(t), before)
    assert t.hits == 2 and t.last_seen_ns == 9 and not t.agreed
