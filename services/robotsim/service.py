"""``timesight sim``: the simulated robot firmware bridge; ``timesight sim export``: the training dataset."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from services.robotsim.export import ExportOptions, Progress, export
from services.runtime import add_common_arguments, idle, run_service, settings_from_args
from shared.config import CommonSettings
from shared.lifecycle import setup_logging
from shared.world import shipped_worlds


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
    parser.add_argument("--world", help=f"world name ({', '.join(shipped_worlds())}) or file")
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
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--clean", action="store_true", help="no sensor noise (exact depth, no RGB noise)")
    ex.add_argument("--no-randomise", action="store_true", help="the worlds as written, no domain randomisation")


def main(args: argparse.Namespace) -> int:
    if args.sim_command == "export":
        return _export(args)
    return run_service("sim", settings_from_args(CommonSettings, "sim", args), idle)


def _export(args: argparse.Namespace) -> int:
    setup_logging("info")
    if args.frames <= 0:
        logging.getLogger("timesight.sim").error("--frames must be positive")
        return 2
    options = ExportOptions(
        worlds=tuple(w.strip() for w in args.export_worlds.split(",") if w.strip()),
        frames=args.frames,
        height=args.size[0],
        width=args.size[1],
        seed=args.seed,
        noise=not args.clean,
        randomise=not args.no_randomise,
    )
    export(args.out, options, Progress(args.frames, "export"))
    return 0
