"""``timesight router``: a Zenoh router in this process (for tests, demos and small deployments)."""

from __future__ import annotations

import argparse
import logging

import msgspec
from msgspec import Struct

from services.runtime import add_common_arguments, settings_from_args
from shared.bus import open_session
from shared.config import CommonSettings, ZenohSettings
from shared.lifecycle import setup_logging, stop_on_signals

log = logging.getLogger("timesight.router")


class RouterSettings(CommonSettings, Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    zenoh: ZenohSettings = msgspec.field(
        default_factory=lambda: ZenohSettings(mode="router", connect=[], listen=["tcp/0.0.0.0:7447"])
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)


def main(args: argparse.Namespace) -> int:
    settings = settings_from_args(RouterSettings, "router", args, {"zenoh": {"mode": "router"}})
    setup_logging(settings.log_level)
    stop = stop_on_signals()
    with open_session(settings.zenoh) as session:
        log.info("router %s listening on %s", session.info.zid(), settings.zenoh.listen)
        stop.wait()
    return 0
