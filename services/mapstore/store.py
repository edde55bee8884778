"""SQLite persistence of one robot's map: a journal of MapEvents and snapshots of the core's state.

Write-ahead: every batch of events is committed, in one transaction, *before* the events are published
or served, so whatever a client has seen (an acknowledged revision) is on disk and a restart, even
after ``kill -9``, resumes at exactly that revision. A batch may carry the core state at its revision
(a snapshot) or not; restoring loads the latest snapshot and re-applies the journalled events after it
(:meth:`services.mapstore.core.MapCore.replay_updates`), so the journal keeps every event after the
latest snapshot. The database is in WAL mode; ``synchronous=NORMAL`` survives process crashes (FULL
also survives power loss, at a higher cost per commit).

A file that is not SQLite, is another program's database, belongs to another robot or comes from a
newer version is refused with :class:`StoreError` and never modified.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Literal

import msgspec

from shared.messages import MapEvent

FORMAT = "timesight-mapstore"
SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE events (revision INTEGER PRIMARY KEY, stamp_ns INTEGER NOT NULL, kind TEXT NOT NULL, event BLOB NOT NULL);
CREATE TABLE state (id INTEGER PRIMARY KEY CHECK (id = 1), revision INTEGER NOT NULL, core BLOB NOT NULL);
"""


class StoreError(RuntimeError):
    """The database cannot be used; the message says which file and why."""


class JournalReader:
    """Reads of a map database that a :class:`MapStore` (in this or another process) writes; thread-safe.

    WAL mode lets it read committed batches while the writer goes on.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._decoder = msgspec.msgpack.Decoder(MapEvent)

    def latest_state(self) -> tuple[int, bytes] | None:
        """(revision, core state) of the latest snapshot, or None for an empty map.

        Events journalled after that revision (:meth:`events_after`) bring it to the last committed one.
        """
        with self._lock:
            row = self._db.execute("SELECT revision, core FROM state WHERE id = 1").fetchone()
        return None if row is None else (int(row[0]), bytes(row[1]))

    def events_after(self, revision: int, limit: int = 10_000) -> list[MapEvent]:
        """Journalled events with a revision above ``revision``, oldest first."""
        with self._lock:
            rows = self._db.execute(
                "SELECT event FROM events WHERE revision > ? ORDER BY revision LIMIT ?", (revision, limit)
            ).fetchall()
        return [self._decoder.decode(r[0]) for r in rows]

    def oldest_revision(self) -> int:
        with self._lock:
            row = self._db.execute("SELECT MIN(revision) FROM events").fetchone()
        return int(row[0]) if row[0] is not None else 0

    def iter_events(self) -> Iterator[MapEvent]:
        yield from self.events_after(0, limit=1 << 62)

    def close(self) -> None:
        with self._lock:
            self._db.close()


class MapStore(JournalReader):
    """The journal of one robot's map in one SQLite file (thread-safe; one writer process)."""

    def __init__(
        self, path: Path, robot: str, synchronous: Literal["NORMAL", "FULL"] = "NORMAL", keep_events: int = 100_000
    ) -> None:
        self.path = Path(path)
        self.robot = robot
        self.keep_events = keep_events
        self._lock = threading.Lock()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        if not fresh:
            self._check_foreign_file()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        try:
            self._open(fresh, synchronous)
        except sqlite3.DatabaseError as e:
            self._db.close()
            raise StoreError(f"{self.path} is not a usable SQLite database ({e}); refusing to touch it") from e
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder = msgspec.msgpack.Decoder(MapEvent)

    def _check_foreign_file(self) -> None:
        with open(self.path, "rb") as f:
            header = f.read(16)
        if header != b"SQLite format 3\x00":
            raise StoreError(
                f"{self.path} is not an SQLite database; refusing to overwrite it (move it away or pick another path)"
            )

    def _open(self, fresh: bool, synchronous: str) -> None:
        db = self._db
        db.execute("PRAGMA journal_mode=WAL")
        db.execute(f"PRAGMA synchronous={synchronous}")
        if fresh:
            db.executescript("BEGIN;" + _SCHEMA + "COMMIT;")
            db.executemany(
                "INSERT INTO meta VALUES (?, ?)",
                [("format", FORMAT), ("schema_version", str(SCHEMA_VERSION)), ("robot", self.robot)],
            )
            return
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if not {"meta", "events", "state"} <= tables:
            raise StoreError(f"{self.path} is another program's SQLite database (tables {sorted(tables)}); refusing it")
        meta = dict(db.execute("SELECT key, value FROM meta").fetchall())
        if meta.get("format") != FORMAT:
            raise StoreError(f"{self.path} is not a timesight map database (format {meta.get('format')!r})")
        if int(meta.get("schema_version", "0")) > SCHEMA_VERSION:
            raise StoreError(
                f"{self.path} was written by a newer timesight (schema {meta['schema_version']} > {SCHEMA_VERSION})"
            )
        if meta.get("robot") != self.robot:
            raise StoreError(f"{self.path} holds the map of robot {meta.get('robot')!r}, not {self.robot!r}")
        check = db.execute("PRAGMA quick_check").fetchone()[0]
        if check != "ok":
            raise StoreError(f"{self.path} is corrupt ({check}); refusing it")

    # ----------------------------------------------------------------------------- writes

    def commit(self, events: Sequence[MapEvent], revision: int, core_state: bytes | None) -> None:
        """Journal ``events`` and, unless None, the core state at ``revision`` after them, atomically.

        Blocks for the commit. Without a state, the events after the latest snapshot must be re-applicable.
        """
        rows = [(e.revision, e.stamp_ns, e.kind, self._encoder.encode(e)) for e in events]
        with self._lock:
            db = self._db
            db.execute("BEGIN IMMEDIATE")
            try:
                db.executemany("INSERT INTO events VALUES (?, ?, ?, ?)", rows)
                if core_state is not None:
                    db.execute("INSERT OR REPLACE INTO state VALUES (1, ?, ?)", (revision, core_state))
                if self.keep_events and revision % 1000 == 0:
                    # never the events after the latest snapshot: a restore re-applies them
                    db.execute(
                        "DELETE FROM events WHERE revision <= MIN(?, COALESCE((SELECT revision FROM state), 0))",
                        (revision - self.keep_events,),
                    )
                db.execute("COMMIT")
            except BaseException:
                db.execute("ROLLBACK")
                raise

    def reset(self) -> None:
        """Forget the whole map (admin)."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.execute("DELETE FROM events")
            self._db.execute("DELETE FROM state")
            self._db.execute("COMMIT")
