"""``timesight mapstore``: holds its liveliness token until its issue lands the real service."""

from __future__ import annotations

import argparse

from services.runtime import add_common_arguments, idle, run_service, settings_from_args
from shared.config import CommonSettings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)


def main(args: argparse.Namespace) -> int:
    return run_service("mapstore", settings_from_args(CommonSettings, "mapstore", args), idle)
