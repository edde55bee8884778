"""``timesight health SERVICE``: a container healthcheck on liveliness tokens."""

from __future__ import annotations

import argparse

from services.runtime import add_common_arguments, settings_from_args
from shared.bus import Bus
from shared.config import CommonSettings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("service", help="service name whose token must be up, e.g. mapstore")
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds to wait")
    add_common_arguments(parser)


def main(args: argparse.Namespace) -> int:
    settings = settings_from_args(CommonSettings, "health", args)
    with Bus.open(settings) as bus:
        missing = bus.wait_for_services({args.service}, args.timeout)
    if missing:
        print(f"{args.service} is not alive for robot {settings.robot}")
        return 1
    print(f"{args.service} is alive for robot {settings.robot}")
    return 0
