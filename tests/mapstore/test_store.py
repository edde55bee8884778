"""The SQLite journal: atomic commits, restore, and refusal of files that are not ours."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from services.mapstore.store import MapStore, StoreError
from shared.messages import MapEvent
from tests.shared.factories import map_object


def events(first: int, n: int) -> list[MapEvent]:
    return [
        MapEvent(revision=r, kind="object_updated", payload=map_object(r), stamp_ns=r) for r in range(first, first + n)
    ]


def test_commit_restore_and_replay(tmp_path: Path) -> None:
    path = tmp_path / "map.sqlite"
    store = MapStore(path, "r1")
    assert store.latest_state() is None
    store.commit(events(1, 3), 3, b"state-at-3")
    store.commit(events(4, 2), 5, b"state-at-5")
    store.close()
    again = MapStore(path, "r1")
    assert again.latest_state() == (5, b"state-at-5")
    assert [e.revision for e in again.events_after(2)] == [3, 4, 5]
    assert again.events_after(1)[0] == events(2, 1)[0]
    again.close()


def test_events_without_a_state_follow_the_latest_state(tmp_path: Path) -> None:
    path = tmp_path / "map.sqlite"
    store = MapStore(path, "r1")
    store.commit(events(1, 3), 3, b"state-at-3")
    store.commit(events(4, 2), 5, None)  # events only: a restore re-applies them on top of revision 3
    store.commit(events(6, 1), 6, None)
    store.close()
    again = MapStore(path, "r1")
    assert again.latest_state() == (3, b"state-at-3")
    assert again.events_after(3) == events(4, 3)
    again.close()


def test_trimming_keeps_every_event_after_the_latest_state(tmp_path: Path) -> None:
    store = MapStore(tmp_path / "map.sqlite", "r1", keep_events=10)
    store.commit(events(1, 5), 5, b"state-at-5")
    store.commit(events(6, 995), 1000, None)  # a trimming revision, 995 events after the state
    assert store.latest_state() == (5, b"state-at-5")
    assert [e.revision for e in store.events_after(5)] == list(range(6, 1001))
    store.commit(events(1001, 1000), 2000, b"state-at-2000")
    assert store.oldest_revision() == 1991  # with a fresh state, the old events go
    store.close()


def test_a_failed_commit_leaves_nothing_behind(tmp_path: Path) -> None:
    store = MapStore(tmp_path / "map.sqlite", "r1")
    store.commit(events(1, 2), 2, b"two")
    with pytest.raises(sqlite3.IntegrityError):
        store.commit(events(3, 1) + events(2, 1), 3, b"three")  # revision 2 again: the batch is refused whole
    assert store.latest_state() == (2, b"two")
    assert [e.revision for e in store.events_after(0)] == [1, 2]


def test_reset_forgets_the_map(tmp_path: Path) -> None:
    store = MapStore(tmp_path / "map.sqlite", "r1")
    store.commit(events(1, 2), 2, b"two")
    store.reset()
    assert store.latest_state() is None and store.events_after(0) == []


def test_a_file_that_is_not_sqlite_is_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "notes.sqlite"
    path.write_bytes(b"my precious notes, not a database\n" * 100)
    before = path.read_bytes()
    with pytest.raises(StoreError, match="not an SQLite database"):
        MapStore(path, "r1")
    assert path.read_bytes() == before


def test_another_programs_database_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.sqlite"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE invoices (id INTEGER)")
    db.commit()
    db.close()
    with pytest.raises(StoreError, match="another program's SQLite database"):
        MapStore(path, "r1")


def test_another_robots_map_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "map.sqlite"
    MapStore(path, "r1").close()
    with pytest.raises(StoreError, match="robot 'r1', not 'r2'"):
        MapStore(path, "r2")


def test_a_corrupt_database_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "map.sqlite"
    store = MapStore(path, "r1")
    for i in range(50):
        store.commit(events(1 + 20 * i, 20), 20 * (i + 1), b"x" * 5000)
    store.close()
    data = bytearray(path.read_bytes())
    for offset in range(4096 + 100, len(data), 4096):  # scribble over every page but the header
        data[offset : offset + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError):
        MapStore(path, "r1")
