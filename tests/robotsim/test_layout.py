"""Furniture layout randomisation: new layouts of the shipped worlds that are still valid worlds."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from msgspec.structs import replace

from services.cli import main as cli_main
from services.robotsim.layout import CLEARANCE_M, DOOR_DEPTH_M, SIZE_HIGH, SIZE_LOW, _overlap, vary_layout
from shared.world import load_world, shipped_worlds, validate_world

CELL_M = 0.01


def _raster(world_bounds: tuple[float, float, float, float], corners: np.ndarray) -> np.ndarray:
    """A 1 cm occupancy image of one convex footprint (an independent check of the overlap test)."""
    x0, y0, x1, y1 = world_bounds
    image = np.zeros((math.ceil((y1 - y0) / CELL_M) + 2, math.ceil((x1 - x0) / CELL_M) + 2), np.uint8)
    cells = np.round((corners - [x0, y0]) / CELL_M).astype(np.int32)
    cv2.fillConvexPoly(image, cells, 1)
    return image


@pytest.mark.parametrize("name", shipped_worlds())
def test_layouts_are_valid_worlds_with_every_piece_clear_of_the_others(name: str) -> None:
    world = load_world(name)
    rng = np.random.default_rng(7)
    moved = 0
    for _ in range(10):
        varied = vary_layout(world, rng)
        validate_world(varied, name)  # rooms, footprints inside them, objects on their surfaces
        rasters = [_raster(world.bounds(), f.footprint()) for f in varied.furniture]
        kept = [a == b for a, b in zip(varied.furniture, world.furniture, strict=True)]
        for i, j in itertools.combinations(range(len(rasters)), 2):
            if not (kept[i] and kept[j]):  # two pieces as written may touch (the office's meeting table and sofa)
                assert not (rasters[i] & rasters[j]).any(), (varied.furniture[i].id, varied.furniture[j].id)
        for before, after in zip(world.furniture, varied.furniture, strict=True):
            # only the place, size and heading change
            assert replace(after, position=before.position, size=before.size, yaw_deg=before.yaw_deg) == before
            assert world.room_of(after.position) == world.room_of(before.position)
            if after != before:  # a piece that found no place stays as written
                moved += 1
                ratio = np.asarray(after.size) / np.asarray(before.size)
                assert np.all(ratio >= np.array(SIZE_LOW) - 1e-9) and np.all(ratio <= np.array(SIZE_HIGH) + 1e-9)
        for o_before, o_after in zip(world.objects, varied.objects, strict=True):
            assert replace(o_after, at=o_before.at) == o_before  # only the place on the resized surface changes
    assert moved >= 0.8 * 10 * len(world.furniture)  # nearly every piece finds a new place


def test_layouts_keep_doorways_clear() -> None:
    world = load_world("office")
    rng = np.random.default_rng(1)
    original = {f.id: f for f in world.furniture}
    for _ in range(10):
        for f in vary_layout(world, rng).furniture:
            if f == original[f.id]:
                continue
            piece = _raster(world.bounds(), f.footprint())
            for d in world.doors:
                side = max(d.width_m / 2, DOOR_DEPTH_M)
                door = np.asarray(d.position) + np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * side
                assert not (piece & _raster(world.bounds(), door)).any(), (f.id, d.position)


def test_overlap_is_a_separating_axis_test() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert _overlap(square, square + 0.5)
    assert not _overlap(square, square + np.array([1.0, 0.0]))  # touching edges
    assert not _overlap(square, square + np.array([1.0 + CLEARANCE_M, 0.0]))
    # a diamond whose bounding box overlaps the square's corner but which only the diamond's axes separate
    diamond = np.array([[0.0, -0.5], [0.5, 0.0], [0.0, 0.5], [-0.5, 0.0]])
    assert not _overlap(square, diamond + 1.45)  # its edge x + y = 2.4 passes the corner (1, 1)
    assert _overlap(square, diamond + 1.2)  # x + y = 1.9 cuts the corner off


def test_export_varies_the_furniture_only_when_asked(tmp_path: Path) -> None:
    args = ["sim", "export", "--world", "office", "--frames", "8", "--size", "60x80", "--seed", "4"]
    assert cli_main([*args, "--out", str(tmp_path / "plain")]) == 0
    assert cli_main([*args, "--out", str(tmp_path / "varied"), "--vary-furniture"]) == 0
    assert cli_main([*args, "--out", str(tmp_path / "again"), "--vary-furniture", "--workers", "2"]) == 0
    meta = json.loads((tmp_path / "varied" / "meta.json").read_text())
    assert meta["vary_furniture"] is True
    assert json.loads((tmp_path / "plain" / "meta.json").read_text())["vary_furniture"] is False
    varied, again = tmp_path / "varied" / "frames", tmp_path / "again" / "frames"
    names = sorted(p.name for p in varied.iterdir())
    for name in names:  # the layout is drawn per appearance block, so it does not depend on the workers
        assert (again / name).read_bytes() == (varied / name).read_bytes(), name
    same = [n for n in names if (tmp_path / "plain" / "frames" / n).read_bytes() == (varied / n).read_bytes()]
    assert not [n for n in same if n.endswith(".rgb.png")]  # same appearance and views, other furniture
