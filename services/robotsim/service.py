"""``timesight sim``: the simulated robot firmware bridge; ``timesight sim export``: the training dataset."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from services.robotsim.bridge import Bridge
from services.robotsim.export import ExportOptions, Progress, export
from services.robotsim.settings import SimSettings
from services.runtime import add_common_arguments, run_service, settings_from_args
from shared.bus import Bus
from shared.lifecycle import setup_logging
from shared.world import WorldError, load_world, shipped_worlds


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"size {text!r} is not HxW, e.g. 240x320") from e
    if h <= 0 or w <= 0:
        raise argparse.ArgumentTypeError(f"size {text!r} must be positive")
    return h, w


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument("--world", help=f"world name ({', '.join(shipped_worlds())}) or file (setting: world)")
    parser.add_argument("--seed", type=int, help="random seed of the people and the sensor (setting: seed)")
    parser.add_argument("--time-scale", type=float, help="simulated seconds per wall second (setting: time_scale)")
    parser.add_argument("--frame-rate", type=float, help="RGB-D frames per wall second (setting: frame_rate_hz)")
    sub = parser.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    ex = sub.add_parser("export", help="write a panoptic scene-graph dataset (docs/DATASET.md)")
    ex.add_argument(
        "--world",
        "--worlds",
        dest="export_worlds",
        default=",".join(shipped_worlds()),
        help="comma-separated world names or files (default: every shipped world)",
    )
    ex.add_argument("--frames", type=int, required=True, help="number of frames")
    ex.add_argument("--out", type=Path, required=True, help="output directory")
    ex.add_argument("--size", type=_size, default=(480, 640), help="image size HxW (default 480x640)")
    ex.add_argument("--seed", dest="export_seed", type=int, default=0)
    ex.add_argument("--clean", action="store_true", help="no sensor noise (exact depth, no RGB noise)")
    ex.add_argument("--no-randomise", action="store_true", help="the worlds as written, no domain randomisation")
    ex.add_argument(
        "--robot-views",
        type=float,
        default=0.0,
        help="share of viewpoints from the robot's camera height, 0 to 1 (default 0)",
    )
    ex.add_argument(
        "--vary-furniture",
        action="store_true",
        help="a new furniture layout (sizes, places, headings) with every appearance (docs/DATASET.md)",
    )
    ex.add_argument("--workers", type=int, default=1, help="render in this many processes (default 1)")
    ex.add_argument("--resume", action="store_true", help="keep the frames already in --out, write the rest")


def main(args: argparse.Namespace) -> int:
    try:
        if args.sim_command == "export":
            return _export(args)
        return _run(args)
    except WorldError as e:
        print(f"timesight sim: {e}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    extra: dict[str, Any] = {}
    for flag, key in (
        ("world", "world"),
        ("seed", "seed"),
        ("time_scale", "time_scale"),
        ("frame_rate", "frame_rate_hz"),
    ):
        if getattr(args, flag) is not None:
            extra[key] = getattr(args, flag)
    settings = settings_from_args(SimSettings, "sim", args, extra)
    world = load_world(settings.world)

    def body(bus: Bus, stop: Any) -> None:
        bridge = Bridge(bus, settings, world)
        bus.declare_alive("sim")  # only now: goals can be received
        bridge.run(stop)

    return run_service("sim", settings, body, declare_alive=False)


def _export(args: argparse.Namespace) -> int:
    setup_logging("info")
    if args.frames <= 0:
        logging.getLogger("timesight.sim").error("--frames must be positive")
        return 2
    if not 0.0 <= args.robot_views <= 1.0:
        logging.getLogger("timesight.sim").error("--robot-views must be between 0 and 1, got %s", args.robot_views)
        return 2
    options = ExportOptions(
        worlds=tuple(w.strip() for w in args.export_worlds.split(",") if w.strip()),
        frames=args.frames,
        height=args.size[0],
        width=args.size[1],
        seed=args.export_seed,
        noise=not args.clean,
        randomise=not args.no_randomise,
        robot_views=args.robot_views,
        vary_furniture=args.vary_furniture,
    )
    export(args.out, options, Progress(args.frames, "export"), workers=args.workers, resume=args.resume)
    return 0
