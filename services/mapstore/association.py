"""Track-to-detection association: predicted masks from stored 3D points, IoU matrix, Hungarian (pure).

The paper warps the previous mask by the camera motion (M'_{t-1} = ΔT·M_{t-1}); here each track's stored
map-frame surface points are projected through the current ``T_camera_map``, which is the same warp done
in 3D and also works for tracks last seen many frames ago. Masks are compared on a coarse grid of
``factor``-pixel cells (the grid of the frame's ``depth_coarse``): a detection mask is sampled at cell
centres, a predicted mask is the union of splatted projected points.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from shared.camera import CameraInfo
from shared.messages import RLEMask

F64 = NDArray[np.float64]
B = NDArray[np.bool_]
I64 = NDArray[np.int64]

MAX_SPLAT_HALF_CELLS = 2
_UNASSIGNABLE = 1e6


@dataclass(frozen=True)
class Grid:
    """Coarse image grid: cell (r, c) covers pixels [r·factor, (r+1)·factor) × [c·factor, (c+1)·factor)."""

    rows: int
    cols: int
    factor: int

    @property
    def cells(self) -> int:
        return self.rows * self.cols

    @classmethod
    def for_camera(cls, camera: CameraInfo, factor: int) -> Grid:
        return cls(rows=camera.height // factor, cols=camera.width // factor, factor=factor)


@functools.lru_cache(maxsize=16)
def _samples(grid: Grid, width: int) -> I64:
    """Flat pixel index of every cell centre, row-major (cached: one camera, one grid)."""
    half = grid.factor // 2
    r = np.arange(grid.rows) * grid.factor + half
    c = np.arange(grid.cols) * grid.factor + half
    out: I64 = (r[:, None] * width + c[None, :]).ravel()
    out.setflags(write=False)
    return out


def rle_to_grid(rle: RLEMask, grid: Grid) -> B:
    """Sample a run-length mask (image size) at the centre pixel of every grid cell; (cells,) bool.

    Binary search of the sample pixels in the run boundaries: no full-size decode.
    """
    samples = _samples(grid, rle.width)
    ends = np.cumsum(np.asarray(rle.counts, dtype=np.int64))
    run = np.searchsorted(ends, samples, side="right")
    out: B = (run % 2) == 1
    return out


@dataclass(frozen=True)
class SparseMasks:
    """M masks on a grid as the list of their cells: ``owner`` (ascending) and ``cell`` per entry, cells
    ascending within a mask; ``area`` (M,) cells per mask."""

    owner: I64
    cell: I64
    area: I64

    @classmethod
    def from_dense(cls, masks: B) -> SparseMasks:
        owner, cell = np.nonzero(masks)
        return cls(owner, cell, np.count_nonzero(masks, axis=1).astype(np.int64))

    def dense(self, cells: int) -> B:
        out = np.zeros((self.area.size, cells), dtype=bool)
        out[self.owner, self.cell] = True
        return out


def rles_to_cells(rles: Sequence[RLEMask], grid: Grid) -> SparseMasks:
    """:func:`rle_to_grid` of several same-size masks at once, as the cells each covers.

    The masks' runs are laid end to end (mask i's pixels offset by i·H·W; every mask starts with a run of
    zeros, so its odd runs are the ones). Each run of ones covers the sorted cell-centre samples between
    two binary searches: the cost grows with the number of runs and covered cells, not with masks × cells.
    """
    m = len(rles)
    if not m:
        empty = np.zeros(0, dtype=np.int64)
        return SparseMasks(empty, empty, empty)
    size = rles[0].height * rles[0].width
    if any(r.height * r.width != size or r.width != rles[0].width for r in rles):
        raise ValueError("masks of one frame must all have the image size")
    samples = _samples(grid, rles[0].width)
    lens = np.fromiter((len(r.counts) for r in rles), dtype=np.int64, count=m)
    counts = np.fromiter(itertools.chain.from_iterable(r.counts for r in rles), dtype=np.int64, count=int(lens.sum()))
    ends = np.cumsum(counts)
    owner = np.repeat(np.arange(m), lens)
    ones = ((np.arange(counts.size) - (np.cumsum(lens) - lens)[owner]) % 2) == 1
    mask_of = owner[ones]
    run_end = ends[ones] - mask_of * size  # pixel after the run, in its own mask
    first = np.searchsorted(samples, run_end - counts[ones])
    span = np.searchsorted(samples, run_end) - first  # samples [first, first + span) lie in the run
    at = np.repeat(np.cumsum(span) - span, span)
    cell = np.repeat(first, span) + (np.arange(at.size) - at)
    return SparseMasks(np.repeat(mask_of, span), cell, np.bincount(mask_of, weights=span, minlength=m).astype(np.int64))


def rles_to_grid(rles: Sequence[RLEMask], grid: Grid) -> B:
    """:func:`rle_to_grid` of several same-size masks at once: (M, cells) bool (:func:`rles_to_cells`)."""
    return rles_to_cells(rles, grid).dense(grid.cells)


@dataclass(frozen=True)
class TrackPoints:
    """The stored surface points of T tracks, flat: ``points`` (P, 3) map frame, ``owner`` (P,) the row of
    each point's track."""

    points: F64
    owner: I64
    tracks: int

    @classmethod
    def padded(cls, points: F64, valid: B) -> TrackPoints:
        """From (T, K, 3) points of which ``valid`` (T, K) are real."""
        return cls(points[valid], np.nonzero(valid)[0], points.shape[0])


def project_points(camera: CameraInfo, T_camera_map: F64, points: F64) -> tuple[F64, F64, F64]:
    """Project (..., 3) map-frame points; returns pixel u, v and camera depth z, each shaped (...)."""
    p = points @ T_camera_map[:3, :3].T + T_camera_map[:3, 3]
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(z > 1e-6, z, np.nan)
        u = camera.fx * p[..., 0] / safe + camera.cx
        v = camera.fy * p[..., 1] / safe + camera.cy
    return u, v, z


def predicted_masks(camera: CameraInfo, T_camera_map: F64, points: TrackPoints, grid: Grid, splat_radius_m: float) -> B:
    """Rasterise each track's points into (T, cells) bool masks.

    Each point covers a square of cells whose half-width is its world radius projected at its depth
    (at most ``MAX_SPLAT_HALF_CELLS``), so a sparse sample still fills the silhouette.
    """
    out = np.zeros((points.tracks, grid.cells), dtype=bool)
    if points.owner.size == 0:
        return out
    t_idx = points.owner
    uu, vv, zz = project_points(camera, T_camera_map, points.points)
    ok = np.isfinite(uu) & np.isfinite(vv) & (zz > 1e-6)
    if not ok.all():
        t_idx, uu, vv, zz = t_idx[ok], uu[ok], vv[ok], zz[ok]
    if t_idx.size == 0:
        return out
    col = np.floor(uu / grid.factor).astype(np.int64)
    row = np.floor(vv / grid.factor).astype(np.int64)
    half = np.clip(np.ceil(camera.fx * splat_radius_m / zz / grid.factor - 0.5), 0, MAX_SPLAT_HALF_CELLS).astype(
        np.int64
    )
    one = half == 0  # most far points cover one cell: set it directly
    sel = one & (row >= 0) & (row < grid.rows) & (col >= 0) & (col < grid.cols)
    out.reshape(-1)[(t_idx[sel] * grid.rows + row[sel]) * grid.cols + col[sel]] = True
    if not one.all():
        out |= _squares(t_idx, row, col, half, points.tracks, grid).reshape(points.tracks, -1)
    return out


def _squares(t_idx: I64, row: I64, col: I64, half: I64, tracks: int, grid: Grid) -> B:
    """(T, rows, cols): the squares of half-width ``half`` ≥ 1 around the points' cells, clipped to the grid.

    Per half-width, the points' cells are set on a grid padded by ``MAX_SPLAT_HALF_CELLS`` (a point just
    outside still reaches in), then dilated along rows and along columns (a square is separable): a few
    whole-image ORs instead of (2h + 1)² writes per point.
    """
    pad = MAX_SPLAT_HALF_CELLS
    rows, cols = grid.rows + 2 * pad, grid.cols + 2 * pad
    near = (row >= -pad) & (row < grid.rows + pad) & (col >= -pad) & (col < grid.cols + pad)
    out = np.zeros((tracks, rows, cols), dtype=bool)
    for h in range(1, pad + 1):
        sel = near & (half == h)
        if not sel.any():
            continue
        seed = np.zeros((tracks, rows, cols), dtype=bool)
        seed.reshape(-1)[(t_idx[sel] * rows + row[sel] + pad) * cols + col[sel] + pad] = True
        tall = seed.copy()
        for d in range(1, h + 1):
            tall[:, d:] |= seed[:, :-d]
            tall[:, :-d] |= seed[:, d:]
        out |= tall
        for d in range(1, h + 1):
            out[:, :, d:] |= tall[:, :, :-d]
            out[:, :, :-d] |= tall[:, :, d:]
    return out[:, pad : pad + grid.rows, pad : pad + grid.cols]


def mask_areas(masks: B) -> I64:
    """Cells per row of (T, cells) bool masks (a uint8 reduce to int32: half the time of ``count_nonzero(axis=1)``)."""
    out: I64 = np.add.reduce(masks.view(np.uint8), axis=1, dtype=np.int32).astype(np.int64)
    return out


def iou_matrix(pred: B, det: B | SparseMasks) -> F64:
    """IoU of every predicted mask (T, cells) with every detection mask (M, cells, or their cells); (T, M)."""
    if not isinstance(det, SparseMasks):
        det = SparseMasks.from_dense(det)
    m = det.area.size
    out: F64 = np.zeros((pred.shape[0], m))
    area = mask_areas(pred)
    rows = np.flatnonzero(area)  # tracks out of view predict nothing: skip them
    if rows.size == 0 or m == 0:
        return out
    a = pred[rows]
    # Gather each detection's cells instead of a float matmul: masks are sparse, and BLAS threads
    # contend badly on a loaded 2-core machine.
    inter = np.zeros((rows.size, m))
    full = np.flatnonzero(det.area)
    if full.size:
        starts = np.searchsorted(det.owner, full)  # where each detection's cells begin
        inter[:, full] = np.add.reduceat(a.view(np.uint8)[:, det.cell], starts, axis=1, dtype=np.int32)
    union = area[rows, None] + det.area[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        out[rows] = np.where(union > 0, inter / union, 0.0)
    return out


@dataclass(frozen=True)
class AssociationParams:
    iou_min: float  # λ_IoU
    tiny_mask_cells: int
    tiny_gate_m: float
    max_distance_m: float


def associate(
    iou: F64,
    same_label: B,
    distance_m: F64,
    pred_area: I64,
    det_area: I64,
    params: AssociationParams,
    bonus: F64 | None = None,
) -> list[tuple[int, int]]:
    """Hungarian assignment of tracks (rows) to detections (columns); returns accepted (track, detection) pairs.

    A pair is admissible when the labels agree, the 3D centroid distance is within ``max_distance_m`` and
    either IoU > λ_IoU or the distance is within ``tiny_gate_m`` (the 3D gate, which is what decides for
    tiny masks). Among admissible pairs the assignment maximises the summed score: the IoU, or the
    nearness 1 − d/gate (scaled by λ_IoU unless a mask is tiny, so overlap wins over mere proximity),
    plus a ``bonus`` per track (T,) or pair (T, M) (confirmed tracks win ties against tentative ones).
    """
    if iou.size == 0:
        return []
    tiny = (pred_area[:, None] < params.tiny_mask_cells) | (det_area[None, :] < params.tiny_mask_cells)
    close = distance_m <= params.max_distance_m
    by_iou = iou > params.iou_min
    near = distance_m <= params.tiny_gate_m
    admissible = same_label & close & (by_iou | near)
    if not admissible.any():
        return []
    # Near in 3D admits any pair (stale points, tiny masks); for large masks it scores below λ_IoU.
    nearness = np.clip(1.0 - distance_m / params.tiny_gate_m, 0.0, 1.0)
    score = np.maximum(iou, nearness * np.where(tiny, 1.0, params.iou_min))
    if bonus is not None:
        score = score + (bonus[:, None] if bonus.ndim == 1 else bonus)
    cost = np.where(admissible, -score, _UNASSIGNABLE)
    rows, cols = linear_sum_assignment(cost)
    keep = admissible[rows, cols]
    return [(int(r), int(c)) for r, c in zip(rows[keep], cols[keep], strict=True)]
