"""SQLite persistence of task records and their event logs (blocking; one connection, one lock)."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

_SCHEMA = """
CREATE TABLE IF NOT EXISTS tasks (id TEXT PRIMARY KEY, created_ns INTEGER NOT NULL, state TEXT NOT NULL,
                                  record BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS events (task_id TEXT NOT NULL, seq INTEGER NOT NULL, event BLOB NOT NULL,
                                   PRIMARY KEY (task_id, seq));
"""


class TaskStore:
    """Tasks (JSON records, keyed by id) and their events in one SQLite file; ``":memory:"`` for a throwaway store."""

    def __init__(self, path: str | Path) -> None:
        if str(path) != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)

    def save_task(self, task_id: str, created_ns: int, state: str, record: bytes) -> None:
        with self._lock:
            self._db.execute(
                "INSERT INTO tasks (id, created_ns, state, record) VALUES (?, ?, ?, ?) "
                "ON CONFLICT(id) DO UPDATE SET state = excluded.state, record = excluded.record",
                (task_id, created_ns, state, record),
            )

    def load_tasks(self) -> list[bytes]:
        """Every stored record (JSON), oldest first."""
        with self._lock:
            rows = self._db.execute("SELECT record FROM tasks ORDER BY created_ns").fetchall()
        return [bytes(r[0]) for r in rows]

    def append_event(self, task_id: str, seq: int, event: bytes) -> None:
        with self._lock:
            self._db.execute("INSERT INTO events (task_id, seq, event) VALUES (?, ?, ?)", (task_id, seq, event))

    def events(self, task_id: str, after: int = 0) -> list[bytes]:
        """The task's events (JSON) with ``seq > after``, in order."""
        with self._lock:
            rows = self._db.execute(
                "SELECT event FROM events WHERE task_id = ? AND seq > ? ORDER BY seq", (task_id, after)
            ).fetchall()
        return [bytes(r[0]) for r in rows]

    def last_seq(self, task_id: str) -> int:
        with self._lock:
            row = self._db.execute("SELECT MAX(seq) FROM events WHERE task_id = ?", (task_id,)).fetchone()
        return int(row[0] or 0)

    def close(self) -> None:
        with self._lock:
            self._db.close()
