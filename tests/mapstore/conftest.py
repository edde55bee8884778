"""Fixtures of the map-store tests: rooms, a seeded generator whose seed is reported on failure."""

from __future__ import annotations

import numpy as np
import pytest

from shared.messages import Room

SEED = 20261214


@pytest.fixture
def seed(request: pytest.FixtureRequest) -> int:
    """The test's seed; pytest shows it among the failing test's locals with -l, and here in its report."""
    request.node.user_properties.append(("seed", SEED))
    return SEED


@pytest.fixture
def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


@pytest.fixture
def rooms() -> list[Room]:
    """Kitchen (0..4 m) and hall (4..8 m) in a row, joined by a door; a study off the hall."""
    return [
        Room(id="kitchen", name="Kitchen", polygon=[[0, 0], [4, 0], [4, 4], [0, 4]], connected=["hall"]),
        Room(id="hall", name="Hall", polygon=[[4, 0], [8, 0], [8, 4], [4, 4]], connected=["kitchen", "study"]),
        Room(id="study", name="Study", polygon=[[4, 4], [8, 4], [8, 8], [4, 8]], connected=["hall"]),
    ]
