"""Pipeline step 1, validate: which of a frame's entities the map takes, under which label."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping

import msgspec

from shared.limits import MAX_ENTITIES
from shared.messages import Detections, Entity
from shared.vocabulary import STUFF_CLASSES, THING_CLASSES

log = logging.getLogger(__name__)

CAP_LOG_INTERVAL_NS = 60 * 10**9  # at most one line a minute of sensor time about frames over the cap

_THINGS = frozenset(THING_CLASSES)
_STUFF = frozenset(STUFF_CLASSES)


class LabelFilter:
    """Entities scored at least ``min_score``, under the deployment's ``label_map`` (detector label -> map
    label; an empty map label drops it). Floor and wall are background, never things. A label the shared
    vocabulary lacks (an open-vocabulary detector's "laptop") is mapped under its own name: counted in
    ``outside_vocabulary`` and logged once. Entities a label map drops are counted in ``dropped``.

    At most ``max_entities`` entities of a frame are mapped, the best scored: mapping costs time per entity,
    so one frame of the message limit's 512 entities would stall mapping for seconds. Those left out are
    counted in ``over_cap`` and logged at most once a minute (of the frames' stamps)."""

    def __init__(self, min_score: float, label_map: Mapping[str, str], max_entities: int = MAX_ENTITIES) -> None:
        self.min_score = min_score
        self.label_map = dict(label_map)
        self.max_entities = max_entities
        self.outside_vocabulary: Counter[str] = Counter()  # entities kept under a label the vocabulary lacks
        self.dropped: Counter[str] = Counter()  # entities the label map drops, by detector label
        self.over_cap = 0  # usable entities left out because their frame had more than max_entities
        self._cap_logged: tuple[int, int] | None = None  # (stamp_ns, over_cap) of the last line about it

    def usable(self, det: Detections) -> list[Entity]:
        """The entities the map takes, in the frame's order, relabelled where the label map says so."""
        out = self._labelled(det)
        if len(out) <= self.max_entities:
            return out
        best = sorted(range(len(out)), key=lambda i: -out[i].score)[: self.max_entities]
        self._count_over_cap(det, len(out))
        return [out[i] for i in sorted(best)]

    def _count_over_cap(self, det: Detections, usable: int) -> None:
        self.over_cap += usable - self.max_entities
        last = self._cap_logged
        if last is not None and det.stamp_ns - last[0] < CAP_LOG_INTERVAL_NS:
            return
        since = "" if last is None else f" ({self.over_cap - last[1]} left out since the last line)"
        log.warning(
            "frame %d has %d usable entities; the best scored %d are mapped (max_entities_per_frame)%s",
            det.seq, usable, self.max_entities, since,
        )  # fmt: skip
        self._cap_logged = (det.stamp_ns, self.over_cap)

    def _labelled(self, det: Detections) -> list[Entity]:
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
