"""Pipeline step 1: which of a frame's entities the map takes (thing classes above the score)."""

from __future__ import annotations

from shared.messages import Detections, Entity
from shared.vocabulary import THING_CLASSES

_THINGS = frozenset(THING_CLASSES)


def usable_entities(det: Detections, min_score: float) -> list[Entity]:
    """The entities of thing classes scored at least ``min_score``, in the frame's order."""
    return [e for e in det.entities if e.label in _THINGS and e.score >= min_score]
