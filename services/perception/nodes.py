"""Node construction: a 2D scene graph plus depth and pose -> map-frame Entities and Relations (pure numpy).

The paper's steps, made robust: each mask is eroded (edges bleed onto the background), depth outliers
are rejected around the median (a mask that spills onto a wall behind the object), the remaining
pixels are back-projected through the camera and ``T_map_camera``, and the visible surface is pushed
back along the viewing ray by half the object's depth, so the centroid estimates the object's centre,
not its front face; the depth seen just beyond the mask's outline bounds how far back the object reaches.
A distance filter drops far objects; relations survive only between kept entities.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import msgspec
import numpy as np
from numpy.typing import NDArray

from services.perception.postprocess import SceneGraph
from shared.camera import CameraInfo
from shared.geometry import backproject, min_pool_depth, transform_points
from shared.masks import encode_mask
from shared.messages import DepthCoarse, Entity, Relation
from shared.vocabulary import COLOURS

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


class NodeSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Thresholds of node construction (units in the names)."""

    max_range_m: float = 4.0  # distance filter: camera to centroid
    min_range_m: float = 0.2
    erode_px: int = 2  # erosion radius at camera resolution before reading depth
    min_depth_pixels: int = 12  # fewer valid depth readings than this: the entity is dropped
    outlier_mad: float = 3.0  # depth readings beyond median ± k·1.4826·MAD (at least outlier_floor_m) are outliers
    outlier_floor_m: float = 0.04
    max_points: int = 256
    max_samples: int = 3000  # depth pixels per entity used for the centroid and extent
    relation_score: float = 0.3  # relations below this probability are dropped
    depth_coarse_factor: int = 8
    outline_gap_px: int = 3  # the background ring starts this far outside the mask (mask edges bleed)...
    outline_ring_px: int = 8  # ...and ends this far outside it


@dataclass(frozen=True)
class Frame:
    """One decoded RGB-D frame: (H, W, 3) uint8 RGB, (H, W) float32 metres with NaN = no reading."""

    rgb: NDArray[np.uint8]
    depth_m: F32
    camera: CameraInfo
    T_map_camera: F64


@dataclass
class NodeStats:
    """Why entities were dropped in one frame (the service adds them to its metrics)."""

    too_far: int = 0
    no_depth: int = 0
    stuff: int = 0


def build_nodes(
    graph: SceneGraph, frame: Frame, settings: NodeSettings
) -> tuple[list[Entity], list[Relation], NodeStats]:
    """Lift the things of ``graph`` (masks at any resolution) into map-frame entities.

    Entity indices are renumbered densely; relations refer to the new indices.
    """
    h, w = frame.depth_m.shape
    stats = NodeStats()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * settings.erode_px + 1, 2 * settings.erode_px + 1))
    entities: list[Entity] = []
    new_index: dict[int, int] = {}
    for i, sg in enumerate(graph.entities):
        if not sg.isthing:
            stats.stuff += 1
            continue
        crop = _full_res_crop(sg.mask, h, w)
        if crop is None:
            stats.no_depth += 1
            continue
        (y0, y1, x0, x1), mask_crop = crop
        core = cv2.erode(mask_crop.astype(np.uint8), kernel).astype(bool)
        if core.sum() < settings.min_depth_pixels:
            core = mask_crop
        node = _lift(core, mask_crop, (y0, x0), frame, settings)
        if node is None:
            stats.no_depth += 1
            continue
        centroid, extent, points, distance = node
        if not settings.min_range_m <= distance <= settings.max_range_m:
            stats.too_far += 1
            continue
        ys, xs = np.nonzero(mask_crop)
        full = np.zeros((h, w), dtype=bool)
        full[y0:y1, x0:x1] = mask_crop
        new_index[i] = len(entities)
        entities.append(
            Entity(
                index=len(entities),
                label=sg.label,
                score=float(np.clip(sg.score, 0.0, 1.0)),
                mask=encode_mask(full),
                bbox=[x0 + int(xs.min()), y0 + int(ys.min()), x0 + int(xs.max()) + 1, y0 + int(ys.max()) + 1],
                centroid=[float(c) for c in centroid],
                extent=[float(e) for e in extent],
                points=points.astype("<f4").tobytes(),
                attributes={"colour": colour_name(frame.rgb[y0:y1, x0:x1][core])},
            )
        )
    relations = [
        Relation(subject=new_index[r.subject_idx], predicate=r.predicate, object=new_index[r.object_idx], score=r.score)
        for r in graph.relations
        if r.subject_idx in new_index
        and r.object_idx in new_index
        and r.subject_idx != r.object_idx
        and r.score >= settings.relation_score
    ]
    return entities, relations, stats


def depth_coarse(depth_m: F32, factor: int) -> DepthCoarse:
    pooled = min_pool_depth(depth_m, factor)
    return DepthCoarse(
        factor=factor, width=pooled.shape[1], height=pooled.shape[0], data=pooled.astype("<f2").tobytes()
    )


def _full_res_crop(
    mask: NDArray[np.bool_], h: int, w: int
) -> tuple[tuple[int, int, int, int], NDArray[np.bool_]] | None:
    """The mask's bounding box at camera resolution (y0, y1, x0, x1) and the mask upsampled inside it.

    Works on the box only: upsampling and eroding whole 640x480 masks per entity would cost more
    than the inference.
    """
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return None
    sy, sx = h / mask.shape[0], w / mask.shape[1]
    my0, my1, mx0, mx1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    y0, y1 = round(my0 * sy), min(h, round(my1 * sy))
    x0, x1 = round(mx0 * sx), min(w, round(mx1 * sx))
    small = mask[my0:my1, mx0:mx1].astype(np.uint8)
    if (y1 - y0, x1 - x0) == small.shape:
        return (y0, y1, x0, x1), small.astype(bool)
    up = cv2.resize(small, (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST)
    return (y0, y1, x0, x1), up.astype(bool)


def _lift(
    core: NDArray[np.bool_], mask: NDArray[np.bool_], origin: tuple[int, int], frame: Frame, s: NodeSettings
) -> tuple[F64, F64, F32, float] | None:
    """Robust centroid, extent, surface sample (map frame) and camera distance, or None without depth.

    ``core`` (the eroded mask) and ``mask`` are crops of the image whose top-left pixel is ``origin`` (y, x).
    """
    y0, x0 = origin
    vs, us = np.nonzero(core)
    z = frame.depth_m[vs + y0, us + x0]
    valid = np.isfinite(z)
    if valid.sum() < s.min_depth_pixels:
        return None
    u, v, z = us[valid] + x0, vs[valid] + y0, z[valid]
    if len(z) > s.max_samples:  # an even subsample: the statistics below need thousands, not 10^5, pixels
        pick = np.linspace(0, len(z) - 1, s.max_samples).astype(np.int64)
        u, v, z = u[pick], v[pick], z[pick]
    med = float(np.median(z))
    mad = float(np.median(np.abs(z - med))) * 1.4826
    keep = np.abs(z - med) <= max(s.outlier_mad * mad, s.outlier_floor_m)
    if keep.sum() < s.min_depth_pixels:
        return None
    p_cam = backproject(frame.camera, u[keep], v[keep], z[keep])
    # Visible surface -> centre: push back along the mean viewing ray by half the object's depth,
    # taken as its width across the view (bottles, cups and boxes are about as deep as they are wide),
    # but the centre stays in front of the middle between the nearest visible point and the background
    # seen past the outline: a counter or shelf against a wall is as deep as the gap to the wall, not as
    # deep as it is wide.
    lo, hi = np.percentile(p_cam, [2, 98], axis=0)
    width_across = float(hi[0] - lo[0])
    surface = np.median(p_cam, axis=0)
    ray = surface / max(float(np.linalg.norm(surface)), 1e-9)
    along_m = p_cam @ ray
    near_m, far_m = np.percentile(along_m, [2, 98])
    behind_m = _background_along_ray(mask, origin, frame, ray, float(far_m) + s.outlier_floor_m, s)
    push_m = min(0.5 * width_across, max(0.0, 0.5 * (float(near_m) + behind_m) - float(surface @ ray)))
    centre_cam = surface + ray * push_m
    T = frame.T_map_camera
    centroid = transform_points(T, centre_cam[None, :])[0]
    p_map = transform_points(T, p_cam)
    # The extent keeps the width-as-depth prior: the map associates large objects by extent overlap, and
    # extents cut to the gap behind the object make it lose the office's window desk and chair.
    back_map = transform_points(T, p_cam + ray * width_across)  # the hidden far side, for the extent
    both = np.concatenate([p_map, back_map])
    lo_m, hi_m = np.percentile(both, [2, 98], axis=0)
    extent = np.maximum(hi_m - lo_m, 0.01)
    step = max(1, len(p_map) // s.max_points)
    points = p_map[::step][: s.max_points].astype(np.float32)
    return centroid, extent, points, float(np.linalg.norm(centre_cam))


def _background_along_ray(
    mask: NDArray[np.bool_], origin: tuple[int, int], frame: Frame, ray: F64, beyond_m: float, s: NodeSettings
) -> float:
    """Median distance along ``ray`` (camera frame, m) of what a ring just outside the mask shows
    farther than ``beyond_m``: the background behind the object; infinity when the ring shows none.
    """
    h, w = frame.depth_m.shape
    pad = s.outline_ring_px
    y0, x0 = origin
    ya, xa = max(0, y0 - pad), max(0, x0 - pad)
    yb, xb = min(h, y0 + mask.shape[0] + pad), min(w, x0 + mask.shape[1] + pad)
    window = np.zeros((yb - ya, xb - xa), dtype=np.uint8)
    window[y0 - ya : y0 - ya + mask.shape[0], x0 - xa : x0 - xa + mask.shape[1]] = mask
    outer = cv2.dilate(window, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1, 2 * pad + 1)))
    gap = s.outline_gap_px
    inner = cv2.dilate(window, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * gap + 1, 2 * gap + 1)))
    vs, us = np.nonzero(outer.astype(bool) & ~inner.astype(bool))
    z = frame.depth_m[vs + ya, us + xa]
    valid = np.isfinite(z)
    if valid.sum() < s.min_depth_pixels:
        return float("inf")
    u, v = (us[valid] + xa).astype(np.float64), (vs[valid] + ya).astype(np.float64)
    along_m = backproject(frame.camera, u, v, z[valid]) @ ray
    behind = along_m[along_m > beyond_m]
    if len(behind) < s.min_depth_pixels:
        return float("inf")
    return float(np.median(behind))


# Hue bins (OpenCV hue 0..180) of the chromatic colour names, checked in order.
_HUES = (("red", 0, 8), ("orange", 8, 20), ("yellow", 20, 35), ("green", 35, 85), ("blue", 85, 130),
         ("purple", 130, 150), ("pink", 150, 170), ("red", 170, 181))  # fmt: skip


def colour_name(pixels: NDArray[np.uint8]) -> str:
    """Name of the dominant colour of (N, 3) RGB pixels, robust to shading.

    Each pixel votes: dark -> black, unsaturated -> white or grey, else by hue, with dark oranges
    and reds as brown. Shading changes value more than hue, so a shaded blue bottle stays blue.
    """
    if len(pixels) == 0:
        return "grey"
    if len(pixels) > 4000:
        pixels = pixels[:: len(pixels) // 4000]
    hsv = cv2.cvtColor(pixels.reshape(-1, 1, 3).astype(np.uint8), cv2.COLOR_RGB2HSV).reshape(-1, 3)
    hue, sat, val = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    code = _HUE_CODE[hue]  # chromatic name by hue
    chromatic = (sat >= 60) & (val >= 50)
    code = np.where(chromatic & (hue < 20) & (val < 150), _CODE["brown"], code)
    code = np.where(
        chromatic, code, np.where(val < 50, _CODE["black"], np.where(val >= 190, _CODE["white"], _CODE["grey"]))
    )
    return COLOURS[int(np.argmax(np.bincount(code, minlength=len(COLOURS))))]


_CODE = {name: i for i, name in enumerate(COLOURS)}
_HUE_CODE = np.zeros(256, dtype=np.int64)
for _name, _lo, _hi in _HUES:
    _HUE_CODE[_lo:_hi] = _CODE[_name]
