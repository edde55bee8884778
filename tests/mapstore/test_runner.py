"""MapRunner without a bus: what is journalled when, and restores from a state plus the events after it."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from services.mapstore.core import MapCore, replay
from services.mapstore.runner import Inbox, MapRunner
from services.mapstore.settings import CoreSettings
from services.mapstore.store import MapStore
from services.mapstore.synthetic import Renderer, look_at
from shared.messages import Detections, MapEvent, RobotState, Room
from tests.mapstore.test_core import AT, BOTTLE, CUP, EYE, STEP_NS, TABLE


def frames(seed: int, n: int, start: int = 0, boxes: tuple = (TABLE, BOTTLE, CUP)) -> Iterator[Detections]:
    renderer = Renderer()
    rng = np.random.default_rng(seed)
    for k in range(start, start + n):
        T = look_at([EYE[0], EYE[1] + 0.15 * np.sin(0.7 * k), EYE[2]], AT)
        yield renderer.render(boxes, T, rng, seq=k, stamp_ns=k * STEP_NS, relations=[("bottle", "on", "table", 0.9)])


def runner(rooms: list[Room], path: Path, **kw: object) -> MapRunner:
    return MapRunner(rooms, CoreSettings(), MapStore(path, "r1"), seed=1, **kw)  # type: ignore[arg-type]


def test_a_crash_restores_the_state_plus_the_events_after_it(rooms: list[Room], seed: int, tmp_path: Path) -> None:
    db = tmp_path / "map.sqlite"
    r = runner(rooms, db, snapshot_every_revisions=10_000, snapshot_interval_s=1e9)
    events: list[MapEvent] = []
    for det in frames(seed, 40):
        events += r.apply(det)
    stored = r.store.latest_state()
    assert stored is not None
    state_revision = stored[0]
    # updates after the last structural event went to the journal alone
    assert state_revision < r.core.revision, "no events-only batch: the test would not exercise the replay"
    assert all(e.kind == "object_updated" for e in events if e.revision > state_revision)
    before = r.snapshot()
    r.store.close()  # kill -9: no stop(), nothing more written
    again = runner(rooms, db)
    after = again.snapshot()
    assert after.revision == before.revision
    assert after.objects == before.objects and after.relations == before.relations
    objects, relations = replay(again.store.events_after(0, limit=1 << 30))
    assert objects == {o.id: o for o in after.objects}
    assert relations == {(x.subject, x.predicate, x.object): x for x in after.relations}
    # it maps on from there without adding or removing anything
    more: list[MapEvent] = []
    for det in frames(seed + 1, 10, start=40):
        more += again.apply(det)
    assert not any(e.kind in ("object_added", "object_removed") for e in more)
    assert [e.revision for e in more] == list(range(before.revision + 1, before.revision + 1 + len(more)))
    again.stop()
    assert again.store.latest_state() == (again.core.revision, again.core.export_state())  # stop stores the state
    again.store.close()


def test_structural_events_are_journalled_with_the_state(rooms: list[Room], seed: int, tmp_path: Path) -> None:
    r = runner(rooms, tmp_path / "map.sqlite", snapshot_every_revisions=10_000, snapshot_interval_s=1e9)
    for det in frames(seed, 12):
        r.apply(det)
    gone = replace(BOTTLE, centre=(1.5, 1.8, 0.9))  # the bottle moves: object_moved needs the state
    for det in frames(seed, 4, start=12, boxes=(TABLE, gone, CUP)):
        events = r.apply(det)
        stored = r.store.latest_state()
        assert stored is not None
        if any(e.kind != "object_updated" for e in events):
            assert stored[0] == r.core.revision
    r.store.close()


def test_the_state_is_journalled_at_least_every_n_revisions(rooms: list[Room], seed: int, tmp_path: Path) -> None:
    r = runner(rooms, tmp_path / "map.sqlite", snapshot_every_revisions=3, snapshot_interval_s=1e9)
    for det in frames(seed, 40):
        r.apply(det)
        stored = r.store.latest_state()
        assert (stored is None and r.core.revision == 0) or (stored is not None and r.core.revision - stored[0] < 3)
    r.store.close()


def test_replay_refuses_an_event_it_cannot_redo(rooms: list[Room], seed: int) -> None:
    core = MapCore(rooms, CoreSettings(), np.random.default_rng(seed))
    events: list[MapEvent] = []
    for det in frames(seed, 6):
        events += core.apply_detections(det)
    empty = MapCore(rooms, CoreSettings(), np.random.default_rng(seed))
    with pytest.raises(ValueError, match="cannot be re-applied"):
        empty.replay_updates(events)  # object_added: only a state brings an object into being
    with pytest.raises(ValueError, match="gap"):
        empty.replay_updates(events[1:])


def test_readers_get_the_committed_snapshot_without_the_mapping_lock(
    rooms: list[Room], seed: int, tmp_path: Path
) -> None:
    r = runner(rooms, tmp_path / "map.sqlite")
    for det in frames(seed, 6):
        r.apply(det)
    first = r.cached()
    assert first.snapshot.revision == r.core.revision and r.cached() is first  # encoded once per revision
    with r._lock:  # the worker is mid-frame
        assert r.cached() is first and r.snapshot() is first.snapshot
    r.store.close()


def test_the_inbox_keeps_the_newest_detections_and_every_robot_state(seed: int) -> None:
    dets = list(frames(seed, 6))
    states = [RobotState(robot="r1", stamp_ns=k, T_map_base=np.eye(4).ravel().tolist()) for k in range(3)]
    inbox = Inbox(max_detections=2)
    overwritten = [inbox.put_detections(dets[0]), inbox.put_detections(dets[1])]
    inbox.put_state(states[0])
    overwritten += [inbox.put_detections(d) for d in dets[2:5]]  # pushes out dets 0, 1 and 2
    inbox.put_state(states[1])
    inbox.put_state(states[2])
    overwritten.append(inbox.put_detections(dets[5]))  # pushes out dets 3
    assert overwritten == [False, False, True, True, True, True]
    assert inbox.pending() == 5
    inbox.close()  # the worker still gets what is queued, in arrival order, then None
    got = [inbox.get() for _ in range(6)]
    assert got == [states[0], dets[4], states[1], states[2], dets[5], None]
