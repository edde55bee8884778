"""``timesight router``: a Zenoh router in this process (for tests, demos and small deployments)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import msgspec
import zenoh
from msgspec import Struct

from services.runtime import add_common_arguments, settings_from_args
from shared.bus import BusError, zenoh_config
from shared.config import CommonSettings, ConfigError, ZenohSettings
from shared.lifecycle import setup_logging, stop_on_signals

log = logging.getLogger("timesight.router")
# What the settings decide even when a Zenoh config file is given; everything else (access control,
# authentication, TLS) comes from the file.
SETTINGS_KEYS = ("mode", "connect/endpoints", "listen/endpoints", "scouting/multicast/enabled")


class RouterSettings(CommonSettings, Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    zenoh: ZenohSettings = msgspec.field(
        default_factory=lambda: ZenohSettings(mode="router", connect=[], listen=["tcp/0.0.0.0:7447"])
    )
    # a Zenoh JSON5 config (e.g. deploy/zenoh/router-acl.json5: access control, user/password); empty: none
    zenoh_config: str = ""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument("--zenoh-config", help="Zenoh JSON5 config file: access control, authentication, TLS")


def router_config(settings: RouterSettings) -> zenoh.Config:
    """The router's Zenoh config: the file's, if any, with the settings' mode, endpoints and scouting on top."""
    ours = zenoh_config(settings.zenoh)
    if not settings.zenoh_config:
        return ours
    path = Path(settings.zenoh_config)
    if not path.is_file():
        raise ConfigError(f"router zenoh_config {path} does not exist")
    try:
        config = zenoh.Config.from_file(str(path))
        for key in SETTINGS_KEYS:
            config.insert_json5(key, ours.get_json(key))
    except zenoh.ZError as e:
        raise ConfigError(f"router zenoh_config {path}: {e}") from e
    return config


def main(args: argparse.Namespace) -> int:
    extra = {"zenoh": {"mode": "router"}} | ({"zenoh_config": args.zenoh_config} if args.zenoh_config else {})
    settings = settings_from_args(RouterSettings, "router", args, extra)
    setup_logging(settings.log_level)
    stop = stop_on_signals()
    config = router_config(settings)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as e:
        raise BusError(f"cannot start the router (listen={settings.zenoh.listen}): {e}") from e
    with session:
        access = json.loads(config.get_json("access_control/enabled"))
        log.info("router %s listening on %s (access control %s)", session.info.zid(), settings.zenoh.listen,
                 "on" if access else "off")  # fmt: skip
        stop.wait()
    return 0
