"""RGB-D renderer: vectorised ray casting of boxes, cylinders, spheres, wall quads and the floor.

Rays leave a pinhole camera (OpenCV optical frame: x right, y down, z forward) through pixel
centres at integer coordinates; a ray's parameter is the camera-frame depth z, so the z-buffer
is the depth image. Each primitive is intersected only inside its projected bounding rectangle,
walls first, and a primitive that lies behind everything already drawn in its rectangle is
skipped, so a frame costs roughly the visible pixels, not pixels times primitives.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from services.robotsim.scene import FLOOR_ID, Scene, Texture
from services.robotsim.shapes import Kind
from shared.geometry import check_transform
from shared.messages import CameraInfo

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
U8 = NDArray[np.uint8]
U16 = NDArray[np.uint16]

_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if np.abs(_SIGNS[a] - _SIGNS[b]).sum() == 2])


@dataclass(frozen=True)
class SensorModel:
    """A Kinect-like RGB-D sensor; every probability is per pixel.

    Depth noise σ(z) = a + b (z - 0.4)² metres (Nguyen, Izadi and Lovell 2012), readings outside
    [min_range_m, max_range_m] are missing, as are many pixels on depth edges and on dark surfaces.
    """

    depth_sigma_a_m: float = 0.0012
    depth_sigma_b_per_m: float = 0.0019
    min_range_m: float = 0.35
    max_range_m: float = 8.0
    edge_threshold_m: float = 0.04  # a neighbour this much nearer or farther makes an edge
    edge_dropout: float = 0.6
    dark_luminance: float = 0.1  # albedo luminance below which IR returns are weak
    dark_dropout: float = 0.5
    speckle_dropout: float = 0.002
    rgb_sigma: float = 2.5  # 0..255
    motion_blur_px: float = 0.0  # horizontal blur length; the simulator sets it from the head's yaw rate


@dataclass(frozen=True)
class Render:
    """One rendered view. ``depth_m`` is the sensor's (NaN = no reading); ``depth_true_m`` is exact."""

    rgb: U8  # (H, W, 3)
    depth_m: F32  # (H, W) metres, camera z
    instance: U16  # (H, W) segment id, 0 = nothing (background)
    depth_true_m: F32  # (H, W) exact camera z, NaN where no surface
    normal: F32  # (H, W, 3) map-frame surface normal (0 where no surface)


class Renderer:
    """Draws scenes through one camera; reusable across frames and scenes (not thread-safe)."""

    def __init__(self, camera: CameraInfo, sensor: SensorModel | None = None, near_m: float = 0.05) -> None:
        self.camera = camera
        self.sensor = sensor or SensorModel()
        self.near_m = near_m
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        self._rays = np.stack(
            [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1
        )  # (H, W, 3) camera frame, z = 1

    def render(
        self,
        scene: Scene,
        T_map_camera: NDArray[np.floating],
        *,
        noise: bool = False,
        rng: np.random.Generator | None = None,
        sensor: SensorModel | None = None,
    ) -> Render:
        """Ray-cast ``scene`` from camera pose ``T_map_camera`` (4x4, map frame); blocks ~0.05 s at 640x480.

        With ``noise`` the sensor model (``sensor`` or the renderer's) is applied, drawing from ``rng``.
        """
        T = check_transform(T_map_camera, "T_map_camera")
        R, origin = T[:3, :3], T[:3, 3]
        cam = self.camera
        H, W = cam.height, cam.width
        D = (self._rays @ R.T).astype(np.float32)
        Dx, Dy, Dz = (np.ascontiguousarray(D[..., i]) for i in range(3))

        zbuf = np.full((H, W), np.inf, dtype=np.float32)
        segbuf = np.zeros((H, W), dtype=np.uint16)
        primbuf = np.full((H, W), -1, dtype=np.int32)
        nbuf = np.zeros((H, W, 3), dtype=np.float32)
        texbuf = np.ones((H, W), dtype=np.float32)
        floor_rgb = self._floor(scene, origin, Dx, Dy, Dz, zbuf, segbuf, nbuf)

        rects, zmin = self._rectangles(scene, R, origin)
        order = np.lexsort((zmin, ~scene.occluder))
        for i in order:
            x0, y0, x1, y1 = rects[i]
            if x1 <= x0 or y1 <= y0:
                continue
            zs = zbuf[y0:y1, x0:x1]
            if zmin[i] > zs.max():
                continue
            t, n, tex = self._intersect(scene, int(i), origin, Dx[y0:y1, x0:x1], Dy[y0:y1, x0:x1], Dz[y0:y1, x0:x1])
            closer = t < zs
            if not closer.any():
                continue
            np.copyto(zs, t, where=closer)
            np.copyto(segbuf[y0:y1, x0:x1], scene.segment[i], where=closer)
            np.copyto(primbuf[y0:y1, x0:x1], np.int32(i), where=closer)
            np.copyto(nbuf[y0:y1, x0:x1], n, where=closer[..., None])
            np.copyto(texbuf[y0:y1, x0:x1], tex, where=closer)

        hit = np.isfinite(zbuf)
        albedo = np.where((primbuf >= 0)[..., None], scene.albedo[np.maximum(primbuf, 0)], floor_rgb)
        albedo *= texbuf[..., None]
        light = scene.lighting
        to_light = -np.asarray(light.direction, dtype=np.float32)
        to_light /= np.linalg.norm(to_light)
        lambert = light.ambient + light.diffuse * np.maximum(nbuf @ to_light, 0.0)
        shaded = albedo * lambert[..., None] * np.asarray(light.tint, dtype=np.float32)
        rgbf = np.where(hit[..., None], shaded, np.asarray(light.background, dtype=np.float32)) * 255.0
        depth_true = np.where(hit, zbuf, np.float32(np.nan)).astype(np.float32)

        if not noise:
            rgb = np.clip(rgbf + 0.5, 0, 255).astype(np.uint8)
            return Render(rgb, depth_true.copy(), segbuf, depth_true, nbuf)
        if rng is None:
            raise ValueError("noise=True needs an rng")
        model = sensor or self.sensor
        depth = self._noisy_depth(model, depth_true, segbuf, albedo, rng)
        rgbf += rng.standard_normal(rgbf.shape, dtype=np.float32) * np.float32(model.rgb_sigma)
        rgb = np.clip(rgbf + 0.5, 0, 255).astype(np.uint8)
        if model.motion_blur_px >= 1.0:
            k = round(model.motion_blur_px)
            kernel = np.full((1, k), 1.0 / k, dtype=np.float32)
            rgb = cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        return Render(rgb, depth, segbuf, depth_true, nbuf)

    # -- floor
    def _floor(self, scene: Scene, o: F64, Dx: F32, Dy: F32, Dz: F32, zbuf: F32, segbuf: U16, nbuf: F32) -> F32:
        """Intersect every ray with the plane z = 0 inside the rooms; returns per-pixel floor albedo."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32(-o[2]) / Dz
        ok = (Dz < 0) & (t > self.near_m) & (t < 1e3)
        px = np.float32(o[0]) + t * Dx
        py = np.float32(o[1]) + t * Dy
        gy, gx = scene.floor_rgb.shape[:2]
        ix = np.floor((px - scene.floor_origin[0]) / scene.floor_res_m)
        iy = np.floor((py - scene.floor_origin[1]) / scene.floor_res_m)
        ok &= (ix >= 0) & (ix < gx) & (iy >= 0) & (iy < gy)
        ixi = np.where(ok, ix, 0).astype(np.intp)
        iyi = np.where(ok, iy, 0).astype(np.intp)
        rgb = scene.floor_rgb[iyi, ixi]
        ok &= np.isfinite(rgb[..., 0])
        zbuf[ok] = t[ok]
        segbuf[ok] = FLOOR_ID
        nbuf[ok, 2] = 1.0
        return np.where(ok[..., None], rgb, np.float32(0.0)).astype(np.float32)

    # -- culling
    def _rectangles(self, scene: Scene, R: F64, o: F64) -> tuple[NDArray[np.intp], F64]:
        """Each primitive's pixel rectangle (x0, y0, x1, y1), clipped to the image, and nearest depth."""
        cam = self.camera
        n = scene.size
        if n == 0:
            return np.zeros((0, 4), dtype=np.intp), np.zeros(0)
        c, s = np.cos(scene.yaw), np.sin(scene.yaw)
        local = _SIGNS[None, :, :] * scene.half[:, None, :]  # (N, 8, 3)
        rotates = scene.kind == Kind.BOX
        rotates |= scene.kind == Kind.QUAD
        cc = np.where(rotates, c, 1.0)[:, None]
        ss = np.where(rotates, s, 0.0)[:, None]
        wx = cc * local[..., 0] - ss * local[..., 1]
        wy = ss * local[..., 0] + cc * local[..., 1]
        corners = scene.centre[:, None, :] + np.stack([wx, wy, local[..., 2]], -1)
        p = (corners - o) @ R  # camera frame (N, 8, 3)
        near = self.near_m
        a, b = p[:, _EDGES[:, 0]], p[:, _EDGES[:, 1]]
        crosses = (a[..., 2] - near) * (b[..., 2] - near) < 0
        dz = np.where(crosses, b[..., 2] - a[..., 2], 1.0)
        q = a + ((near - a[..., 2]) / dz)[..., None] * (b - a)
        pts = np.concatenate([p, q], axis=1)
        valid = np.concatenate([p[..., 2] >= near, crosses], axis=1)
        z = np.where(valid, np.maximum(pts[..., 2], near), np.inf)
        zs = np.where(valid, z, 1.0)
        u = cam.fx * pts[..., 0] / zs + cam.cx
        v = cam.fy * pts[..., 1] / zs + cam.cy
        big = 1e9
        u0 = np.where(valid, u, big).min(1)
        u1 = np.where(valid, u, -big).max(1)
        v0 = np.where(valid, v, big).min(1)
        v1 = np.where(valid, v, -big).max(1)
        x0 = np.clip(np.floor(u0), 0, cam.width)
        x1 = np.clip(np.floor(u1) + 2, 0, cam.width)
        y0 = np.clip(np.floor(v0), 0, cam.height)
        y1 = np.clip(np.floor(v1) + 2, 0, cam.height)
        rects = np.stack([x0, y0, x1, y1], 1).astype(np.intp)
        rects[~valid.any(1)] = 0
        return rects, z.min(1)

    # -- intersection
    def _intersect(self, scene: Scene, i: int, o: F64, dx: F32, dy: F32, dz: F32) -> tuple[F32, F32, F32]:
        """Depth (inf = miss), map-frame normal (h, w, 3) and texture factor of primitive i on a ray window."""
        kind = int(scene.kind[i])
        cx, cy, cz = scene.centre[i]
        hx, hy, hz = (np.float32(v) for v in scene.half[i])
        yaw = float(scene.yaw[i]) if kind in (Kind.BOX, Kind.QUAD) else 0.0
        c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
        rx, ry = o[0] - cx, o[1] - cy
        ox, oy, oz = np.float32(c * rx + s * ry), np.float32(-s * rx + c * ry), np.float32(o[2] - cz)
        lx = c * dx + s * dy
        ly = -s * dx + c * dy
        lz = dz
        near = np.float32(self.near_m)
        inf = np.float32(np.inf)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if kind == Kind.BOX:
                ix, iy, iz = 1.0 / lx, 1.0 / ly, 1.0 / lz
                ax, bx = (-hx - ox) * ix, (hx - ox) * ix
                ay, by = (-hy - oy) * iy, (hy - oy) * iy
                az, bz = (-hz - oz) * iz, (hz - oz) * iz
                nx_, ny_, nz_ = np.minimum(ax, bx), np.minimum(ay, by), np.minimum(az, bz)
                tmin = np.maximum(np.maximum(nx_, ny_), nz_)
                tmax = np.minimum(np.minimum(np.maximum(ax, bx), np.maximum(ay, by)), np.maximum(az, bz))
                ok = (tmax >= tmin) & (tmin > near)
                t = np.where(ok, tmin, inf)
                on_x = tmin == nx_
                on_y = (tmin == ny_) & ~on_x
                on_z = ~on_x & ~on_y
                nlx = np.where(on_x, -np.sign(lx), 0.0)
                nly = np.where(on_y, -np.sign(ly), 0.0)
                nlz = np.where(on_z, -np.sign(lz), 0.0)
            elif kind == Kind.QUAD:
                t = -oy / ly
                hx_ = ox + t * lx
                hz_ = oz + t * lz
                ok = (t > near) & (np.abs(hx_) <= hx) & (np.abs(hz_) <= hz)
                t = np.where(ok, t, inf)
                nlx = np.zeros_like(t)
                nly = -np.sign(ly)
                nlz = nlx
            elif kind == Kind.CYLINDER:
                a = lx * lx + ly * ly
                b = 2.0 * (ox * lx + oy * ly)
                cc = ox * ox + oy * oy - hx * hx
                disc = b * b - 4.0 * a * cc
                ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
                side = (disc >= 0) & (ts > near) & (np.abs(oz + ts * lz) <= hz)
                tcap = np.where(lz < 0, (hz - oz) / lz, (-hz - oz) / lz)
                capx, capy = ox + tcap * lx, oy + tcap * ly
                cap = (tcap > near) & (capx * capx + capy * capy <= hx * hx)
                t = np.minimum(np.where(side, ts, inf), np.where(cap, tcap, inf))
                use_side = side & (t == ts)
                px, py = ox + t * lx, oy + t * ly
                nlx = np.where(use_side, px / hx, 0.0)
                nly = np.where(use_side, py / hx, 0.0)
                nlz = np.where(use_side, 0.0, -np.sign(lz))
            else:  # sphere
                b = 2.0 * (ox * lx + oy * ly + oz * lz)
                a = lx * lx + ly * ly + lz * lz
                cc = ox * ox + oy * oy + oz * oz - hx * hx
                disc = b * b - 4.0 * a * cc
                t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
                ok = (disc >= 0) & (t > near)
                t = np.where(ok, t, inf)
                nlx, nly, nlz = (ox + t * lx) / hx, (oy + t * ly) / hx, (oz + t * lz) / hx
            normal = np.stack([c * nlx - s * nly, s * nlx + c * nly, nlz], -1).astype(np.float32)
            tex = self._texture(scene, i, kind, ox, oy, oz, lx, ly, lz, t, nlz)
        return t.astype(np.float32), normal, tex

    @staticmethod
    def _texture(
        scene: Scene,
        i: int,
        kind: int,
        ox: np.float32,
        oy: np.float32,
        oz: np.float32,
        lx: F32,
        ly: F32,
        lz: F32,
        t: F32,
        nlz: F32,
    ) -> F32:
        """Brightness factor from the primitive's pattern at the hit points (local frame)."""
        amp = float(scene.tex_amplitude[i])
        tex_kind = int(scene.texture[i])
        hollow = bool(scene.hollow[i])
        if (amp <= 0 or tex_kind == Texture.PLAIN) and not hollow:
            return np.ones(t.shape, dtype=np.float32)
        tt = np.where(np.isfinite(t), t, 0.0)
        coords = (ox + tt * lx, oy + tt * ly, oz + tt * lz)
        f = float(scene.tex_frequency[i])
        axis = int(scene.tex_axis[i]) % 3
        if kind == Kind.QUAD and axis == 1:
            axis = 0
        u = coords[axis]
        w = coords[(axis + 1) % 3] if kind != Kind.QUAD else coords[2]
        if tex_kind == Texture.STRIPES:
            pattern = np.sin(f * u)
        elif tex_kind == Texture.CHECKER:
            pattern = np.sign(np.sin(f * u) * np.sin(f * w))
        elif tex_kind == Texture.GRAIN:
            pattern = np.sin(f * u + 3.0 * np.sin(0.13 * f * w))
        else:
            pattern = np.zeros_like(u)
        out = (1.0 + amp * pattern).astype(np.float32)
        if hollow:  # the inside of an open top shows darker within the rim
            r2 = (coords[0] * coords[0] + coords[1] * coords[1]) / np.float32(float(scene.half[i][0]) ** 2)
            out = np.where((nlz > 0.5) & (r2 < 0.64), out * np.float32(0.78), out).astype(np.float32)
        return out

    # -- sensor model
    def _noisy_depth(self, m: SensorModel, depth: F32, seg: U16, albedo: F32, rng: np.random.Generator) -> F32:
        z = depth
        sigma = np.float32(m.depth_sigma_a_m) + np.float32(m.depth_sigma_b_per_m) * np.square(z - np.float32(0.4))
        noisy = z + sigma * rng.standard_normal(z.shape, dtype=np.float32)
        finite = np.isfinite(z)
        zf = np.where(finite, z, np.float32(1e4))
        edge = np.zeros(z.shape, dtype=bool)
        jump_x = np.abs(np.diff(zf, axis=1)) > m.edge_threshold_m
        jump_y = np.abs(np.diff(zf, axis=0)) > m.edge_threshold_m
        seg_x = seg[:, 1:] != seg[:, :-1]
        seg_y = seg[1:, :] != seg[:-1, :]
        ex = jump_x | seg_x
        ey = jump_y | seg_y
        edge[:, 1:] |= ex
        edge[:, :-1] |= ex
        edge[1:, :] |= ey
        edge[:-1, :] |= ey
        lum = albedo @ np.asarray([0.299, 0.587, 0.114], dtype=np.float32)
        u = rng.random(z.shape, dtype=np.float32)
        drop = (edge & (u < m.edge_dropout)) | ((lum < m.dark_luminance) & (u < m.dark_dropout))
        drop |= u > 1.0 - m.speckle_dropout
        drop |= ~finite | (z < m.min_range_m) | (z > m.max_range_m)
        out = np.where(drop, np.float32(np.nan), np.round(noisy * 1000.0) / 1000.0).astype(np.float32)
        return out
