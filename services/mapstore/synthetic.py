"""Synthetic Detections from boxes through a pinhole camera, and the Table-1 centroid noise (tests, benchmarks).

No simulator needed: each object is an axis-aligned box; the renderer ray-casts every pixel against the
boxes (and optional unlabelled occluders, e.g. a person) over a constant-depth background, so masks,
bboxes, visible surface points and the min-pooled ``depth_coarse`` agree the way perception's output does.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from shared.camera import CameraInfo
from shared.geometry import min_pool_depth, pose_to_list
from shared.masks import encode_mask
from shared.messages import DepthCoarse, Detections, Entity, Relation

F64 = NDArray[np.float64]

# The paper's Table 1: one object at (0.67, 0.10, 0.95) m; raw centroid |bias| and error std per axis.
TABLE1_TRUE = (0.67, 0.10, 0.95)
TABLE1_RAW_BIAS = (0.07, -0.18, -0.02)
TABLE1_RAW_STD = (0.35, 0.24, 0.03)


@dataclass(frozen=True)
class BleedNoise:
    """Heavy-tailed, partly one-sided centroid error: a Gaussian inlier core plus mask-bleed outliers.

    With probability ``p_bleed`` the mask bleeds onto the background or a neighbour and the centroid is
    displaced by N(bleed_mean, diag(bleed_std)²); otherwise the error is N(0, diag(inlier_std)²).
    :meth:`table1` solves the moments so that the raw error has the paper's no-filter bias and std.
    """

    inlier_std: tuple[float, float, float] = (0.02, 0.02, 0.01)
    p_bleed: float = 0.4
    bleed_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bleed_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inlier_per_m2: float = 0.0  # inlier std grows by this times depth² (m⁻¹)

    @classmethod
    def table1(
        cls,
        p_bleed: float = 0.4,
        inlier_std: tuple[float, float, float] = (0.02, 0.02, 0.01),
        bias: Sequence[float] = TABLE1_RAW_BIAS,
        std: Sequence[float] = TABLE1_RAW_STD,
    ) -> BleedNoise:
        """Mixture whose mean is ``bias`` and std ``std`` per axis: m = b/p, s² = (σ² − σ_in² − p(1−p)m²)/p."""
        b, sd, si = np.asarray(bias), np.asarray(std), np.asarray(inlier_std)
        m = b / p_bleed
        var = (sd**2 - si**2 - p_bleed * (1 - p_bleed) * m**2) / p_bleed
        if np.any(var < 0):
            raise ValueError(f"p_bleed={p_bleed} cannot give bias {list(b)} with std {list(sd)}")
        return cls(
            inlier_std=(float(si[0]), float(si[1]), float(si[2])),
            p_bleed=p_bleed,
            bleed_mean=(float(m[0]), float(m[1]), float(m[2])),
            bleed_std=(float(np.sqrt(var[0])), float(np.sqrt(var[1])), float(np.sqrt(var[2]))),
        )

    def sample(self, rng: np.random.Generator, n: int, depth_m: float = 0.0) -> F64:
        """(n, 3) errors in metres for measurements taken at camera depth ``depth_m``."""
        inlier = np.asarray(self.inlier_std) + self.inlier_per_m2 * depth_m * depth_m
        e: F64 = rng.standard_normal((n, 3)) * inlier
        bleed = rng.random(n) < self.p_bleed
        k = int(bleed.sum())
        e[bleed] += np.asarray(self.bleed_mean) + rng.standard_normal((k, 3)) * np.asarray(self.bleed_std)
        return e


@dataclass(frozen=True)
class Box:
    """A labelled axis-aligned box in the map frame (centre and size in metres); label None = occluder."""

    id: str
    label: str | None
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    colour: str = "red"


def look_at(eye: Sequence[float], target: Sequence[float]) -> F64:
    """T_map_camera of an OpenCV-optical camera at ``eye`` looking at ``target`` (map z up)."""
    e, t = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = t - e
    z /= np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, e
    return T


def default_camera(width: int = 320, height: int = 240) -> CameraInfo:
    f = 0.82 * width  # about 63° horizontal field of view
    return CameraInfo(width=width, height=height, fx=f, fy=f, cx=width / 2.0, cy=height / 2.0)


@dataclass
class Renderer:
    """Renders Detections of boxes seen from a camera pose; all randomness from the given rng."""

    camera: CameraInfo = field(default_factory=default_camera)
    factor: int = 8
    background_depth_m: float = 6.0
    points_per_entity: int = 64
    min_area_px: int = 12
    robot: str = "r1"

    def _in_frustum(self, boxes: Sequence[Box], T_map_camera: F64) -> NDArray[np.int64]:
        """Indices of boxes whose corners' image bounding box meets the image (cheap culling before ray casting)."""
        if not boxes:
            return np.zeros(0, dtype=np.int64)
        cam = self.camera
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        c = np.asarray([b.centre for b in boxes], dtype=np.float64)
        h = 0.5 * np.asarray([b.size for b in boxes], dtype=np.float64)
        corners = c[:, None, :] + signs[None] * h[:, None, :]  # (B, 8, 3)
        R, t = T_map_camera[:3, :3], T_map_camera[:3, 3]
        p = (corners - t) @ R  # camera frame
        z = p[..., 2]
        zc = np.maximum(z, 1e-3)
        u = cam.fx * p[..., 0] / zc + cam.cx
        v = cam.fy * p[..., 1] / zc + cam.cy
        behind = z <= 0.05
        # a box straddling the image plane is kept (its projection is unbounded)
        meets = (u.max(axis=1) >= 0) & (u.min(axis=1) < cam.width) & (v.max(axis=1) >= 0) & (v.min(axis=1) < cam.height)
        keep = (z.max(axis=1) > 0.05) & (z.min(axis=1) < self.background_depth_m) & (meets | behind.any(axis=1))
        return np.flatnonzero(keep).astype(np.int64)

    def render(
        self,
        boxes: Sequence[Box],
        T_map_camera: F64,
        rng: np.random.Generator,
        *,
        seq: int = 0,
        stamp_ns: int = 0,
        noise: Callable[[np.random.Generator, float], F64] | None = None,
        p_detect: float = 1.0,
        relations: Sequence[tuple[str, str, str, float]] = (),
    ) -> Detections:
        """One frame: ray-cast masks, noisy centroids (``noise(rng, depth_m)`` gives a (3,) error), coarse depth.

        ``relations`` are (subject box id, predicate, object box id, score), reported when both are detected.
        """
        cam = self.camera
        W, H = cam.width, cam.height
        u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        rays_cam = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
        rays = rays_cam @ T_map_camera[:3, :3].T  # map frame, unit camera-z: the ray parameter is depth
        eye = T_map_camera[:3, 3]
        depth_flat = np.full(H * W, self.background_depth_m)
        owner_flat = np.full(H * W, -1, dtype=np.int64)
        order = self._in_frustum(boxes, T_map_camera)
        if order.size:
            lo = np.asarray([np.asarray(boxes[i].centre) - 0.5 * np.asarray(boxes[i].size) for i in order])
            hi = np.asarray([np.asarray(boxes[i].centre) + 0.5 * np.asarray(boxes[i].size) for i in order])
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / rays  # (P, 3)
                t0 = (lo[:, None, :] - eye) * inv[None]  # (B, P, 3) slab entry/exit per axis
                t1 = (hi[:, None, :] - eye) * inv[None]
            t_near = np.nanmax(np.minimum(t0, t1), axis=2)
            t_far = np.nanmin(np.maximum(t0, t1), axis=2)
            hit = (t_near <= t_far) & (t_far > 0.05)
            t_hit = np.where(hit, np.maximum(t_near, 0.05), np.inf)
            nearest = np.argmin(t_hit, axis=0)
            best = t_hit[nearest, np.arange(H * W)]
            front = best < depth_flat
            depth_flat = np.where(front, best, depth_flat)
            owner_flat = np.where(front, order[nearest], -1)
        depth = depth_flat.reshape(H, W).astype(np.float32)
        owner = owner_flat.reshape(H, W)
        entities: list[Entity] = []
        index_of: dict[str, int] = {}
        for i, b in enumerate(boxes):
            if b.label is None:
                continue
            mask = owner == i
            area = int(mask.sum())
            if area < self.min_area_px or rng.random() >= p_detect:
                continue
            ys, xs = np.nonzero(mask)
            depth_c = float((np.asarray(b.centre) - eye) @ T_map_camera[:3, 2])
            err = noise(rng, depth_c) if noise is not None else np.zeros(3)
            centroid = np.asarray(b.centre) + err
            pick = rng.choice(area, size=min(area, self.points_per_entity), replace=False)
            flat = ys[pick] * W + xs[pick]
            pts = eye + rays[flat] * depth_flat[flat][:, None] + err  # the visible surface, shifted like the centroid
            idx = len(entities)
            index_of[b.id] = idx
            entities.append(
                Entity(
                    index=idx,
                    label=b.label,
                    score=0.9,
                    mask=encode_mask(mask),
                    bbox=[int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                    centroid=[float(v) for v in centroid],
                    extent=[float(v) for v in b.size],
                    points=pts.astype("<f4").tobytes(),
                    attributes={"colour": b.colour},
                )
            )
        rels = [
            Relation(subject=index_of[s], predicate=p, object=index_of[o], score=score)
            for s, p, o, score in relations
            if s in index_of and o in index_of
        ]
        pooled = min_pool_depth(depth, self.factor)
        return Detections(
            robot=self.robot,
            seq=seq,
            stamp_ns=stamp_ns,
            camera=cam,
            T_map_camera=pose_to_list(T_map_camera),
            model="synthetic",
            entities=entities,
            relations=rels,
            timings_ms={},
            depth_coarse=DepthCoarse(
                factor=self.factor,
                width=pooled.shape[1],
                height=pooled.shape[0],
                data=pooled.astype("<f2").tobytes(),
            ),
        )
