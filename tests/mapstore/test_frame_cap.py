"""Step 1's frame cap: at most max_entities_per_frame entities of a frame are mapped, the best scored."""

from __future__ import annotations

from collections.abc import Callable

import msgspec

from services.mapstore.validate import LabelFilter
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, CUP, TABLE


def scored(det: Detections, *scores: float) -> Detections:
    entities = [msgspec.structs.replace(e, score=s) for e, s in zip(det.entities, scores, strict=True)]
    return msgspec.structs.replace(det, entities=entities)


def test_the_best_scored_entities_are_kept_in_the_frames_order_and_the_rest_counted(
    shoot: Callable[..., Detections],
) -> None:
    labels = LabelFilter(0.3, {}, max_entities=2)
    det = scored(shoot([TABLE, BOTTLE, CUP]), 0.6, 0.5, 0.9)
    assert [e.label for e in labels.usable(det)] == ["table", "cup"]
    assert labels.over_cap == 1
    # entities below min_score or dropped by the label map do not take a place under the cap
    det = scored(shoot([TABLE, BOTTLE, CUP]), 0.2, 0.5, 0.9)
    assert [e.label for e in labels.usable(det)] == ["bottle", "cup"]
    assert labels.over_cap == 1


def test_without_a_cap_every_usable_entity_is_mapped(shoot: Callable[..., Detections]) -> None:
    labels = LabelFilter(0.3, {})
    assert len(labels.usable(shoot([TABLE, BOTTLE, CUP]))) == 3 and labels.over_cap == 0
