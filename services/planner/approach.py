"""Approach poses: where the base stands to act on something, inside its room and clear of furniture (pure)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shared.geometry import points_in_polygon

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Pose2:
    """A base pose in the map frame: x, y in metres, yaw in radians about z."""

    x: float
    y: float
    yaw: float


def segment_distances(points: F64, polygon: Sequence[Sequence[float]]) -> F64:
    """Distance of each (N, 2) point to the nearest edge of a closed polygon, metres; shape (N,)."""
    a = np.asarray(polygon, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    ab = b - a  # (E, 2)
    ap = points[:, None, :] - a[None, :, :]  # (N, E, 2)
    denom = np.maximum((ab**2).sum(axis=1), 1e-12)
    t = np.clip((ap * ab[None]).sum(axis=2) / denom[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    d: F64 = np.sqrt(((points[:, None, :] - closest) ** 2).sum(axis=2)).min(axis=1)
    return d


def free_mask(
    points: F64, polygon: Sequence[Sequence[float]] | None, boxes: F64, clearance_m: float
) -> NDArray[np.bool_]:
    """Which (N, 2) points are inside ``polygon`` at least ``clearance_m`` from its walls and outside
    every (M, 4) box ``[xmin, ymin, xmax, ymax]`` inflated by ``clearance_m``."""
    ok = np.ones(len(points), dtype=bool)
    if polygon is not None and len(polygon) >= 3:
        ok &= points_in_polygon(points, polygon) & (segment_distances(points, polygon) >= clearance_m)
    if len(boxes):
        lo = boxes[None, :, :2] - clearance_m
        hi = boxes[None, :, 2:] + clearance_m
        inside = ((points[:, None, :] > lo) & (points[:, None, :] < hi)).all(axis=2)
        ok &= ~np.any(inside, axis=1)
    return ok


# Rendered probe (a cup on the seat, the camera 1.4 m high, 0.6 m beyond the footprint): a chair's back
# rest hides it from straight behind and from 45 degrees off (26 of 836 pixels), not from the sides.
SEAT_MIN_COS = -0.3  # up to 107 degrees from the front
SHELF_MIN_COS = 0.5  # within 60 degrees of the front: from the sides only panels are seen


@dataclass(frozen=True)
class Facing:
    """The side a piece of furniture can be seen into from. World files put the back of a seat (chair,
    sofa, bed) and the closed side of a shelf on local +y, so the front is local -y. A viewpoint in
    direction d from the furniture's centre sees what stands on it when d · ``front`` >= ``min_cos``:
    a seat from anywhere but behind its back rest, a shelf only from the front (its side panels hide
    the boards)."""

    furniture: str
    footprint: F64  # (4, 2) map-frame corners
    front: tuple[float, float]  # unit vector, map frame
    min_cos: float

    @staticmethod
    def of(furniture_id: str, label: str, footprint: F64, yaw: float) -> Facing | None:
        """The facing of furniture with a back (seats and shelves), None for the rest."""
        min_cos = SEAT_MIN_COS if label in ("chair", "sofa", "bed") else SHELF_MIN_COS if label == "shelf" else None
        if min_cos is None:
            return None
        return Facing(furniture_id, footprint, (math.sin(yaw), -math.cos(yaw)), min_cos)


def approach_pose(
    target_xy: Sequence[float],
    half_size_xy: Sequence[float],
    standoff_m: float,
    max_standoff_m: float,
    polygon: Sequence[Sequence[float]] | None,
    boxes: F64,
    clearance_m: float,
    prefer_xy: Sequence[float] | None = None,
    n_angles: int = 48,
    avoid_xy: Sequence[Sequence[float]] = (),
    avoid_radius_m: float = 0.3,
    facing: Facing | None = None,
) -> Pose2 | None:
    """The best free base pose facing ``target_xy`` at ``standoff_m`` (up to ``max_standoff_m``)
    beyond the target's axis-aligned footprint (``half_size_xy``, zero for a small object).

    Cost: how far the standoff is from the preferred one, then distance from ``prefer_xy``
    (the robot's position) so the robot does not walk around a table for nothing. Candidates within
    ``avoid_radius_m`` of an ``avoid_xy`` point (a pose that already failed) are refused, and so are
    those outside ``facing``'s sector (behind a chair's back rest). None when no candidate is free.
    """
    cx, cy = float(target_xy[0]), float(target_xy[1])
    hx, hy = float(half_size_xy[0]), float(half_size_xy[1])
    theta = np.linspace(-math.pi, math.pi, n_angles, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    # distance from the centre to the footprint's edge along each ray (0 for a point target)
    exit_r = np.minimum(hx / np.maximum(np.abs(c), 1e-9), hy / np.maximum(np.abs(s), 1e-9))
    low = max(0.3, standoff_m - 0.15) if hx == 0 and hy == 0 else standoff_m
    offsets = np.unique(np.append(np.arange(low, max_standoff_m, 0.05), max_standoff_m))  # the limit itself too
    r = exit_r[None, :] + offsets[:, None]  # (S, A)
    pts = np.stack([cx + r * c[None], cy + r * s[None]], axis=-1).reshape(-1, 2)
    cost = np.repeat(np.abs(offsets - standoff_m), n_angles)
    if prefer_xy is not None:
        cost = cost + 0.1 * np.hypot(pts[:, 0] - prefer_xy[0], pts[:, 1] - prefer_xy[1])
    ok = free_mask(pts, polygon, boxes, clearance_m)
    for ax, ay in avoid_xy:
        ok &= np.hypot(pts[:, 0] - ax, pts[:, 1] - ay) > avoid_radius_m
    if facing is not None:
        ok &= np.tile(c * facing.front[0] + s * facing.front[1] >= facing.min_cos, len(offsets))
    if not ok.any():
        return None
    i = int(np.argmin(np.where(ok, cost, np.inf)))
    x, y = float(pts[i, 0]), float(pts[i, 1])
    return Pose2(x, y, math.atan2(cy - y, cx - x))


def free_point_near(
    xy: Sequence[float], polygon: Sequence[Sequence[float]], boxes: F64, clearance_m: float, step_m: float = 0.1
) -> tuple[float, float] | None:
    """The free point of the polygon nearest ``xy`` on a ``step_m`` grid (a room's "centre" to drive to)."""
    poly = np.asarray(polygon, dtype=np.float64)
    xs = np.arange(poly[:, 0].min(), poly[:, 0].max() + 1e-9, step_m)
    ys = np.arange(poly[:, 1].min(), poly[:, 1].max() + 1e-9, step_m)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    ok = free_mask(pts, polygon, boxes, clearance_m)
    if not ok.any():
        return None
    d = np.where(ok, np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]), np.inf)
    i = int(np.argmin(d))
    return float(pts[i, 0]), float(pts[i, 1])


def polygon_centroid(polygon: Sequence[Sequence[float]]) -> tuple[float, float]:
    """Area centroid of a simple polygon (vertex mean when degenerate)."""
    p = np.asarray(polygon, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    if abs(area) < 1e-9:
        return float(x.mean()), float(y.mean())
    return float(((x + x1) * cross).sum() / (6 * area)), float(((y + y1) * cross).sum() / (6 * area))
