"""The stored map state: a state written by this format's first MapCore still loads and re-exports unchanged."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from services.mapstore.core import MapCore
from services.mapstore.persistence import STATE_VERSION, CoreState
from services.mapstore.settings import CoreSettings
from shared.messages import Room

GOLDEN = Path(__file__).parent / "data" / "state_v1.msgpack"  # 8 frames of a table, a bottle and a cup
ROOMS = [
    Room(id="kitchen", name="Kitchen", polygon=[[0, 0], [4, 0], [4, 4], [0, 4]], connected=["hall"]),
    Room(id="hall", name="Hall", polygon=[[4, 0], [8, 0], [8, 4], [4, 4]], connected=["kitchen"]),
]
SETTINGS = CoreSettings(particles=50, points_per_track=8)


def test_a_stored_state_loads_and_exports_byte_for_byte() -> None:
    data = GOLDEN.read_bytes()
    core = MapCore.import_state(data, ROOMS, SETTINGS, np.random.default_rng(0))
    assert core.export_state() == data
    snap = core.snapshot()
    assert snap.revision == 13 and core.track_count() == 3
    assert [(o.id, o.state, o.room) for o in snap.objects] == [
        ("bottle-1", "present", "kitchen"),
        ("cup-1", "present", "kitchen"),
        ("table-1", "present", "kitchen"),
    ]
    assert ("bottle-1", "on", "table-1") in {(r.subject, r.predicate, r.object) for r in snap.relations}


def test_a_restored_core_keeps_mapping_with_the_stored_ids() -> None:
    core = MapCore.import_state(GOLDEN.read_bytes(), ROOMS, SETTINGS, np.random.default_rng(0))
    state = msgspec.msgpack.decode(GOLDEN.read_bytes(), type=CoreState)
    assert state.next_key == core._table.next_key and state.id_counters == {"table": 1, "bottle": 1, "cup": 1}
    bottle = next(t for t in state.tracks if t.id == "bottle-1")
    np.testing.assert_allclose(core._table.mean(core._tracks[bottle.key]), bottle.mean)


def test_another_version_is_refused_with_its_number() -> None:
    state = msgspec.msgpack.decode(GOLDEN.read_bytes(), type=CoreState)
    newer = msgspec.msgpack.encode(msgspec.structs.replace(state, version=STATE_VERSION + 1))
    with pytest.raises(ValueError, match=f"version {STATE_VERSION + 1}"):
        MapCore.import_state(newer, ROOMS, SETTINGS, np.random.default_rng(0))
