"""Occupancy grid and A*: paths go through doors, and every shipped object can be reached."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import ndimage

from services.robotsim.navigation import OccupancyGrid, path_length
from services.robotsim.scene import objects_from_world
from shared.world import load_world

REACH_M = 0.8  # a little under the default arm reach


@pytest.mark.parametrize("name", ["apartment", "office", "hospital"])
def test_every_object_and_the_user_can_be_reached(name: str) -> None:
    world = load_world(name)
    grid = OccupancyGrid(world, radius_m=0.25)
    labels, _ = ndimage.label(grid.free)
    c, r = grid.cell(world.robot.pose[:2])
    assert grid.free[r, c], "the robot starts in collision"
    rows, cols = np.nonzero(labels == labels[r, c])
    xy = np.stack(
        [grid.origin[0] + (cols + 0.5) * grid.resolution_m, grid.origin[1] + (rows + 0.5) * grid.resolution_m], 1
    )
    for o in objects_from_world(world):
        gap = np.hypot(xy[:, 0] - o.base[0], xy[:, 1] - o.base[1]).min()
        assert gap <= REACH_M, f"{name}: {o.id} is {gap:.2f} m from where the robot can stand"
    user = world.user.position
    assert np.hypot(xy[:, 0] - user[0], xy[:, 1] - user[1]).min() < 0.8  # handover needs 1 m


def test_paths_go_through_doors_not_walls() -> None:
    world = load_world("apartment")
    grid = OccupancyGrid(world, radius_m=0.25)
    start, goal = (1.0, 2.8), (1.0, 5.6)  # kitchen to bedroom: the wall between needs the corridor
    assert not grid.line_free(start, goal)
    path = grid.plan(start, goal)
    assert path is not None and path[0] == start and path[-1] == goal
    assert all(grid.line_free(a, b) for a, b in itertools.pairwise(path))
    assert path_length(path) > math.dist(start, goal) + 0.5
    door_x = next(d.position[0] for d in world.doors if set(d.rooms) == {"kitchen", "corridor"})
    dense = np.concatenate([np.linspace(a, b, 50) for a, b in itertools.pairwise(path)])
    crossing = dense[np.abs(dense[:, 1] - 3.5) < 0.05]  # where the path crosses the kitchen's north wall
    assert len(crossing) and np.abs(crossing[:, 0] - door_x).max() < 0.45


def test_nearest_free_and_unreachable_goals() -> None:
    grid = OccupancyGrid(load_world("apartment"), radius_m=0.25)
    table = (2.3, 1.5)
    assert not grid.is_free(table)
    spot = grid.nearest_free(table, 1.0)
    assert spot is not None and grid.is_free(spot) and math.dist(spot, table) <= 1.0
    assert grid.nearest_free((50.0, 50.0), 1.0) is None
    assert grid.plan((2.0, 4.1), (50.0, 50.0)) is None
