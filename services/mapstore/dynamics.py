"""Missing-object reasoning: should a track have been seen in this frame, and its existence log-odds (pure).

A track is *expected visible* when its centroid projects inside the image (less a margin), lies within
the depth range, and at least ``min_unoccluded_fraction`` of its projected surface points are not behind
the frame's min-pooled coarse depth by more than a margin (half the object's largest extent plus
``occlusion_margin_m``, so its own far side does not count as occluded). Cells without a depth reading
say nothing. An expected-visible track without a detection loses existence; an occluded one does not.
Its place is *seen empty* when the depth lies beyond that margin behind ``empty_fraction`` of its points:
the camera sees through where it should be.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.mapstore.association import Grid, TrackPoints, project_points
from shared.camera import CameraInfo
from shared.messages import DepthCoarse

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


def coarse_depth(dc: DepthCoarse) -> NDArray[np.float32]:
    """The Detections' min-pooled depth as a (height, width) float32 array in metres, 0 = no reading."""
    out: NDArray[np.float32] = np.frombuffer(dc.data, dtype="<f2").reshape(dc.height, dc.width).astype(np.float32)
    return out


@dataclass(frozen=True)
class VisibilityParams:
    min_range_m: float
    max_range_m: float
    image_margin_px: float
    occlusion_margin_m: float
    min_unoccluded_fraction: float
    min_apparent_fraction: float = 0.0  # an object smaller than this share of the image width is not expected seen
    empty_fraction: float = 0.4  # share of surface points with depth seen beyond them: the place is seen empty


@dataclass(frozen=True)
class Visibility:
    """Per track (aligned with the input rows)."""

    in_view: B  # centroid in the image margin and depth range
    visible: B  # in view and not occluded: a miss here is evidence of absence
    occluded: B  # in view but hidden behind nearer depth (or no depth reading)
    empty: B  # visible, and the depth seen through where it should be: its place is empty, whatever the detector


def in_view(
    camera: CameraInfo,
    T_camera_map: F64,
    centroids: F64,
    extent_max_m: F64,
    params: VisibilityParams,
    min_apparent: F64 | float | None = None,
) -> B:
    """Tracks whose centroid (T, 3), map frame, projects inside the image margin, within the depth range,
    and large enough there to be detected (``extent_max_m`` (T,); ``min_apparent`` as in
    :func:`expected_visibility`)."""
    floor = params.min_apparent_fraction if min_apparent is None else min_apparent
    u, v, z = project_points(camera, T_camera_map, centroids)
    m = params.image_margin_px
    with np.errstate(invalid="ignore"):
        out: B = (
            np.isfinite(u)
            & (u >= m)
            & (u < camera.width - m)
            & (v >= m)
            & (v < camera.height - m)
            & (z >= params.min_range_m)
            & (z <= params.max_range_m)
            & (camera.fx * extent_max_m >= floor * camera.width * z)
        )
    return out


def expected_visibility(
    camera: CameraInfo,
    T_camera_map: F64,
    centroids: F64,
    points: TrackPoints,
    extent_max_m: F64,
    depth: NDArray[np.float32],
    grid: Grid,
    params: VisibilityParams,
    min_apparent: F64 | float | None = None,
) -> Visibility:
    """Visibility of tracks with centroids (T, 3) and surface points ``points``, map frame.

    ``depth`` is the coarse depth (rows, cols) on ``grid``; ``extent_max_m`` (T,) the largest extent;
    ``min_apparent`` (T,) or scalar replaces ``params.min_apparent_fraction``.
    """
    T = centroids.shape[0]
    if T == 0:
        empty = np.zeros(0, dtype=bool)
        return Visibility(empty, empty, empty, empty)
    view = in_view(camera, T_camera_map, centroids, extent_max_m, params, min_apparent)
    look = view[points.owner]  # a track out of view is not visible whatever its points: skip them
    owner = points.owner[look]
    pu, pv, pz = project_points(camera, T_camera_map, points.points[look])
    with np.errstate(invalid="ignore"):
        col = np.floor(pu / grid.factor)
        row = np.floor(pv / grid.factor)
        inside = np.isfinite(col) & (col >= 0) & (col < grid.cols) & (row >= 0) & (row < grid.rows)
    ci = np.where(inside, col, 0).astype(np.int64)
    ri = np.where(inside, row, 0).astype(np.int64)
    observed = depth[ri, ci].astype(np.float64)
    known = inside & (observed > 0)
    margin = params.occlusion_margin_m + 0.5 * extent_max_m[owner]
    unoccluded = known & (pz <= observed + margin)
    n_known = np.bincount(owner[known], minlength=T)
    share = np.maximum(n_known, 1)
    frac = np.where(n_known > 0, np.bincount(owner[unoccluded], minlength=T) / share, 0.0)
    visible = view & (n_known > 0) & (frac >= params.min_unoccluded_fraction)
    # An object there but not detected shows its own surface at its points' depth; gone, the camera sees
    # past them (min-pooled depth can only hide that, never fake it)
    through = np.bincount(owner[known & (observed > pz + margin)], minlength=T) / share
    empty = visible & (through >= params.empty_fraction)
    return Visibility(in_view=view, visible=visible, occluded=view & ~visible, empty=empty)


def update_logodds(logodds: F64, hit: B, miss: B, hit_step: float, miss_step: float | F64, max_logodds: float) -> F64:
    """Existence log-odds after one frame: +hit_step where detected, −miss_step (scalar or per track) where a
    counted miss."""
    out: F64 = np.minimum(logodds + hit_step * hit - miss_step * (miss & ~hit), max_logodds)
    return out


def apparent_fraction(camera: CameraInfo, depth_m: F64, extent_max_m: F64) -> F64:
    """Largest extent (m) as a share of the image width at camera depth ``depth_m`` (m); 0 behind the camera."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out: F64 = np.where(depth_m > 1e-6, camera.fx * extent_max_m / (camera.width * depth_m), 0.0)
    return out


def miss_weight(apparent: F64, min_fraction: float, full_fraction: float) -> F64:
    """Weight of a miss, 0..1: the expected detection probability relative to a large object, rising linearly
    from ``min_fraction`` of apparent size (never expected seen) to ``full_fraction`` (seen as well as any)."""
    if full_fraction <= min_fraction:
        return np.ones_like(apparent)
    out: F64 = np.clip((apparent - min_fraction) / (full_fraction - min_fraction), 0.0, 1.0)
    return out


def probability(logodds: F64 | float) -> F64:
    """Logistic of the log-odds."""
    out: F64 = 1.0 / (1.0 + np.exp(-np.asarray(logodds, dtype=np.float64)))
    return out
