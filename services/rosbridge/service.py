"""``timesight ros-bridge``: a ROS 2 robot (rmw_zenoh or zenoh-bridge-ros2dds) as a timesight robot bridge."""

from __future__ import annotations

import argparse
import sys
import threading
from typing import Any

from services.rosbridge.settings import RosBridgeSettings
from services.runtime import add_common_arguments, run_service, settings_from_args
from shared.bus import Bus

SERVICE = "rosbridge"  # settings section (TIMESIGHT_ROSBRIDGE__*) and liveliness token name


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)  # its --mode is the Zenoh session mode, so the ROS key format is --ros-mode
    parser.add_argument(
        "--ros-mode", choices=["rmw_zenoh", "ros2dds"], help="how ROS 2 topics appear on Zenoh (setting: mode)"
    )
    parser.add_argument("--domain", type=int, help="ROS_DOMAIN_ID under rmw_zenoh (setting: domain)")
    parser.add_argument("--namespace", help="zenoh-bridge-ros2dds namespace (setting: namespace)")
    parser.add_argument("--color-topic", help="colour image topic (setting: color_topic)")
    parser.add_argument("--depth-topic", help="aligned depth image topic (setting: depth_topic)")
    parser.add_argument("--camera-info-topic", help="colour camera_info topic (setting: camera_info_topic)")
    parser.add_argument("--camera-frame", help="camera optical frame in tf (setting: camera_frame)")


def main(args: argparse.Namespace) -> int:
    extra: dict[str, Any] = {}
    for flag, key in (
        ("ros_mode", "mode"),
        ("domain", "domain"),
        ("namespace", "namespace"),
        ("color_topic", "color_topic"),
        ("depth_topic", "depth_topic"),
        ("camera_info_topic", "camera_info_topic"),
        ("camera_frame", "camera_frame"),
    ):
        if getattr(args, flag) is not None:
            extra[key] = getattr(args, flag)
    settings = settings_from_args(RosBridgeSettings, SERVICE, args, extra)
    try:  # here, not at the top: every timesight command imports this module, and rosbags is an extra
        from services.rosbridge.bridge import RosBridge
    except ModuleNotFoundError as e:
        if (e.name or "").partition(".")[0] != "rosbags":
            raise
        print("timesight ros-bridge: needs rosbags: pip install 'timesight[ros]' (or -e '.[ros]')", file=sys.stderr)
        return 2

    def body(bus: Bus, stop: threading.Event) -> None:
        bridge = RosBridge(bus, settings)  # closes its subscriptions when run returns
        bus.declare_alive(SERVICE)  # only now: the ROS topics are subscribed
        bridge.run(stop)

    return run_service(SERVICE, settings, body, declare_alive=False)
