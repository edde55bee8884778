"""Loads the golden maps of the shipped worlds (tests/planner/data, written by build_golden.py)."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec

from services.planner.mapview import MapView
from shared.messages import MapSnapshot

DATA = Path(__file__).parent / "data"
WORLDS = ("apartment", "office", "hospital")


def snapshot(world: str) -> MapSnapshot:
    return msgspec.json.decode((DATA / f"{world}.map.json").read_bytes(), type=MapSnapshot)


def scene(world: str) -> dict[str, tuple[float, float]]:
    raw = json.loads((DATA / f"{world}.scene.json").read_text())
    return {k: (float(v[0]), float(v[1])) for k, v in raw.items()}


def view(world: str) -> MapView:
    return MapView(snapshot(world), scene(world)["user_xy"])
