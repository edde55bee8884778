"""Synthetic RGB-D frames with boxes at known map positions (analytic ray casting, no simulator)."""

from __future__ import annotations

import numpy as np

from shared.geometry import encode_depth_16uc1, make_transform, pose_to_list
from shared.messages import CameraInfo, RGBDFrame

CAMERA = CameraInfo(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)


def camera_pose(position: tuple[float, float, float], yaw: float, pitch: float = 0.0) -> np.ndarray:
    """T_map_camera of an optical camera at ``position`` looking along map yaw, tilted down by ``pitch``."""
    # optical axes in a level camera looking along +x of the map: z_opt = +x, x_opt = -y, y_opt = -z
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    R_yaw = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    R_pitch = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return make_transform(R_yaw @ R_pitch @ base, position)


def render_boxes(
    T_map_camera: np.ndarray,
    boxes: list[tuple[tuple[float, float, float], tuple[float, float, float], tuple[int, int, int]]],
    camera: CameraInfo = CAMERA,
    seq: int = 0,
    background_m: float = 6.0,
) -> RGBDFrame:
    """Ray-cast axis-aligned boxes (centre, size, rgb colour) over a grey wall at ``background_m``."""
    h, w = camera.height, camera.width
    v, u = np.mgrid[0:h, 0:w]
    d_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones((h, w))], -1)
    R, t = T_map_camera[:3, :3], T_map_camera[:3, 3]
    d_map = d_cam @ R.T  # ray direction per pixel, scaled so that camera z = 1
    depth = np.full((h, w), background_m)
    rgb = np.full((h, w, 3), 128, np.uint8)
    for centre, size, colour in boxes:
        lo = np.asarray(centre) - np.asarray(size) / 2
        hi = np.asarray(centre) + np.asarray(size) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - t) / d_map
            t2 = (hi - t) / d_map
        t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < depth)
        depth[hit] = t_near[hit]
        rgb[hit] = colour
    return RGBDFrame(
        robot="r1",
        seq=seq,
        stamp_ns=1_700_000_000_000_000_000 + seq,
        camera=camera,
        T_map_camera=pose_to_list(T_map_camera),
        rgb_encoding="rgb8",
        rgb=rgb.tobytes(),
        depth_encoding="16UC1",
        depth=encode_depth_16uc1(depth),
    )
