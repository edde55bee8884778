"""Relations from one frame's geometry (on / inside / next to) between map-frame entities, merged with a model's."""

from __future__ import annotations

import msgspec
import numpy as np

from shared.messages import Entity, Relation


class GeometrySettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Rules of the per-frame geometric relations (map frame, z up, metres)."""

    enabled: bool = True
    on_tolerance_m: float = 0.08  # subject's bottom to object's top; one view's extents are rough
    next_to_m: float = 0.3  # gap between footprints
    score: float = 0.6  # the score a geometric relation is published with


def geometric_relations(entities: list[Entity], settings: GeometrySettings) -> list[Relation]:
    """``on``, ``inside`` and ``next to`` among ``entities`` from their centroids and extents (AABB sizes).

    - s on o: s's bottom within ``on_tolerance_m`` of o's top, s's centre over o's footprint, s's
      footprint smaller.
    - s inside o: s's centre inside o's box shrunk by the tolerance, s smaller in volume, not on.
    - s next to o, both directions: boxes overlapping in height, footprints within ``next_to_m``,
      neither on or inside the other.
    """
    n = len(entities)
    if n < 2:
        return []
    p = np.asarray([e.centroid for e in entities], dtype=np.float64)
    half = 0.5 * np.maximum(np.asarray([e.extent for e in entities], dtype=np.float64), 1e-3)
    d = p[:, None, :] - p[None, :, :]  # subject - object
    over = (np.abs(d[..., 0]) <= half[None, :, 0]) & (np.abs(d[..., 1]) <= half[None, :, 1])
    area = 4 * half[:, 0] * half[:, 1]
    volume = area * 2 * half[:, 2]
    bottom, top = p[:, 2] - half[:, 2], p[:, 2] + half[:, 2]
    tol = settings.on_tolerance_m
    on = over & (np.abs(bottom[:, None] - top[None, :]) <= tol) & (area[:, None] < area[None, :])
    shrunk = np.maximum(half - tol, 0.0)
    inside = np.all(np.abs(d) <= shrunk[None, :, :], axis=2) & (volume[:, None] < volume[None, :]) & ~on
    gap = np.maximum(np.abs(d[..., :2]) - (half[:, None, :2] + half[None, :, :2]), 0.0)
    z_overlap = np.abs(d[..., 2]) <= half[:, None, 2] + half[None, :, 2]
    linked = on | inside | on.T | inside.T
    near = z_overlap & (gap.max(axis=2) <= settings.next_to_m) & ~linked
    out = []
    for predicate, matrix in (("on", on), ("inside", inside), ("next to", near)):
        np.fill_diagonal(matrix, False)
        for s, o in zip(*np.nonzero(matrix), strict=True):
            out.append(Relation(subject=int(s), predicate=predicate, object=int(o), score=settings.score))
    return out


def merge_relations(model: list[Relation], geometry: list[Relation]) -> list[Relation]:
    """The model's relations, plus geometry's between pairs the model relates in neither direction:
    a trained relation head knows what it saw, geometry fills the silence."""
    pairs = {frozenset((r.subject, r.object)) for r in model}
    return [*model, *(r for r in geometry if frozenset((r.subject, r.object)) not in pairs)]
