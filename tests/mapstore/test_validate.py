"""Step 1, validate: only thing classes above the score reach the map."""

from __future__ import annotations

from collections.abc import Callable

import msgspec

from services.mapstore.validate import usable_entities
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, CUP, TABLE


def test_things_above_the_score_are_kept_in_order(shoot: Callable[..., Detections]) -> None:
    det = shoot([TABLE, BOTTLE, CUP])
    assert [e.label for e in usable_entities(det, 0.3)] == ["table", "bottle", "cup"]


def test_low_scores_and_stuff_classes_are_left_out(shoot: Callable[..., Detections]) -> None:
    det = shoot([TABLE, BOTTLE, CUP])
    table, bottle, cup = det.entities
    det = msgspec.structs.replace(
        det,
        entities=[msgspec.structs.replace(table, label="floor"), msgspec.structs.replace(bottle, score=0.2), cup],
    )
    assert [e.label for e in usable_entities(det, 0.3)] == ["cup"]
