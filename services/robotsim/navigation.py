"""Occupancy grid of a world and A* paths through its doors (map frame x, y, metres)."""

from __future__ import annotations

import heapq
import itertools
import math

import cv2
import numpy as np
from numpy.typing import NDArray

from services.robotsim.scene import wall_pieces
from services.robotsim.shapes import PERSON_RADIUS_M
from shared.geometry import points_in_polygon
from shared.world import World

F64 = NDArray[np.float64]

_MOVES = [(dx, dy, math.hypot(dx, dy)) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]


class OccupancyGrid:
    """Cells the robot's centre may occupy: inside a room, ``radius_m`` clear of walls, furniture and the user."""

    def __init__(self, world: World, radius_m: float = 0.25, resolution_m: float = 0.05) -> None:
        self.resolution_m = resolution_m
        self.radius_m = radius_m
        x0, y0, x1, y1 = world.bounds()
        self.origin = (x0 - 0.5, y0 - 0.5)
        self.width = math.ceil((x1 - x0 + 1.0) / resolution_m)
        self.height = math.ceil((y1 - y0 + 1.0) / resolution_m)
        xs = self.origin[0] + (np.arange(self.width) + 0.5) * resolution_m
        ys = self.origin[1] + (np.arange(self.height) + 0.5) * resolution_m
        X, Y = np.meshgrid(xs, ys)
        pts = np.stack([X.ravel(), Y.ravel()], 1)
        inside = np.zeros(len(pts), dtype=bool)
        for room in world.room_specs:
            inside |= points_in_polygon(pts, room.polygon)
        obstacle = (~inside).reshape(self.height, self.width).astype(np.uint8)
        for w in wall_pieces(world):
            if not w.door:
                a, b = self.cell(w.start), self.cell(w.end)
                cv2.line(obstacle, (a[0], a[1]), (b[0], b[1]), 1, 1)
        for f in world.furniture:
            corners = np.array([self.cell(c) for c in f.footprint()], dtype=np.int32)
            cv2.fillConvexPoly(obstacle, corners, 1)
        user = self.cell(world.user.position)
        cv2.circle(obstacle, user, round(PERSON_RADIUS_M / resolution_m), 1, -1)
        free_space = (obstacle == 0).astype(np.uint8)
        self.clearance_m = cv2.distanceTransform(free_space, cv2.DIST_L2, 5).astype(np.float64) * resolution_m
        self.free: NDArray[np.bool_] = self.clearance_m > radius_m  # (height, width), row = y

    def cell(self, xy: F64 | list[float] | tuple[float, float]) -> tuple[int, int]:
        """Column, row of the cell holding map point ``xy`` (may lie outside the grid)."""
        return (
            math.floor((xy[0] - self.origin[0]) / self.resolution_m),
            math.floor((xy[1] - self.origin[1]) / self.resolution_m),
        )

    def centre(self, col: int, row: int) -> tuple[float, float]:
        return (
            self.origin[0] + (col + 0.5) * self.resolution_m,
            self.origin[1] + (row + 0.5) * self.resolution_m,
        )

    def is_free(self, xy: F64 | list[float] | tuple[float, float]) -> bool:
        c, r = self.cell(xy)
        return 0 <= c < self.width and 0 <= r < self.height and bool(self.free[r, c])

    def nearest_free(self, xy: F64 | list[float] | tuple[float, float], within_m: float) -> tuple[float, float] | None:
        """The free cell centre nearest ``xy`` within ``within_m``, or None."""
        if self.is_free(xy):
            return (float(xy[0]), float(xy[1]))
        c, r = self.cell(xy)
        k = math.ceil(within_m / self.resolution_m)
        r0, r1, c0, c1 = max(r - k, 0), min(r + k + 1, self.height), max(c - k, 0), min(c + k + 1, self.width)
        if r0 >= r1 or c0 >= c1:
            return None
        rows, cols = np.nonzero(self.free[r0:r1, c0:c1])
        if len(rows) == 0:
            return None
        d2 = (rows + r0 - r) ** 2 + (cols + c0 - c) ** 2
        best = int(np.argmin(d2))
        if math.sqrt(float(d2[best])) * self.resolution_m > within_m:
            return None
        return self.centre(int(cols[best] + c0), int(rows[best] + r0))

    def line_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """Whether the straight segment a-b stays on free cells (sampled at half a cell)."""
        n = max(2, math.ceil(math.dist(a, b) / (self.resolution_m / 2)))
        t = np.linspace(0.0, 1.0, n)
        xs = a[0] + t * (b[0] - a[0])
        ys = a[1] + t * (b[1] - a[1])
        cols = np.floor((xs - self.origin[0]) / self.resolution_m).astype(int)
        rows = np.floor((ys - self.origin[1]) / self.resolution_m).astype(int)
        ok = (cols >= 0) & (cols < self.width) & (rows >= 0) & (rows < self.height)
        return bool(ok.all() and self.free[rows, cols].all())

    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> list[tuple[float, float]] | None:
        """A* from ``start`` to ``goal`` over 8-connected free cells; a shortened waypoint list or None.

        The path starts at ``start`` and ends at ``goal``; both must lie on free cells.
        """
        if not (self.is_free(start) and self.is_free(goal)):
            return None
        s, g = self.cell(start), self.cell(goal)
        h = self.resolution_m
        best = {s: 0.0}
        parent: dict[tuple[int, int], tuple[int, int]] = {}
        frontier = [(math.dist(s, g) * h, 0.0, s)]
        free = self.free
        while frontier:
            _, cost, node = heapq.heappop(frontier)
            if node == g:
                break
            if cost > best.get(node, math.inf):
                continue
            c, r = node
            for dc, dr, step in _MOVES:
                nc, nr = c + dc, r + dr
                if not (0 <= nc < self.width and 0 <= nr < self.height) or not free[nr, nc]:
                    continue
                if dc and dr and not (free[r, nc] and free[nr, c]):
                    continue  # no corner cutting
                new = cost + step * h
                nxt = (nc, nr)
                if new < best.get(nxt, math.inf):
                    best[nxt] = new
                    parent[nxt] = node
                    heapq.heappush(frontier, (new + math.dist(nxt, g) * h, new, nxt))
        else:
            return None
        cells = [g]
        while cells[-1] != s:
            cells.append(parent[cells[-1]])
        points = [start, *[self.centre(c, r) for c, r in reversed(cells[1:-1])], goal]
        return self._shorten(points)

    def _shorten(self, points: list[tuple[float, float]]) -> list[tuple[float, float]]:
        """Drop waypoints a straight free segment can skip (string pulling)."""
        out = [points[0]]
        i = 0
        while i < len(points) - 1:
            j = len(points) - 1
            while j > i + 1 and not self.line_free(points[i], points[j]):
                j -= 1
            out.append(points[j])
            i = j
        return out


def path_length(points: list[tuple[float, float]]) -> float:
    return float(sum(math.dist(a, b) for a, b in itertools.pairwise(points)))
