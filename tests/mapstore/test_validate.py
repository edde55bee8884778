"""Step 1, validate: entities above the score reach the map under their own or the deployment's label."""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np

from services.mapstore.core import MapCore
from services.mapstore.settings import CoreSettings
from services.mapstore.synthetic import Box
from services.mapstore.validate import LabelFilter
from shared.messages import Detections, Room
from tests.mapstore.conftest import BOTTLE, CUP, TABLE

LAPTOP = Box("laptop", "laptop", (1.8, 1.8, 0.82), (0.33, 0.23, 0.03), "grey")
CAN = Box("can", "can", (2.4, 2.1, 0.86), (0.066, 0.066, 0.12), "red")


def relabel(det: Detections, *labels: str) -> Detections:
    return msgspec.structs.replace(
        det, entities=[msgspec.structs.replace(e, label=x) for e, x in zip(det.entities, labels, strict=True)]
    )


def test_things_above_the_score_are_kept_in_order(shoot: Callable[..., Detections]) -> None:
    det = shoot([TABLE, BOTTLE, CUP])
    assert [e.label for e in LabelFilter(0.3, {}).usable(det)] == ["table", "bottle", "cup"]


def test_low_scores_and_stuff_classes_are_left_out(shoot: Callable[..., Detections]) -> None:
    det = shoot([TABLE, BOTTLE, CUP])
    table, bottle, cup = det.entities
    det = msgspec.structs.replace(
        det,
        entities=[msgspec.structs.replace(table, label="floor"), msgspec.structs.replace(bottle, score=0.2), cup],
    )
    labels = LabelFilter(0.3, {})
    assert [e.label for e in labels.usable(det)] == ["cup"]
    assert labels.outside_vocabulary == {} and labels.dropped == {}


def test_a_label_outside_the_vocabulary_is_kept_under_its_name_and_counted(shoot: Callable[..., Detections]) -> None:
    labels = LabelFilter(0.3, {})
    for _ in range(2):
        kept = labels.usable(relabel(shoot([TABLE, BOTTLE]), "table", "laptop"))
        assert [e.label for e in kept] == ["table", "laptop"]
    assert labels.outside_vocabulary == {"laptop": 2} and labels.dropped == {}


def test_the_label_map_renames_or_drops_and_counts_what_it_drops(shoot: Callable[..., Detections]) -> None:
    labels = LabelFilter(0.3, {"can": "bottle", "laptop": "", "cup": "mug"})
    det = relabel(shoot([TABLE, BOTTLE, CUP]), "can", "laptop", "cup")
    assert [e.label for e in labels.usable(det)] == ["bottle", "mug"]
    assert labels.dropped == {"laptop": 1} and labels.outside_vocabulary == {}


def test_an_unknown_object_becomes_a_map_object_of_its_label(
    rooms: list[Room], rng: np.random.Generator, shoot: Callable[..., Detections]
) -> None:
    """A laptop and a can (not in the shared vocabulary) are mapped, one object each, beside the table."""
    core = MapCore(rooms, CoreSettings(), rng)
    for k in range(4):
        core.apply_detections(shoot([TABLE, LAPTOP, CAN], stamp_ns=k * 200_000_000))
    objs = {o.label: o for o in core.snapshot().objects}
    assert sorted(objs) == ["can", "laptop", "table"]
    assert np.linalg.norm(np.asarray(objs["laptop"].position) - LAPTOP.centre) < 0.05
    assert objs["can"].id == "can-1" and core.labels.outside_vocabulary == {"laptop": 4, "can": 4}
    dropped = MapCore(rooms, CoreSettings(label_map={"laptop": ""}), rng)
    for k in range(4):
        dropped.apply_detections(shoot([TABLE, LAPTOP, CAN], stamp_ns=k * 200_000_000))
    assert sorted(o.label for o in dropped.snapshot().objects) == ["can", "table"]
    assert dropped.labels.dropped == {"laptop": 4}
