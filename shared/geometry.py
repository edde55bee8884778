"""Rigid transforms, pinhole projection, depth decoding and polygons (map frame z up, metres)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from shared.camera import CameraInfo

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

RIGID_TOL = 1e-5


def check_transform(T: NDArray[np.floating] | F64, name: str = "transform") -> F64:
    """Return ``T`` as a (4, 4) float64 array, or raise ValueError if it is not a finite rigid motion."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} has shape {T.shape}, not (4, 4)")
    if not np.isfinite(T).all():
        raise ValueError(f"{name} holds a non-finite value")
    if np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > RIGID_TOL:
        raise ValueError(f"{name} last row is {T[3].tolist()}, not [0, 0, 0, 1]")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOL or abs(np.linalg.det(R) - 1.0) > RIGID_TOL:
        raise ValueError(f"{name} rotation is not orthonormal with det +1 (non-rigid)")
    return T


def check_transform_list(values: Sequence[float], name: str) -> None:
    """Validate a row-major 16-float pose as carried on the wire."""
    # Pure Python: for one 4x4 this is ~5x faster than numpy, and it runs on every message.
    if len(values) != 16:
        raise ValueError(f"{name} has {len(values)} values, not 16")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} holds a non-finite value")
    if max(abs(values[12]), abs(values[13]), abs(values[14]), abs(values[15] - 1.0)) > RIGID_TOL:
        raise ValueError(f"{name} last row is {list(values[12:16])}, not [0, 0, 0, 1]")
    r = (values[0:3], values[4:7], values[8:11])
    for i in range(3):
        for j in range(i, 3):
            dot = r[0][i] * r[0][j] + r[1][i] * r[1][j] + r[2][i] * r[2][j]
            if abs(dot - (1.0 if i == j else 0.0)) > RIGID_TOL:
                raise ValueError(f"{name} rotation is not orthonormal with det +1 (non-rigid)")
    det = (
        r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0])
    )
    if abs(det - 1.0) > RIGID_TOL:
        raise ValueError(f"{name} rotation is not orthonormal with det +1 (non-rigid)")


def pose_from_list(values: Sequence[float]) -> F64:
    return np.asarray(values, dtype=np.float64).reshape(4, 4)


def pose_to_list(T: NDArray[np.floating]) -> list[float]:
    return [float(v) for v in np.asarray(T, dtype=np.float64).reshape(16)]


def invert(T: F64) -> F64:
    """Inverse of a rigid transform (exact, no general matrix inverse)."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def compose(*transforms: F64) -> F64:
    """``compose(T_a_b, T_b_c) == T_a_c``."""
    out = np.eye(4)
    for T in transforms:
        out = out @ T
    return out


def transform_points(T: F64, points: NDArray[np.floating]) -> F64:
    """Apply ``T_a_b`` to (N, 3) points in frame b, giving points in frame a."""
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def rot_z(yaw: float) -> F64:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_transform(R: F64, t: Sequence[float]) -> F64:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def intrinsics(camera: CameraInfo) -> F64:
    return np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])


def project(camera: CameraInfo, p_cam: NDArray[np.floating]) -> tuple[F64, F64]:
    """Project (N, 3) camera-frame points; returns pixel coords (N, 2) and depth z (N,).

    Points with z <= 0 get NaN pixel coordinates.
    """
    p = np.asarray(p_cam, dtype=np.float64)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(z > 0, z, np.nan)
        u = camera.fx * p[:, 0] / safe + camera.cx
        v = camera.fy * p[:, 1] / safe + camera.cy
    return np.stack([u, v], axis=1), z


def backproject(camera: CameraInfo, u: NDArray[np.floating], v: NDArray[np.floating], z: NDArray[np.floating]) -> F64:
    """Pixel coordinates and depth (metres) to (N, 3) camera-frame points."""
    u, v, z = (np.asarray(a, dtype=np.float64) for a in (u, v, z))
    x = (u - camera.cx) * z / camera.fx
    y = (v - camera.cy) * z / camera.fy
    return np.stack([x, y, z], axis=-1)


def decode_depth(encoding: str, data: bytes | memoryview, width: int, height: int, depth_scale: float) -> F32:
    """Depth buffer to float32 metres (H, W); no reading (0 or non-finite) becomes NaN."""
    if encoding == "16UC1":
        raw = np.frombuffer(data, dtype="<u2")
        if raw.size != width * height:
            raise ValueError(f"16UC1 depth has {raw.size} pixels, expected {width * height}")
        depth = raw.reshape(height, width).astype(np.float32) * np.float32(depth_scale)
    elif encoding == "32FC1":
        raw32 = np.frombuffer(data, dtype="<f4")
        if raw32.size != width * height:
            raise ValueError(f"32FC1 depth has {raw32.size} pixels, expected {width * height}")
        depth = raw32.reshape(height, width).copy()
    else:
        raise ValueError(f"unknown depth encoding {encoding!r} (expected 16UC1 or 32FC1)")
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return depth


def encode_depth_16uc1(depth_m: NDArray[np.floating], depth_scale: float = 0.001) -> bytes:
    """Metres (NaN = no reading) to little-endian uint16 units of ``depth_scale``."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64) / depth_scale, nan=0.0)
    return np.clip(np.rint(d), 0, 65535).astype("<u2").tobytes()


def min_pool_depth(depth_m: F32, factor: int) -> NDArray[np.float16]:
    """Min-pool valid depth by an integer factor; blocks without a reading are 0.

    The image is cropped to a multiple of ``factor``.
    """
    h, w = (depth_m.shape[0] // factor) * factor, (depth_m.shape[1] // factor) * factor
    blocks = depth_m[:h, :w].reshape(h // factor, factor, w // factor, factor)
    filled = np.where(np.isfinite(blocks), blocks, np.inf)
    pooled = filled.min(axis=(1, 3))
    pooled[~np.isfinite(pooled)] = 0.0
    out: NDArray[np.float16] = pooled.astype(np.float16)
    return out


def points_in_polygon(points: NDArray[np.floating], polygon: Sequence[Sequence[float]]) -> NDArray[np.bool_]:
    """Even-odd test of (N, 2) points against a simple polygon given as x, y vertices."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    poly = np.asarray(polygon, dtype=np.float64)
    x, y = p[:, 0:1], p[:, 1:2]
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    inside: NDArray[np.bool_] = (np.count_nonzero(crosses & (x < x_at), axis=1) % 2) == 1
    return inside


def polygon_area(polygon: Sequence[Sequence[float]]) -> float:
    poly = np.asarray(polygon, dtype=np.float64)
    x, y = poly[:, 0], poly[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
