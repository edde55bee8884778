"""The simulated robot's body: base pose, head pan/tilt, camera mount and odometry drift (map frame, z up)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from shared.geometry import make_transform, rot_z

F64 = NDArray[np.float64]

# Columns are the optical axes (x right, y down, z forward) in a head frame with x forward, y left, z up.
R_HEAD_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
TILT_LIMITS_RAD = (-0.5, 1.2)  # up, down
PAN_LIMITS_RAD = (-1.6, 1.6)


def wrap(angle: float) -> float:
    """Angle in (-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))


@dataclass(frozen=True)
class RobotPose:
    """Base x, y (metres) and yaw (rad) in the map frame; head pan about z and tilt down (rad)."""

    x: float
    y: float
    yaw: float
    pan: float = 0.0
    tilt: float = 0.45

    def with_head(self, pan: float | None = None, tilt: float | None = None) -> RobotPose:
        p = self.pan if pan is None else float(np.clip(pan, *PAN_LIMITS_RAD))
        t = self.tilt if tilt is None else float(np.clip(tilt, *TILT_LIMITS_RAD))
        return replace(self, pan=p, tilt=t)

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)


def T_map_base(pose: RobotPose) -> F64:
    """4x4 base pose in the map frame (base: x forward, y left, z up, origin on the floor)."""
    return make_transform(rot_z(pose.yaw), [pose.x, pose.y, 0.0])


def T_base_camera(pose: RobotPose, height_m: float, forward_m: float = 0.05) -> F64:
    """4x4 optical camera pose in the base frame: panned about z, tilted down about the head's y axis."""
    c, s = math.cos(pose.tilt), math.sin(pose.tilt)
    R_tilt = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    R = rot_z(pose.pan) @ R_tilt @ R_HEAD_OPTICAL
    offset = rot_z(pose.pan) @ np.array([forward_m, 0.0, 0.0])
    return make_transform(R, [offset[0], offset[1], height_m])


def T_map_camera(pose: RobotPose, height_m: float) -> F64:
    return T_map_base(pose) @ T_base_camera(pose, height_m)


def head_angles_to(pose: RobotPose, point: tuple[float, float, float], height_m: float) -> tuple[float, float]:
    """Base yaw and head tilt that make the camera look at a map-frame point (pan 0)."""
    dx, dy = point[0] - pose.x, point[1] - pose.y
    yaw = math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-6 else pose.yaw
    tilt = math.atan2(height_m - point[2], max(math.hypot(dx, dy), 1e-6))
    return yaw, float(np.clip(tilt, *TILT_LIMITS_RAD))


@dataclass
class Odometry:
    """What the robot believes its pose is: the true pose plus a random walk that grows with motion.

    ``drift_m_per_m`` and ``drift_rad_per_m`` are the standard deviations added per metre travelled
    (0 = perfect localisation). Draws come from the injected generator.
    """

    rng: np.random.Generator
    drift_m_per_m: float = 0.0
    drift_rad_per_m: float = 0.0
    dx: float = 0.0
    dy: float = 0.0
    dyaw: float = 0.0

    def moved(self, distance_m: float) -> None:
        if distance_m <= 0 or (self.drift_m_per_m <= 0 and self.drift_rad_per_m <= 0):
            return
        k = math.sqrt(distance_m)
        ex, ey, eyaw = self.rng.standard_normal(3)
        self.dx += float(ex) * self.drift_m_per_m * k
        self.dy += float(ey) * self.drift_m_per_m * k
        self.dyaw += float(eyaw) * self.drift_rad_per_m * k

    def believed(self, pose: RobotPose) -> RobotPose:
        return replace(pose, x=pose.x + self.dx, y=pose.y + self.dy, yaw=wrap(pose.yaw + self.dyaw))
