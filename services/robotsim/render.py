"""RGB-D renderer: vectorised ray casting of boxes, cylinders, spheres, wall quads and the floor.

Rays leave a pinhole camera (OpenCV optical frame: x right, y down, z forward) through pixel
centres at integer coordinates; a ray's parameter is the camera-frame depth z, so the z-buffer
is the depth image. Each primitive is intersected only inside its projected bounding rectangle,
walls first, and a primitive that lies behind everything already drawn in its rectangle is
skipped, so a frame costs roughly the visible pixels, not pixels times primitives.
"""

from __future__ import annotations

import math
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
Plane = F32 | np.float32  # a per-pixel value, or one value for the whole window

EXPOSURE_TARGET = 235.0
CAVITY_RADIUS = 0.85  # inner radius of cups, mugs and bowls, a fraction of the outer
CAVITY_FLOOR = 0.25  # bottom thickness, a fraction of the half height
CAVITY_SHADE = 0.75  # the inside is darker: less light reaches it
BAND_PIXELS = 40960  # rows are drawn in bands of about this many pixels, so the buffers stay in cache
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
    # flying pixels: an edge pixel that does return mixes the surfaces either side; this share of them reads
    # a heavy-tailed error (Cauchy, scale edge_tail_scale_m, clipped at 2 m) instead of the Gaussian σ(z)
    edge_tail: float = 0.0
    edge_tail_scale_m: float = 0.05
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


class Renderer:
    """Draws scenes through one camera; reusable across frames and scenes (not thread-safe).

    Sensor noise is drawn as random windows of noise fields made once from ``noise_seed``, so a
    noisy frame costs little more than a clean one; the window offsets come from the ``rng`` given
    to :meth:`render`.
    """

    def __init__(
        self,
        camera: CameraInfo,
        sensor: SensorModel | None = None,
        near_m: float = 0.05,
        cull: bool = True,
        noise_seed: int = 0,
        auto_exposure: bool = True,
    ) -> None:
        """``cull=False`` intersects every primitive with every ray (the naive baseline of bench/render.py).

        ``auto_exposure`` scales each frame, as a camera's exposure control does, so that its bright
        pixels reach about 235 of 255 (gain 1 to 2): a dim room does not turn white objects grey.
        """
        self.auto_exposure = auto_exposure
        self.camera = camera
        self.sensor = sensor or SensorModel()
        self.near_m = near_m
        self.cull = cull
        H, W = camera.height, camera.width
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        self._rx = ((u - camera.cx) / camera.fx).astype(np.float32)  # camera-frame ray, z = 1
        self._ry = ((v - camera.cy) / camera.fy).astype(np.float32)
        bank = np.random.default_rng(noise_seed)
        self._normal_field = bank.standard_normal((2 * H, 2 * W), dtype=np.float32)
        self._uniform_field = bank.random((2 * H, 2 * W), dtype=np.float32)
        self._rgb_field = bank.standard_normal((2 * H, 2 * W, 3), dtype=np.float32)

    def _window(self, field: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        H, W = self.camera.height, self.camera.width
        oy, ox = int(rng.integers(0, H + 1)), int(rng.integers(0, W + 1))
        return field[oy : oy + H, ox : ox + W]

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
        H, W = self.camera.height, self.camera.width
        zbuf = np.full((H, W), np.inf, dtype=np.float32)
        segbuf = np.zeros((H, W), dtype=np.uint16)
        albedo = np.empty((H, W, 3), dtype=np.float32)
        rgbf = np.empty((H, W, 3), dtype=np.float32)
        rects, zmin = self._rectangles(scene, R, origin)
        if not self.cull:
            rects[:] = (0, 0, W, H)
            zmin[:] = 0.0
        order = np.lexsort((zmin, ~scene.occluder))
        rows = max(8, BAND_PIXELS // W)
        for b0 in range(0, H, rows):  # bands of rows keep the working set in cache
            b1 = min(b0 + rows, H)
            band = np.s_[b0:b1]
            self._draw_band(
                scene, R, origin, rects, zmin, order, b0, b1, zbuf[band], segbuf[band], albedo[band], rgbf[band]
            )
        hit = np.isfinite(zbuf)
        zbuf[~hit] = np.nan
        depth_true = zbuf
        if self.auto_exposure:
            rgbf *= np.float32(self._exposure_gain(rgbf))

        if not noise:
            return Render(_to_u8(rgbf), depth_true.copy(), segbuf, depth_true)
        if rng is None:
            raise ValueError("noise=True needs an rng")
        model = sensor or self.sensor
        depth = self._noisy_depth(model, depth_true, segbuf, albedo, rng)
        rgbf += self._window(self._rgb_field, rng) * np.float32(model.rgb_sigma)
        rgb = _to_u8(rgbf)
        if model.motion_blur_px >= 1.0:
            k = round(model.motion_blur_px)
            kernel = np.full((1, k), 1.0 / k, dtype=np.float32)
            rgb = np.asarray(cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REPLICATE), dtype=np.uint8)
        return Render(rgb, depth, segbuf, depth_true)

    def _draw_band(
        self,
        scene: Scene,
        R: F64,
        origin: F64,
        rects: NDArray[np.intp],
        zmin: F64,
        order: NDArray[np.intp],
        b0: int,
        b1: int,
        zbuf: F32,
        segbuf: U16,
        albedo: F32,
        rgbf: F32,
    ) -> None:
        """Draw image rows b0..b1 into the band views ``zbuf``, ``segbuf``, ``albedo`` and ``rgbf`` (0..255)."""
        h, W = b1 - b0, self.camera.width
        Rf = R.astype(np.float32)
        rx, ry = self._rx[b0:b1], self._ry[b0:b1]
        Dx = Rf[0, 0] * rx + Rf[0, 1] * ry + Rf[0, 2]  # map-frame ray directions, camera z = 1
        Dy = Rf[1, 0] * rx + Rf[1, 1] * ry + Rf[1, 2]
        Dz = Rf[2, 0] * rx + Rf[2, 1] * ry + Rf[2, 2]
        primbuf = np.full((h, W), -1, dtype=np.int32)
        nx, ny, nz = (np.zeros((h, W), dtype=np.float32) for _ in range(3))
        texbuf = np.ones((h, W), dtype=np.float32)
        floor_cell = self._floor(scene, origin, Dx, Dy, Dz, zbuf, segbuf, nz)
        for i in order:
            x0, y0, x1, y1 = rects[i]
            y0, y1 = max(y0, b0) - b0, min(y1, b1) - b0
            if x1 <= x0 or y1 <= y0:
                continue
            zs = zbuf[y0:y1, x0:x1]
            if zmin[i] > zs.max():
                continue
            win = np.s_[y0:y1, x0:x1]
            t, (wx, wy, wz), tex = self._intersect(scene, int(i), origin, Dx[win], Dy[win], Dz[win])
            closer = t < zs
            if not closer.any():
                continue
            np.copyto(zs, t, where=closer)
            np.copyto(segbuf[win], scene.segment[i], where=closer)
            np.copyto(primbuf[win], np.int32(i), where=closer)
            np.copyto(nx[win], wx, where=closer)
            np.copyto(ny[win], wy, where=closer)
            np.copyto(nz[win], wz, where=closer)
            np.copyto(texbuf[win], tex, where=closer)

        light = scene.lighting
        to_light = -np.asarray(light.direction, dtype=np.float64)
        lx, ly, lz = (np.float32(v) for v in to_light / np.linalg.norm(to_light))
        intensity = nx * lx
        intensity += ny * ly
        intensity += nz * lz
        np.maximum(intensity, 0.0, out=intensity)
        intensity *= np.float32(light.diffuse)
        intensity += np.float32(light.ambient)
        if light.fill > 0:  # a weak light from the camera's side: surfaces facing the camera are never in full shade
            facing = nx * Dx
            facing += ny * Dy
            facing += nz * Dz
            facing /= np.sqrt(Dx * Dx + Dy * Dy + Dz * Dz)
            np.minimum(facing, 0.0, out=facing)
            intensity -= np.float32(light.fill) * facing
        intensity *= texbuf
        palette = np.vstack([scene.albedo, np.asarray(light.background, dtype=np.float32)[None, :]])
        np.take(palette, primbuf, axis=0, out=albedo)  # index -1: background, until the floor is filled in below
        floor_px = np.flatnonzero((primbuf < 0) & (segbuf == FLOOR_ID))
        floor_rgb = np.take(scene.floor_rgb.reshape(-1, 3), np.take(floor_cell, floor_px), axis=0)
        albedo.reshape(-1, 3)[floor_px] = floor_rgb
        intensity[~np.isfinite(zbuf)] = 1.0
        intensity *= np.float32(255.0)
        np.multiply(albedo, intensity[..., None], out=rgbf)
        rgbf *= np.asarray(light.tint, dtype=np.float32)

    @staticmethod
    def _exposure_gain(rgbf: F32) -> float:
        """Gain that brings the 97th percentile of the brightest channel (sampled) to 235, within [1, 2]."""
        sample = rgbf[::4, ::4].max(axis=-1)
        bright = float(np.percentile(sample, 97))
        return float(np.clip(EXPOSURE_TARGET / max(bright, 1.0), 1.0, 2.0))

    # -- floor
    def _floor(
        self, scene: Scene, o: F64, Dx: F32, Dy: F32, Dz: F32, zbuf: F32, segbuf: U16, nz: F32
    ) -> NDArray[np.intp]:
        """Intersect downward rays with the plane z = 0 inside the rooms; returns each pixel's floor cell (flat)."""
        cell = np.zeros(zbuf.shape, dtype=np.intp)
        if o[2] <= 0:
            return cell
        idx = np.flatnonzero(Dz < -1e-6)
        t = np.float32(-o[2]) / np.take(Dz, idx)
        px = np.float32(o[0]) + t * np.take(Dx, idx)
        py = np.float32(o[1]) + t * np.take(Dy, idx)
        gy, gx = scene.floor_rgb.shape[:2]
        ix = np.floor((px - np.float32(scene.floor_origin[0])) / np.float32(scene.floor_res_m))
        iy = np.floor((py - np.float32(scene.floor_origin[1])) / np.float32(scene.floor_res_m))
        ok = (ix >= 0) & (ix < gx) & (iy >= 0) & (iy < gy) & (t > self.near_m)
        idx, t = idx[ok], t[ok]
        flat = iy[ok].astype(np.intp) * gx + ix[ok].astype(np.intp)
        ok = np.isfinite(np.take(scene.floor_rgb[..., 0], flat))
        idx, t, flat = idx[ok], t[ok], flat[ok]
        zbuf.reshape(-1)[idx] = t
        segbuf.reshape(-1)[idx] = FLOOR_ID
        nz.reshape(-1)[idx] = 1.0
        cell.reshape(-1)[idx] = flat
        return cell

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
    def _intersect(
        self, scene: Scene, i: int, o: F64, dx: F32, dy: F32, dz: F32
    ) -> tuple[F32, tuple[Plane, Plane, Plane], Plane]:
        """Depth (inf = miss), map-frame normal (x, y, z components) and texture factor of primitive i on a window."""
        kind = int(scene.kind[i])
        cx, cy, cz = scene.centre[i]
        hx, hy, hz = (np.float32(v) for v in scene.half[i])
        yaw = float(scene.yaw[i]) if kind in (Kind.BOX, Kind.QUAD) else 0.0
        quarter = round(yaw / (math.pi / 2))
        axis_aligned = abs(yaw - quarter * math.pi / 2) < 1e-9
        if axis_aligned:  # exact cos and sin, and the rotation of the rays is a swap or a negation
            c, s = np.float32((1, 0, -1, 0)[quarter % 4]), np.float32((0, 1, 0, -1)[quarter % 4])
        else:
            c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
        rx, ry = o[0] - cx, o[1] - cy
        ox, oy, oz = np.float32(c * rx + s * ry), np.float32(-s * rx + c * ry), np.float32(o[2] - cz)
        lx, ly = _rotate_rays(dx, dy, quarter % 4 if axis_aligned else None, c, s)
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
                nlx = np.where(on_x, -np.sign(lx), np.float32(0.0))
                nly = np.where(on_y, -np.sign(ly), np.float32(0.0))
                nlz = np.where(on_z, -np.sign(lz), np.float32(0.0))
            elif kind == Kind.QUAD:
                t = -oy / ly
                hx_ = ox + t * lx
                hz_ = oz + t * lz
                ok = (t > near) & (np.abs(hx_) <= hx) & (np.abs(hz_) <= hz)
                t = np.where(ok, t, inf)
                side = np.sign(ly)  # the normal faces the camera: local (0, -side, 0)
                tex = self._texture(scene, i, kind, ox, oy, oz, lx, ly, lz, t, np.float32(0.0))
                return t, (s * side, -c * side, np.float32(0.0)), tex
            elif kind == Kind.CYLINDER:
                a = lx * lx + ly * ly
                b = 2.0 * (ox * lx + oy * ly)
                cc = ox * ox + oy * oy - hx * hx
                disc = b * b - 4.0 * a * cc
                ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
                side = (disc >= 0) & (ts > near) & (np.abs(oz + ts * lz) <= hz)
                tcap = np.where(lz < 0, (hz - oz) / lz, (-hz - oz) / lz)
                capx, capy = ox + tcap * lx, oy + tcap * ly
                rho2 = capx * capx + capy * capy
                cap = (tcap > near) & (rho2 <= hx * hx)
                t = np.minimum(np.where(side, ts, inf), np.where(cap, tcap, inf))
                if bool(scene.hollow[i]):  # open top: a rim, and a cavity seen through the opening
                    t, cavity_normal, cavity = _cavity(ox, oy, oz, lx, ly, lz, a, b, hx, hz, tcap, rho2, cap, t)
                use_side = side & (t == ts)
                px, py = ox + t * lx, oy + t * ly
                nlx = np.where(use_side, px / hx, 0.0)
                nly = np.where(use_side, py / hx, 0.0)
                nlz = np.where(use_side, 0.0, -np.sign(lz))
                if bool(scene.hollow[i]):
                    nlx = np.where(cavity, cavity_normal[0], nlx)
                    nly = np.where(cavity, cavity_normal[1], nly)
                    nlz = np.where(cavity, cavity_normal[2], nlz)
                    normal = (*_unrotate_normal(nlx, nly, quarter % 4 if axis_aligned else None, c, s), nlz)
                    tex = self._texture(scene, i, kind, ox, oy, oz, lx, ly, lz, t, nlz)
                    return t, normal, np.where(cavity, np.float32(CAVITY_SHADE) * tex, tex).astype(np.float32)
            else:  # sphere
                b = 2.0 * (ox * lx + oy * ly + oz * lz)
                a = lx * lx + ly * ly + lz * lz
                cc = ox * ox + oy * oy + oz * oz - hx * hx
                disc = b * b - 4.0 * a * cc
                t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
                ok = (disc >= 0) & (t > near)
                t = np.where(ok, t, inf)
                nlx, nly, nlz = (ox + t * lx) / hx, (oy + t * ly) / hx, (oz + t * lz) / hx
            normal = (*_unrotate_normal(nlx, nly, quarter % 4 if axis_aligned else None, c, s), nlz)
            tex = self._texture(scene, i, kind, ox, oy, oz, lx, ly, lz, t, nlz)
        return t, normal, tex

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
        nlz: Plane,
    ) -> Plane:
        """Brightness factor from the primitive's pattern at the hit points (local frame)."""
        amp = float(scene.tex_amplitude[i])
        tex_kind = int(scene.texture[i])
        if amp <= 0 or tex_kind == Texture.PLAIN:
            return np.float32(1.0)  # broadcasts like a full window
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
        out: F32 = (1.0 + amp * pattern).astype(np.float32)
        return out

    # -- sensor model
    def _noisy_depth(self, m: SensorModel, depth: F32, seg: U16, albedo: F32, rng: np.random.Generator) -> F32:
        z = depth
        sigma = np.float32(m.depth_sigma_a_m) + np.float32(m.depth_sigma_b_per_m) * np.square(z - np.float32(0.4))
        noisy = z + sigma * self._window(self._normal_field, rng)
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
        u = self._window(self._uniform_field, rng)
        drop = (edge & (u < m.edge_dropout)) | ((lum < m.dark_luminance) & (u < m.dark_dropout))
        drop |= u > 1.0 - m.speckle_dropout
        drop |= ~finite | (z < m.min_range_m) | (z > m.max_range_m)
        if m.edge_tail > 0.0:  # (draws only then, so a sensor without it keeps its noise stream)
            tail = edge & ~drop & (u < m.edge_dropout + m.edge_tail)
            ratio = self._window(self._normal_field, rng) / np.maximum(
                np.abs(self._window(self._normal_field, rng)), 1e-3
            )
            error = np.clip(np.float32(m.edge_tail_scale_m) * ratio, -2.0, 2.0)
            noisy = np.where(tail, noisy + error, noisy)
        out = np.where(drop, np.float32(np.nan), np.round(noisy * 1000.0) / 1000.0).astype(np.float32)
        return out


def _to_u8(rgbf: F32) -> U8:
    np.clip(rgbf, 0.0, 255.0, out=rgbf)
    rgbf += np.float32(0.5)
    return rgbf.astype(np.uint8)


def _rotate_rays(dx: F32, dy: F32, quarter: int | None, c: np.float32, s: np.float32) -> tuple[F32, F32]:
    """Map-frame ray x, y into a frame turned by yaw (cos c, sin s); ``quarter`` = yaw / 90° when exact."""
    if quarter == 0:
        return dx, dy
    if quarter == 1:
        return dy, -dx
    if quarter == 2:
        return -dx, -dy
    if quarter == 3:
        return -dy, dx
    return c * dx + s * dy, -s * dx + c * dy


def _unrotate_normal(nlx: F32, nly: F32, quarter: int | None, c: np.float32, s: np.float32) -> tuple[F32, F32]:
    """Local normal x, y back to the map frame (inverse of :func:`_rotate_rays`)."""
    if quarter == 0:
        return nlx, nly
    if quarter == 1:
        return -nly, nlx
    if quarter == 2:
        return -nlx, -nly
    if quarter == 3:
        return nly, -nlx
    return c * nlx - s * nly, s * nlx + c * nly


def _cavity(
    ox: np.float32,
    oy: np.float32,
    oz: np.float32,
    lx: F32,
    ly: F32,
    lz: F32,
    a: NDArray[np.floating],
    b: NDArray[np.floating],
    hx: np.float32,
    hz: np.float32,
    tcap: F32,
    rho2: F32,
    cap: NDArray[np.bool_],
    t: F32,
) -> tuple[F32, tuple[F32, F32, F32], NDArray[np.bool_]]:
    """An open-topped cylinder (local frame): rays through the opening hit the inner wall or floor.

    Returns the new depth, the local normals of the cavity hits and which rays hit the cavity.
    """
    r_in = np.float32(CAVITY_RADIUS) * hx
    z_floor = -hz + np.float32(2.0 * CAVITY_FLOOR) * hz
    opening = cap & (lz < 0) & (rho2 < r_in * r_in)
    inf = np.float32(np.inf)
    cc = ox * ox + oy * oy - r_in * r_in
    disc = b * b - 4.0 * a * cc
    tw = (-b + np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)  # far root: the wall seen from inside
    zw = oz + tw * lz
    wall = opening & (disc >= 0) & (tw > tcap) & (zw >= z_floor) & (zw <= hz)
    tf = (z_floor - oz) / lz
    fx, fy = ox + tf * lx, oy + tf * ly
    floor = opening & (fx * fx + fy * fy <= r_in * r_in)
    t_in = np.minimum(np.where(wall, tw, inf), np.where(floor, tf, inf))
    t = np.where(opening, t_in, t)
    on_wall = opening & wall & (t == tw)
    px, py = ox + t * lx, oy + t * ly
    nx = np.where(on_wall, -px / r_in, 0.0).astype(np.float32)
    ny = np.where(on_wall, -py / r_in, 0.0).astype(np.float32)
    nz = np.where(on_wall, 0.0, 1.0).astype(np.float32)
    return t.astype(np.float32), (nx, ny, nz), opening
