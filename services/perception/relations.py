"""Relations from one frame's geometry (on / inside / next to) between map-frame entities, merged with a model's."""

from __future__ import annotations

import msgspec
import numpy as np
from numpy.typing import NDArray

from shared.messages import Entity, Relation

F64 = NDArray[np.float64]


class GeometrySettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Rules of the per-frame geometric relations (map frame, z up, metres)."""

    enabled: bool = True
    on_tolerance_m: float = 0.08  # subject's bottom to object's top; one view's extents are rough
    next_to_m: float = 0.3  # gap between footprints
    score: float = 0.6  # the score a geometric relation is published with


def _boxes(entities: list[Entity]) -> tuple[F64, F64, F64]:
    """Per entity the (N, 3) low and high corners of its box and its (N, 3) centre, map frame.

    The box spans the 2nd to 98th percentile of the entity's surface sample, widened to hold its centroid
    (the centre pushed behind the visible face): a table's top is where its visible top surface is, not
    centroid + extent / 2, which a one-view estimate puts too high. Without a sample: centroid +- extent / 2.
    """
    lo, hi, centre = [], [], []
    for e in entities:
        c = np.asarray(e.centroid, dtype=np.float64)
        points = np.frombuffer(e.points, dtype="<f4").reshape(-1, 3).astype(np.float64)
        if len(points) >= 3:
            p_lo, p_hi = np.percentile(points, [2, 98], axis=0)
            lo.append(np.minimum(p_lo, c))
            hi.append(np.maximum(p_hi, c))
        else:
            half = 0.5 * np.maximum(np.asarray(e.extent, dtype=np.float64), 1e-3)
            lo.append(c - half)
            hi.append(c + half)
        centre.append(c)
    return np.asarray(lo), np.asarray(hi), np.asarray(centre)


def geometric_relations(entities: list[Entity], settings: GeometrySettings) -> list[Relation]:
    """``on``, ``inside`` and ``next to`` among ``entities`` from their boxes (see :func:`_boxes`).

    - s inside o: s's centre within o's footprint and between o's bottom and top (below the rim), s smaller.
    - s on o: s inside nothing, s's bottom within ``on_tolerance_m`` of o's top, s's centre over o's
      footprint (widened by the tolerance), s's footprint smaller.
    - Each s is inside or on one o at most, the smallest candidate: the bowl it lies in, not the table under it.
    - s next to o, both directions: bottoms at one level (within the tolerance), footprints within
      ``next_to_m``, neither on or inside the other.
    """
    n = len(entities)
    if n < 2:
        return []
    lo, hi, c = _boxes(entities)
    tol = settings.on_tolerance_m
    size = np.maximum(hi - lo, 1e-3)
    area = size[:, 0] * size[:, 1]
    volume = area * size[:, 2]

    # [s, o]: s's centre over o's footprint, widened by ``pad``
    def over(pad: float) -> NDArray[np.bool_]:
        inside_lo = c[:, None, :2] >= lo[None, :, :2] - pad
        inside_hi = c[:, None, :2] <= hi[None, :, :2] + pad
        out: NDArray[np.bool_] = np.all(inside_lo & inside_hi, axis=2)
        return out

    below_top = (c[:, None, 2] >= lo[None, :, 2]) & (c[:, None, 2] < hi[None, :, 2])
    inside = _smallest(over(0.0) & below_top & (volume[:, None] < volume[None, :]), volume)
    on = over(tol) & (np.abs(lo[:, None, 2] - hi[None, :, 2]) <= tol) & (area[:, None] < area[None, :])
    on = _smallest(on & ~inside.any(axis=1, keepdims=True), area)
    gap_xy = np.maximum(np.maximum(lo[:, None, :2] - hi[None, :, :2], lo[None, :, :2] - hi[:, None, :2]), 0.0)
    same_level = np.abs(lo[:, None, 2] - lo[None, :, 2]) <= tol
    linked = on | inside | on.T | inside.T
    near = same_level & (np.hypot(gap_xy[..., 0], gap_xy[..., 1]) <= settings.next_to_m) & ~linked
    out = []
    for predicate, matrix in (("on", on), ("inside", inside), ("next to", near)):
        np.fill_diagonal(matrix, False)
        for s, o in zip(*np.nonzero(matrix), strict=True):
            out.append(Relation(subject=int(s), predicate=predicate, object=int(o), score=settings.score))
    return out


def _smallest(candidates: NDArray[np.bool_], size: F64) -> NDArray[np.bool_]:
    """Keep in each row of an (N, N) candidate matrix only the column of the smallest ``size``."""
    best = np.where(candidates, size[None, :], np.inf).argmin(axis=1)
    out: NDArray[np.bool_] = candidates & (np.arange(len(size))[None, :] == best[:, None])
    return out


def merge_relations(model: list[Relation], geometry: list[Relation]) -> list[Relation]:
    """The model's relations, plus geometry's between pairs the model relates in neither direction:
    a trained relation head knows what it saw, geometry fills the silence."""
    pairs = {frozenset((r.subject, r.object)) for r in model}
    return [*model, *(r for r in geometry if frozenset((r.subject, r.object)) not in pairs)]
