"""Fixtures of the map-store tests: rooms, a seeded generator whose seed is reported on failure, a small scene."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from services.mapstore.events import EventLog, Publisher
from services.mapstore.graph import RoomGraph
from services.mapstore.identity import Identity
from services.mapstore.lifecycle import Lifecycle
from services.mapstore.relations import Relations
from services.mapstore.settings import CoreSettings
from services.mapstore.synthetic import Box, Renderer, look_at
from services.mapstore.tracks import TrackTable
from shared.messages import Detections, Room

SEED = 20261214
EYE = (0.4, 0.8, 1.5)  # the camera of the step tests, looking at AT across a table at (2, 2)
AT = (2.0, 2.0, 0.7)
TABLE = Box("table", "table", (2.0, 2.0, 0.4), (1.2, 0.8, 0.8), "brown")
BOTTLE = Box("bottle", "bottle", (2.2, 2.0, 0.9), (0.07, 0.07, 0.2), "blue")
CUP = Box("cup", "cup", (1.7, 2.1, 0.85), (0.08, 0.08, 0.1), "white")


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


@pytest.fixture
def settings() -> CoreSettings:
    return CoreSettings()


@pytest.fixture
def table(settings: CoreSettings, rng: np.random.Generator) -> TrackTable:
    """An empty track table of the default settings."""
    return TrackTable(settings, rng)


@pytest.fixture
def shoot(rng: np.random.Generator) -> Callable[..., Detections]:
    """``shoot(boxes, eye=EYE, at=AT, stamp_ns=0)``: the Detections of ``boxes`` seen from ``eye`` towards ``at``."""
    renderer = Renderer()

    def render(boxes: list[Box], eye: Sequence[float] = EYE, at: Sequence[float] = AT, stamp_ns: int = 0) -> Detections:
        return renderer.render(boxes, look_at(eye, at), rng, stamp_ns=stamp_ns)

    return render


@dataclass(frozen=True)
class Steps:
    """The stateful steps of one map, wired as MapCore wires them."""

    table: TrackTable
    log: EventLog
    publisher: Publisher
    relations: Relations
    identity: Identity
    lifecycle: Lifecycle


@pytest.fixture
def steps(table: TrackTable, rooms: list[Room]) -> Steps:
    log = EventLog()
    publisher = Publisher(table.settings, table, RoomGraph(rooms), log)
    relations = Relations(table.settings, log)
    identity = Identity(table, publisher, relations.evidence, log)
    return Steps(table, log, publisher, relations, identity, Lifecycle(table, publisher, relations.evidence, identity))
