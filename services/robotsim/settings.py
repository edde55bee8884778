"""Settings of ``timesight sim`` (TOML section keys; env ``TIMESIGHT_SIM__<FIELD>[__<SUB>]``)."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta, Struct

from services.robotsim.disturber import DisturberRates
from services.robotsim.render import SensorModel
from shared.config import CommonSettings
from shared.messages import CameraInfo

Positive = Annotated[float, Meta(gt=0.0)]
NonNeg = Annotated[float, Meta(ge=0.0)]


class CameraSettings(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Head camera: pinhole intrinsics in pixels (cx, cy default to the image centre) and mount."""

    width: Annotated[int, Meta(gt=0, le=4096)] = 640
    height: Annotated[int, Meta(gt=0, le=4096)] = 480
    fx: Positive = 525.0
    fy: Positive = 525.0
    cx: float | None = None
    cy: float | None = None
    height_m: Positive = 1.4  # above the floor
    tilt_deg: float = 25.0  # initial head tilt, down

    def info(self) -> CameraInfo:
        return CameraInfo(
            width=self.width,
            height=self.height,
            fx=self.fx,
            fy=self.fy,
            cx=(self.width - 1) / 2 if self.cx is None else self.cx,
            cy=(self.height - 1) / 2 if self.cy is None else self.cy,
        )


class SensorSettings(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The RGB-D sensor model (services.robotsim.render.SensorModel); ``noise = false`` gives exact images."""

    noise: bool = True
    depth_sigma_a_m: NonNeg = 0.0012
    depth_sigma_b_per_m: NonNeg = 0.0019
    min_range_m: NonNeg = 0.35
    max_range_m: Positive = 8.0
    edge_dropout: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.6
    edge_tail: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.0  # share of edge pixels with a heavy-tailed error
    edge_tail_scale_m: NonNeg = 0.05
    dark_dropout: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.5
    speckle_dropout: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.002
    rgb_sigma: NonNeg = 2.5
    motion_blur: bool = True  # blur frames while the base or head turns
    exposure_s: NonNeg = 0.015

    def model(self) -> SensorModel:
        return SensorModel(
            depth_sigma_a_m=self.depth_sigma_a_m,
            depth_sigma_b_per_m=self.depth_sigma_b_per_m,
            min_range_m=self.min_range_m,
            max_range_m=self.max_range_m,
            edge_dropout=self.edge_dropout,
            edge_tail=self.edge_tail,
            edge_tail_scale_m=self.edge_tail_scale_m,
            dark_dropout=self.dark_dropout,
            speckle_dropout=self.speckle_dropout,
            rgb_sigma=self.rgb_sigma,
        )


class RobotSettings(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Body, skills and their tolerances; speeds are in simulated time."""

    nav_speed_mps: Positive = 0.5
    turn_speed_radps: Positive = 1.2
    head_speed_radps: Positive = 1.5
    radius_m: Positive = 0.25
    goal_tolerance_m: NonNeg = 0.8  # a navigate goal in collision moves to the nearest free spot this close
    arm_reach_m: Positive = 0.9  # horizontal, from the base centre
    grasp_tolerance_m: Positive = 0.10
    handover_distance_m: Positive = 1.0
    pick_duration_s: NonNeg = 2.0
    place_duration_s: NonNeg = 2.0
    handover_duration_s: NonNeg = 1.5
    drift_m_per_m: NonNeg = 0.0  # odometry drift (0: the published poses are exact)
    drift_rad_per_m: NonNeg = 0.0
    start: list[float] | None = None  # x, y metres, yaw degrees; default the world's


class DisturberSettings(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """People who move things; rates are mean events per simulated minute (0: nobody touches anything)."""

    move_per_min: NonNeg = 0.0
    remove_per_min: NonNeg = 0.0
    add_per_min: NonNeg = 0.0
    task_target_probability: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.0
    task_target_radius_m: Positive = 1.5
    start_after_s: NonNeg = 0.0
    min_objects: Annotated[int, Meta(ge=0)] = 3
    unseen_only: bool = False  # moves and removals take only objects out of the camera's view
    stand_per_min: NonNeg = 0.0  # a person comes to stand in front of a piece of furniture
    stand_s: Positive = 20.0  # ... for this long (simulated seconds)

    def rates(self) -> DisturberRates:
        return DisturberRates(**msgspec.structs.asdict(self))


class SimSettings(CommonSettings, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``timesight sim``: world, seed, clock and publishing rates (rates in wall-clock Hz)."""

    world: str = "apartment"  # shipped name or file path
    seed: int = 0
    time_scale: Positive = 1.0  # simulated seconds per wall second
    step_s: Positive = 0.05  # simulated time per step
    frame_rate_hz: Positive = 10.0
    state_rate_hz: Positive = 10.0
    truth_rate_hz: Positive = 2.0
    feedback_rate_hz: Positive = 5.0
    rgb_encoding: Literal["rgb8", "jpeg", "png"] = "rgb8"
    camera: CameraSettings = msgspec.field(default_factory=CameraSettings)
    sensor: SensorSettings = msgspec.field(default_factory=SensorSettings)
    body: RobotSettings = msgspec.field(default_factory=RobotSettings)  # the robot id is `robot`
    disturber: DisturberSettings = msgspec.field(default_factory=DisturberSettings)
