"""Settings of ``timesight ros-bridge`` (TOML section-free file, ``TIMESIGHT_ROSBRIDGE__<FIELD>`` env)."""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from shared.config import CommonSettings

RosMode = Literal["rmw_zenoh", "ros2dds"]


class RosBridgeSettings(CommonSettings, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Where the ROS 2 topics are, which tf frames to use, and how to pair colour with depth."""

    # How ROS 2 topics appear on Zenoh: "rmw_zenoh" (<domain>/<topic>/<pkg::msg::dds_::Type_>/<hash>) or
    # "ros2dds" (zenoh-bridge-ros2dds: <namespace>/<topic>).
    mode: RosMode = "rmw_zenoh"
    domain: Annotated[int, Meta(ge=0, le=232)] = 0  # ROS_DOMAIN_ID, the first key chunk under rmw_zenoh
    namespace: str = ""  # zenoh-bridge-ros2dds `namespace`, the key prefix under ros2dds ("" = none)
    color_topic: str = "/camera/color/image_raw"
    color_transport: Literal["raw", "compressed"] = "raw"  # sensor_msgs/Image or sensor_msgs/CompressedImage
    depth_topic: str = "/camera/aligned_depth_to_color/image_raw"  # registered to the colour image
    camera_info_topic: str = "/camera/color/camera_info"
    tf_topic: str = "/tf"
    tf_static_topic: str = "/tf_static"
    map_frame: str = "map"
    base_frame: str = "base_link"
    camera_frame: str = "camera_color_optical_frame"  # an optical frame (z forward); "" = the image's frame_id
    pair_tolerance_ms: Annotated[float, Meta(ge=0.0)] = 20.0  # colour and depth stamps closer than this pair
    max_tf_skew_ms: Annotated[float, Meta(ge=0.0)] = 1000.0  # dynamic tf older/newer than the image: drop; 0 = off
    depth_scale: Annotated[float, Meta(gt=0.0)] = 0.001  # metres per 16UC1 unit (ROS convention: millimetres)
    state_rate_hz: Annotated[float, Meta(gt=0.0, le=100.0)] = 10.0
