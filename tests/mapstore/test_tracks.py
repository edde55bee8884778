"""The track table: opening, dropping, label codes, rigid moves and filter hand-over."""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np

from services.mapstore.projection import FrameView, observe
from services.mapstore.tracks import TENTATIVE, TrackTable, best_colour, same_colour
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, CUP


def opened(table: TrackTable, det: Detections) -> list:
    view = FrameView.of(det)
    obs = observe(view, det.entities, 0.2, 4.0)
    return [table.open(e, d, det.stamp_ns) for e, d in zip(obs.entities, obs.depth_m, strict=True)]


def test_an_opened_track_is_tentative_at_its_entity(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    det = shoot([BOTTLE, CUP], stamp_ns=5)
    bottle, cup = opened(table, det)
    assert (bottle.key, cup.key, table.next_key) == (1, 2, 3)
    assert bottle.state == TENTATIVE and bottle.id is None and bottle.hits == 1
    np.testing.assert_allclose(table.mean(bottle), det.entities[0].centroid)
    np.testing.assert_allclose(bottle.extent, BOTTLE.size)
    assert bottle.last_seen_ns == 5 and bottle.logodds == table.settings.logodds_init
    assert bottle.colour == "blue" and len(table.points(bottle)) == 64
    assert table.per_slot.code[bottle.slot] != table.per_slot.code[cup.slot]


def test_dropping_frees_the_slot_and_lets_go_of_the_held_track(
    table: TrackTable, shoot: Callable[..., Detections]
) -> None:
    (bottle,) = opened(table, shoot([BOTTLE]))
    table.held_key = bottle.key
    assert table.held() is bottle
    table.drop(bottle)
    assert len(table) == 0 and table.held() is None and not table.bank.used[bottle.slot]


def test_a_label_outside_the_vocabulary_gets_its_own_code(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    det = shoot([BOTTLE])
    laptop = msgspec.structs.replace(det.entities[0], label="laptop")
    (t,) = opened(table, msgspec.structs.replace(det, entities=[laptop]))
    assert table.code("laptop") == table.code("laptop") != table.code("bottle")
    assert table.per_slot.code[t.slot] == table.code("laptop")


def test_move_shifts_the_filter_and_the_points_together(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    (t,) = opened(table, shoot([BOTTLE]))
    before = table.points(t).copy()
    to = table.mean(t) + np.array([0.5, -0.2, 0.0])
    table.move(t, to)
    np.testing.assert_allclose(table.mean(t), to)
    np.testing.assert_allclose(table.points(t), before + np.array([0.5, -0.2, 0.0]))


def test_take_filter_copies_position_points_and_extent(table: TrackTable, shoot: Callable[..., Detections]) -> None:
    bottle, cup = opened(table, shoot([BOTTLE, CUP]))
    table.take_filter(bottle, cup)
    np.testing.assert_allclose(table.mean(bottle), table.mean(cup))
    np.testing.assert_array_equal(table.points(bottle), table.points(cup))
    np.testing.assert_array_equal(bottle.extent, cup.extent)


def test_colour_evidence_decays_and_ties_go_alphabetically() -> None:
    assert best_colour({}) is None
    assert best_colour({"red": 1.0, "blue": 1.0}) == "blue"
    assert same_colour(None, "red") and same_colour("red", "red") and not same_colour("red", "blue")
