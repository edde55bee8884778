"""Pipeline step 1, validate: which of a frame's entities the map takes, under which label."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping

import msgspec

from shared.messages import Detections, Entity
from shared.vocabulary import STUFF_CLASSES, THING_CLASSES

log = logging.getLogger(__name__)

_THINGS = frozenset(THING_CLASSES)
_STUFF = frozenset(STUFF_CLASSES)


class LabelFilter:
    """Entities scored at least ``min_score``, under the deployment's ``label_map`` (detector label -> map
    label; an empty map label drops it). Floor and wall are background, never things. A label the shared
    vocabulary lacks (an open-vocabulary detector's "laptop") is mapped under its own name: counted in
    ``outside_vocabulary`` and logged once. Entities a label map drops are counted in ``dropped``."""

    def __init__(self, min_score: float, label_map: Mapping[str, str]) -> None:
        self.min_score = min_score
        self.label_map = dict(label_map)
        self.outside_vocabulary: Counter[str] = Counter()  # entities kept under a label the vocabulary lacks
        self.dropped: Counter[str] = Counter()  # entities the label map drops, by detector label

    def usable(self, det: Detections) -> list[Entity]:
        """The entities the map takes, in the frame's order, relabelled where the label map says so."""
        out: list[Entity] = []
        for e in det.entities:
            if e.score < self.min_score or e.label in _STUFF:
                continue
            if e.label in _THINGS and e.label not in self.label_map:
                out.append(e)
                continue
            label = self.label_map.get(e.label, e.label)
            if not label:
                self.dropped[e.label] += 1
                continue
            if label not in _THINGS:
                if label not in self.outside_vocabulary:
                    log.info("mapping %r, a label outside the shared vocabulary, under its own name", label)
                self.outside_vocabulary[label] += 1
            out.append(e if label == e.label else msgspec.structs.replace(e, label=label))
        return out
