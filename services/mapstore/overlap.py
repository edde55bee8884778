"""When two tracks' boxes are one object: same-label overlap, a piece resting on another, a misread label (pure)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B = NDArray[np.bool_]

PART_HEIGHT_RATIO = 0.5  # a same-label box at most this tall relative to the other can be a piece of it
PART_GAP_M = 0.03  # ... when their boxes are at most this far apart vertically
PART_FOOTPRINT = 0.3  # ... and share this fraction of the smaller footprint


@dataclass(frozen=True)
class Boxes:
    """Axis-aligned boxes: ``centre`` and ``extent`` (n, 3) metres map frame, ``code`` (n,) label codes and
    ``slot`` (n,) distinct ids (a box never coincides with one of the same slot)."""

    centre: F64
    extent: F64
    code: I64
    slot: I64


def coincide(
    a: Boxes, b: Boxes, duplicate_overlap: float, misread_iou: float, same_label: bool = False, square: bool = False
) -> B:
    """``[i, j]``: whether boxes ``a[i]`` and ``b[j]`` are one object: of the same label when they share
    ``duplicate_overlap`` of the smaller box or one is a flat piece resting on the other's top or bottom over
    the same footprint (:func:`a_part`: a bottle's cap segmented apart), of another label at a 3D IoU of
    ``misread_iou`` (an apple in a bowl is not the bowl misread; not tested with ``same_label``).
    ``square``: ``b`` is ``a`` (all pairs of one set, found by a sweep instead of a dense test)."""
    lo_a, hi_a = a.centre - a.extent / 2, a.centre + a.extent / 2
    lo_b, hi_b = b.centre - b.extent / 2, b.centre + b.extent / 2
    ok = np.zeros((a.code.size, b.code.size), dtype=bool)
    # every test needs the footprints to overlap: find those few pairs first, test only them
    if square:
        i, j = overlapping_footprints(lo_a, hi_a)
    else:
        wx = np.minimum(hi_a[:, None, 0], hi_b[None, :, 0]) - np.maximum(lo_a[:, None, 0], lo_b[None, :, 0])
        wy = np.minimum(hi_a[:, None, 1], hi_b[None, :, 1]) - np.maximum(lo_a[:, None, 1], lo_b[None, :, 1])
        i, j = np.nonzero((wx > 0) & (wy > 0))
    same = a.code[i] == b.code[j]
    keep = (a.slot[i] != b.slot[j]) & (same if same_label else True)
    i, j, same = i[keep], j[keep], same[keep]
    if i.size == 0:
        return ok
    w = np.minimum(hi_a[i], hi_b[j]) - np.maximum(lo_a[i], lo_b[j])
    np.maximum(w, 0.0, out=w)
    both = w[:, 0] * w[:, 1] * w[:, 2]
    vol_a, vol_b = a.extent[i].prod(axis=1), b.extent[j].prod(axis=1)
    duplicate = (both > 0) & (both >= duplicate_overlap * np.minimum(vol_a, vol_b))
    misread = (both > 0) & (both >= misread_iou * (vol_a + vol_b - both))
    ok[i, j] = np.where(same, duplicate | a_part(lo_a[i], hi_a[i], lo_b[j], hi_b[j]), misread)
    return ok


def overlapping_footprints(lo: F64, hi: F64) -> tuple[I64, I64]:
    """Pairs ``(i, j)``, i ≠ j, of boxes (corners ``lo``, ``hi``, (n, 3)) whose x-y footprints overlap, both
    orders, row-major: the pairs ``(wx > 0) & (wy > 0)`` of a dense n × n test, found by a sweep along x
    (sorted by ``lo`` x, box a overlaps the later boxes whose ``lo`` x is below its ``hi`` x), so the cost
    grows with the boxes and their overlaps, not with n²."""
    order = np.argsort(lo[:, 0], kind="stable")
    lo_x, hi_x = lo[order, 0], hi[order, 0]
    end = np.searchsorted(lo_x, hi_x, side="left")  # the later boxes starting before this one ends
    span = np.maximum(end - np.arange(order.size) - 1, 0)
    a = np.repeat(np.arange(order.size), span)
    b = a + 1 + (np.arange(a.size) - np.repeat(np.cumsum(span) - span, span))
    a, b = order[a], order[b]
    wx = np.minimum(hi[a, 0], hi[b, 0]) - np.maximum(lo[a, 0], lo[b, 0])
    wy = np.minimum(hi[a, 1], hi[b, 1]) - np.maximum(lo[a, 1], lo[b, 1])
    keep = (wx > 0) & (wy > 0)
    i = np.concatenate([a[keep], b[keep]])
    j = np.concatenate([b[keep], a[keep]])
    first = np.lexsort((j, i))
    return i[first], j[first]


def a_part(lo_a: F64, hi_a: F64, lo_b: F64, hi_b: F64) -> B:
    """Whether one box looks like a piece of the other: much shorter, touching it vertically, over the same
    footprint (two stacked books of similar height are not). Boxes are ``[..., 3]`` corner arrays that
    broadcast against each other."""
    ha, hb = hi_a[..., 2] - lo_a[..., 2], hi_b[..., 2] - lo_b[..., 2]
    flat = np.minimum(ha, hb) <= PART_HEIGHT_RATIO * np.maximum(ha, hb)
    gap = np.maximum(np.maximum(lo_a[..., 2] - hi_b[..., 2], lo_b[..., 2] - hi_a[..., 2]), 0.0)
    wx = np.minimum(hi_a[..., 0], hi_b[..., 0]) - np.maximum(lo_a[..., 0], lo_b[..., 0])
    wy = np.minimum(hi_a[..., 1], hi_b[..., 1]) - np.maximum(lo_a[..., 1], lo_b[..., 1])
    area_a = (hi_a[..., 0] - lo_a[..., 0]) * (hi_a[..., 1] - lo_a[..., 1])
    area_b = (hi_b[..., 0] - lo_b[..., 0]) * (hi_b[..., 1] - lo_b[..., 1])
    footprint = (wx > 0) & (wy > 0) & (wx * wy >= PART_FOOTPRINT * np.minimum(area_a, area_b))
    return np.asarray(flat & (gap <= PART_GAP_M) & footprint)
