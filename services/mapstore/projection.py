"""Pipeline step 2: the frame's camera geometry, and its entities placed in it (camera depth, apparent size)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.mapstore.association import Grid, project_points
from services.mapstore.dynamics import apparent_fraction, coarse_depth
from shared.camera import CameraInfo
from shared.geometry import invert, pose_from_list
from shared.messages import Detections, Entity

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


@dataclass(frozen=True)
class FrameView:
    """Where the camera was and what depth it saw: ``depth`` (rows, cols) metres on ``grid``, 0 = no reading."""

    camera: CameraInfo
    T_map_cam: F64
    T_cam_map: F64
    grid: Grid
    depth: NDArray[np.float32]
    stamp_ns: int

    @classmethod
    def of(cls, det: Detections) -> FrameView:
        T_map_cam = pose_from_list(det.T_map_camera)
        dc = det.depth_coarse
        return cls(
            camera=det.camera,
            T_map_cam=T_map_cam,
            T_cam_map=invert(T_map_cam),
            grid=Grid(rows=dc.height, cols=dc.width, factor=dc.factor),
            depth=coarse_depth(dc),
            stamp_ns=det.stamp_ns,
        )

    @property
    def camera_position(self) -> F64:
        """The camera centre (m, map frame)."""
        out: F64 = self.T_map_cam[:3, 3]
        return out

    def depth_of(self, p_map: F64) -> F64:
        """Camera-frame depth (m) of map-frame points (N, 3)."""
        out: F64 = p_map @ self.T_cam_map[2, :3] + self.T_cam_map[2, 3]
        return out

    def near(self, p_map: F64, max_range_m: float) -> B:
        """Points (N, 3), map frame, that project within 1.5 image sizes of the image, in front of the camera
        and within ``max_range_m`` + 1 m: tracks whose detections this frame could hold."""
        cam = self.camera
        u, v, z = project_points(cam, self.T_cam_map, p_map)
        with np.errstate(invalid="ignore"):
            out: B = (
                np.isfinite(u)
                & (z > 0)
                & (z <= max_range_m + 1.0)
                & (u >= -0.5 * cam.width)
                & (u <= 1.5 * cam.width)
                & (v >= -0.5 * cam.height)
                & (v <= 1.5 * cam.height)
            )
        return out


@dataclass(frozen=True)
class Observations:
    """The entities within the depth range, with per entity (aligned lists) its camera depth (m), its
    centroid (M, 3) map frame, and its apparent size (largest extent as a share of the image width)."""

    entities: list[Entity]
    depth_m: list[float]
    centroids: F64
    apparent: list[float]

    def __len__(self) -> int:
        return len(self.entities)


def observe(view: FrameView, entities: list[Entity], min_range_m: float, max_range_m: float) -> Observations:
    """``entities`` placed in ``view``; those nearer than ``min_range_m`` or beyond ``max_range_m`` are left out."""
    kept: list[Entity] = []
    depth: list[float] = []
    if entities:
        c = np.asarray([e.centroid for e in entities], dtype=np.float64)
        for e, z in zip(entities, view.depth_of(c).tolist(), strict=True):
            if min_range_m <= z <= max_range_m:
                kept.append(e)
                depth.append(z)
    centroids = np.asarray([e.centroid for e in kept], dtype=np.float64).reshape(-1, 3)
    apparent: list[float] = []
    if kept:
        ext = np.asarray([max(e.extent) for e in kept], dtype=np.float64)
        apparent = [float(a) for a in apparent_fraction(view.camera, np.asarray(depth, dtype=np.float64), ext)]
    return Observations(entities=kept, depth_m=depth, centroids=centroids, apparent=apparent)
