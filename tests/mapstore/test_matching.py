"""Step 3, association: a frame's entities go to the tracks whose predicted masks they overlap, label first."""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np

from services.mapstore.matching import association_params, match
from services.mapstore.projection import FrameView, observe
from services.mapstore.synthetic import Box
from services.mapstore.tracks import Track, TrackTable
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, CUP, TABLE


def step(table: TrackTable, det: Detections) -> list[tuple[str, str]]:
    """The (track label, entity label) pairs ``match`` accepts for ``det`` against every track."""
    view = FrameView.of(det)
    obs = observe(view, det.entities, 0.2, 4.0)
    tracks = table.live()
    near = view.near(table.bank.mean[TrackTable.slots(tracks)], 4.0)
    pairs = match(view, obs, tracks, near, table, association_params(table.settings))
    return [(t.label, obs.entities[di].label) for t, di in pairs]


def seed_tracks(table: TrackTable, det: Detections) -> list[Track]:
    view = FrameView.of(det)
    obs = observe(view, det.entities, 0.2, 4.0)
    return [table.open(e, d, 0) for e, d in zip(obs.entities, obs.depth_m, strict=True)]


def test_each_entity_goes_to_its_own_track(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    seed_tracks(table, shoot([TABLE, BOTTLE, CUP]))
    assert sorted(step(table, shoot([TABLE, BOTTLE, CUP]))) == [
        ("bottle", "bottle"),
        ("cup", "cup"),
        ("table", "table"),
    ]


def test_another_label_at_the_same_place_is_not_matched(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    seed_tracks(table, shoot([BOTTLE]))
    det = shoot([BOTTLE])
    mug = msgspec.structs.replace(det.entities[0], label="mug")
    assert step(table, msgspec.structs.replace(det, entities=[mug])) == []


def test_an_entity_far_from_every_track_starts_nothing_here(
    table: TrackTable, shoot: Callable[..., Detections]
) -> None:
    """The bottle moved 0.6 m along the table: its mask no longer overlaps the stored points' projection."""
    seed_tracks(table, shoot([BOTTLE]))
    moved = Box("bottle", "bottle", (BOTTLE.centre[0] - 0.6, BOTTLE.centre[1] + 0.2, BOTTLE.centre[2]), BOTTLE.size)
    assert step(table, shoot([moved])) == []
    assert step(table, shoot([BOTTLE])) == [("bottle", "bottle")]


def test_no_tracks_or_no_entities_match_nothing(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    assert step(table, shoot([BOTTLE])) == []
    seed_tracks(table, shoot([BOTTLE]))
    assert step(table, shoot([])) == []
    assert np.isfinite(table.bank.mean[0]).all()
