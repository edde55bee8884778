"""Detector class names -> the project vocabulary, from a small TOML label map (COCO's is shipped)."""

from __future__ import annotations

import dataclasses
import enum
import logging
import tomllib
from dataclasses import dataclass
from pathlib import Path

from services.perception.postprocess import SceneGraph, SGEntity, SGRelation
from shared.config import ConfigError
from shared.vocabulary import CLASSES

log = logging.getLogger(__name__)

COCO_LABEL_MAP = Path(__file__).resolve().parent / "labelmaps" / "coco.toml"


class UnmappedLabels(enum.StrEnum):
    """What becomes of a detector class that is neither in the label map nor in the vocabulary."""

    DROP = "drop"  # the entity is dropped (counted)
    KEEP = "keep"  # the entity goes on under the detector's own class name


@dataclass(frozen=True)
class LabelMap:
    """``names`` maps detector class names to labels; a name in ``vocabulary`` maps to itself."""

    names: dict[str, str]
    unmapped: UnmappedLabels
    vocabulary: frozenset[str] = frozenset(CLASSES)

    @classmethod
    def load(cls, path: Path | None, unmapped: UnmappedLabels) -> LabelMap:
        """Read a ``[labels]`` table of "detector name" = "label" (None: the shipped COCO map).

        Raises ConfigError naming the file and what is wrong with it.
        """
        path = COCO_LABEL_MAP if path is None else Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ConfigError(f"label map {path}: {e}") from e
        table = data.get("labels")
        if not isinstance(table, dict) or set(data) != {"labels"}:
            raise ConfigError(f"label map {path} must hold one [labels] table, has {sorted(data)}")
        bad = {k: v for k, v in table.items() if not isinstance(v, str) or not v.strip()}
        if bad:
            raise ConfigError(f"label map {path}: labels must be non-empty strings, got {bad}")
        outside = sorted({v for v in table.values() if v not in CLASSES})
        if outside:
            log.info("label map %s names labels outside the vocabulary: %s", path, outside)
        return cls(dict(table), unmapped)

    def label(self, name: str) -> str | None:
        """The label of detector class ``name``, or None when it is unmapped and unmapped names drop."""
        if name in self.names:
            return self.names[name]
        if name in self.vocabulary or self.unmapped is UnmappedLabels.KEEP:
            return name
        return None

    def apply(self, graph: SceneGraph) -> tuple[SceneGraph, int]:
        """``graph`` with entities relabelled, unmapped ones dropped with their relations; returns the count dropped."""
        entities: list[SGEntity] = []
        new_index: dict[int, int] = {}
        for i, entity in enumerate(graph.entities):
            label = self.label(entity.label)
            if label is None:
                continue
            new_index[i] = len(entities)
            entities.append(entity if label == entity.label else dataclasses.replace(entity, label=label))
        relations = [
            SGRelation(new_index[r.subject_idx], r.predicate, new_index[r.object_idx], r.score)
            for r in graph.relations
            if r.subject_idx in new_index and r.object_idx in new_index
        ]
        return SceneGraph(entities, relations), len(graph.entities) - len(entities)
