"""``timesight <command>``: one entry point for every service and tool."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from shared.bus import BusError
from shared.config import ConfigError

# command -> (module, help); each module has add_arguments(parser) and main(args) -> int
COMMANDS: dict[str, tuple[str, str]] = {
    "router": ("services.router", "run a Zenoh router in-process"),
    "perception": ("services.perception.service", "RGB-D frames in, scene-graph detections out"),
    "mapstore": ("services.mapstore.service", "particle filters, semantic map, HTTP API"),
    "planner": ("services.planner.service", "LLM task planning and execution"),
    "sim": ("services.robotsim.service", "simulated robot firmware bridge"),
    "ros-bridge": ("services.rosbridge.service", "a ROS 2 robot (rmw_zenoh or zenoh-bridge-ros2dds) as robot bridge"),
    "demo": ("services.demo", "start the whole stack and run a sample task"),
    "health": ("services.health", "exit 0 when a service's liveliness token is up"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="timesight", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        code: int = module.main(args)
    except (ConfigError, BusError) as e:
        print(f"timesight {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
