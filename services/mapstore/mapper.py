"""The mapping worker in a child process, and the HTTP front's handle on it.

Mapping a frame (association, particle filters, journal) is CPU-bound Python. In the process that
serves HTTP it shared one interpreter lock with the request handlers, and four busy HTTP clients
about doubled the Detections -> MapEvent latency (bench/mapstore.py). So ``timesight mapstore`` runs
its :class:`~services.mapstore.runner.MapRunner` in a child process with its own Zenoh session: the
child subscribes to Detections and RobotState, journals, publishes MapEvents and answers the map
queryable exactly as before; after each committed batch it sends the events and the snapshot's JSON
to the front over a pipe. The front (:class:`MapperProcess`) serves HTTP and SSE from the latest
snapshot it received, replays SSE history from the SQLite journal (read-only), and forwards the admin
operations. A revision the front serves has been committed by the child first, so "acknowledged"
keeps its meaning.

Lifecycles: the child dies with the front (``PR_SET_PDEATHSIG`` on Linux, and end-of-pipe anywhere),
so a ``kill -9`` of the service never leaves a second writer on the database. If the child dies, the
front restarts it on the same database (it restores the last acknowledged revision), up to
``MAX_RESTARTS`` times a minute; past that it gives up and the service stops with an error.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path

import msgspec

from services.mapstore.graph import RoomGraph
from services.mapstore.runner import CachedSnapshot, EventListener, Input, MappingCounts
from services.mapstore.settings import MapstoreSettings
from services.mapstore.store import JournalReader, StoreError
from shared.messages import MapEvent, MapSnapshot, RobotState, Room

log = logging.getLogger("timesight.mapstore")

MAX_RESTARTS = 5  # child restarts within RESTART_WINDOW_S before the front gives up
RESTART_WINDOW_S = 60.0
STATS_PERIOD_S = 1.0  # the child reports its counters (and the robot's state) at least this often
REPORT_MIN_PERIOD_S = 0.05  # ... and after an applied input (a new RobotState, frames_applied) at most this often


class MapperUnavailable(RuntimeError):
    """The mapping process cannot answer right now (it died and is being restarted)."""


# ------------------------------------------------------------------------------------ pipe messages
class Stats(msgspec.Struct, frozen=True):
    frames_applied: int
    last_apply_ms: float
    bus: dict[str, dict[str, int]]  # BusMetrics.snapshot() of the child's Zenoh session
    robot: RobotState | None  # the latest RobotState applied
    counts: MappingCounts = msgspec.field(default_factory=MappingCounts)


class Ready(msgspec.Struct, frozen=True, tag="ready"):
    snapshot: bytes  # MapSnapshot JSON
    stats: Stats


class Batch(msgspec.Struct, frozen=True, tag="batch"):
    events: list[MapEvent]
    snapshot: bytes
    stats: Stats


class Report(msgspec.Struct, frozen=True, tag="stats"):
    stats: Stats


class Reply(msgspec.Struct, frozen=True, tag="reply"):
    id: int
    events: list[MapEvent]


class Failed(msgspec.Struct, frozen=True, tag="failed"):
    message: str  # the child could not start (e.g. a refused database)


class RemoveObject(msgspec.Struct, frozen=True, tag="remove"):
    id: int
    object_id: str


class Reset(msgspec.Struct, frozen=True, tag="reset"):
    id: int
    rooms: list[Room] | None


class Stop(msgspec.Struct, frozen=True, tag="stop"):
    pass


Up = Ready | Batch | Report | Reply | Failed
Down = RemoveObject | Reset | Stop


# ------------------------------------------------------------------------------------- the child
def _raise_priority(nice: int) -> None:
    """Run the mapping process (and every thread it starts later) at ``nice``.

    Mapping a frame takes a few ms, at most at the Detections rate, so a higher priority costs the rest of
    the host little; without it a CPU-busy host (HTTP clients, perception) queues each frame behind them.
    Going below nice 0 needs CAP_SYS_NICE or a RLIMIT_NICE that allows it (deploy/docker-compose.yml sets
    the latter); without either the process keeps the priority it has, with a warning.
    """
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if nice == current:
        return
    # Linux keeps a niceness per thread: set this one (the threads it starts inherit it) and those already
    # running (numpy's BLAS pool)
    tasks = Path("/proc/self/task")
    threads = [int(t.name) for t in tasks.iterdir()] if tasks.is_dir() else [0]
    try:
        for tid in threads:
            with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
                os.setpriority(os.PRIO_PROCESS, tid, nice)
    except OSError as e:
        log.warning(
            "mapping stays at nice %d: raising it to %d was refused (%s); it needs CAP_SYS_NICE or RLIMIT_NICE >= %d "
            "(docker: ulimits nice), or set mapping_nice = %d. On a CPU-busy host MapEvents then wait longer",
            current, nice, e.strerror, 20 - nice, current,
        )  # fmt: skip
        return
    log.info("mapping runs at nice %d", nice)


def _die_with_parent(parent: int) -> None:
    """Ask Linux to SIGKILL this process when the front dies (no-op elsewhere: end-of-pipe covers it)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the front died before the request took effect
        os._exit(1)


def child_main(conn: Connection, settings_json: bytes, parent: int) -> None:
    """Entry point of the mapping process: a MapRunner on its own Zenoh session, driven by the front."""
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the front stops us
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from services.mapstore.runner import MapRunner, world_rooms
    from services.mapstore.store import MapStore
    from shared.bus import Bus
    from shared.lifecycle import setup_logging

    settings = msgspec.json.decode(settings_json, type=MapstoreSettings)
    setup_logging(settings.log_level)
    _raise_priority(settings.mapping_nice)  # before any thread starts: they inherit it
    encoder = msgspec.msgpack.Encoder()
    decoder = msgspec.msgpack.Decoder(Down)
    send_lock = threading.Lock()

    sent_at = [0.0]

    def send(msg: Up) -> None:
        with send_lock:
            conn.send_bytes(encoder.encode(msg))
            sent_at[0] = time.monotonic()

    try:
        store = MapStore(Path(settings.database), settings.robot, settings.synchronous)
    except StoreError as e:
        send(Failed(str(e)))
        return
    try:
        runner = MapRunner(
            world_rooms(settings.world), settings.core, store, settings.seed,
            settings.snapshot_every_revisions, settings.snapshot_interval_s,
        )  # fmt: skip
        with Bus.open(settings) as bus:

            def stats() -> Stats:
                return Stats(
                    runner.frames_applied, runner.last_apply_ms, bus.metrics.snapshot(), runner.robot_state,
                    runner.counts(),
                )  # fmt: skip

            def on_input(msg: Input) -> None:  # the robot and frames_applied: at most every REPORT_MIN_PERIOD_S
                if time.monotonic() - sent_at[0] >= REPORT_MIN_PERIOD_S:
                    send(Report(stats()))

            # both on the worker thread, after the input is journalled and its events published
            runner.add_listener(lambda events: send(Batch(events, runner.cached().json, stats())))
            runner.input_listener = on_input
            runner.attach(bus)
            send(Ready(runner.cached().json, stats()))
            while True:
                if not conn.poll(STATS_PERIOD_S):
                    send(Report(stats()))
                    continue
                try:
                    msg = decoder.decode(conn.recv_bytes())
                except EOFError:
                    log.warning("the mapstore front went away; stopping the mapping process")
                    break
                if isinstance(msg, Stop):
                    break
                if isinstance(msg, RemoveObject):
                    send(Reply(msg.id, runner.remove_object(msg.object_id)))
                else:
                    send(Reply(msg.id, runner.reset(msg.rooms)))
            runner.stop()
    finally:
        store.close()


# ------------------------------------------------------------------------------------- the front
class MapperProcess:
    """The front's view of the map (a :class:`~services.mapstore.runner.MapSource`), kept by a child
    process that maps. ``start()`` returns once the child has restored the map and subscribed;
    listeners run on the link thread with each committed batch, in revision order."""

    def __init__(self, settings: MapstoreSettings, on_fatal: Callable[[], None] = lambda: None) -> None:
        self.settings = settings  # with an absolute database path
        self.on_fatal = on_fatal
        self.robot_state: RobotState | None = None
        self.frames_applied = 0
        self.last_apply_ms = 0.0
        self.bus_stats: dict[str, dict[str, int]] = {"received": {}, "dropped": {}}
        self.mapping_counts = MappingCounts()
        self.failed: str | None = None  # why the child could not run (the service then stops)
        self._store_refused = False  # ... because it refused the database
        self._cached: CachedSnapshot | None = None
        self._rooms: tuple[list[Room], RoomGraph] | None = None
        self._listeners: list[EventListener] = []
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._stopping = threading.Event()
        self._replies: dict[int, list[MapEvent]] = {}
        self._reply_cond = threading.Condition()
        self._next_id = 0
        self._conn: Connection | None = None
        self._send_lock = threading.Lock()
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder = msgspec.msgpack.Decoder(Up)
        self._store: JournalReader | None = None
        self._thread = threading.Thread(target=self._link, name="mapper-link", daemon=True)
        self.child_pid: int | None = None

    # ------------------------------------------------------------------------- lifecycle
    def start(self, timeout_s: float = 120.0) -> None:
        """Start the child and wait until it serves; StoreError/RuntimeError when it cannot."""
        self._thread.start()
        if not self._ready.wait(timeout_s) and self.failed is None:
            self.failed = f"the mapping process did not start within {timeout_s:.0f} s"
        if self.failed is not None:
            self.stop()
            raise (StoreError if self._store_refused else RuntimeError)(self.failed)
        self._store = JournalReader(Path(self.settings.database))

    def stop(self) -> None:
        """Stop the child (it stores the core state) and the link."""
        self._stopping.set()
        with contextlib.suppress(OSError, ValueError):
            self._send(Stop())
        self._thread.join(timeout=15)
        if self._store is not None:
            self._store.close()

    def _link(self) -> None:
        """Own the child: start it, read what it sends, restart it when it dies (this thread forks it, so
        that the child's parent-death signal fires only when this thread ends: at stop, or with us)."""
        ctx = multiprocessing.get_context("spawn")
        restarts: deque[float] = deque()
        settings_json = msgspec.json.encode(self.settings)
        while not self._stopping.is_set():
            mine, theirs = ctx.Pipe()
            proc = ctx.Process(target=child_main, args=(theirs, settings_json, os.getpid()), name="timesight-mapper")
            proc.start()
            theirs.close()
            self._conn, self.child_pid = mine, proc.pid
            self._read(mine)
            with self._reply_cond:
                self._conn = None  # askers waiting for this child give up
                self._reply_cond.notify_all()
            proc.join(10)
            if proc.is_alive():
                proc.kill()
                proc.join(5)
            mine.close()
            if self._stopping.is_set() or self.failed is not None:
                return
            if not self._ready.is_set():  # it never came up: restarting would fail the same way
                self.failed = f"the mapping process exited with code {proc.exitcode} while starting (see its log)"
                self._ready.set()
                return
            now = time.monotonic()
            restarts.append(now)
            while restarts and now - restarts[0] > RESTART_WINDOW_S:
                restarts.popleft()
            if len(restarts) > MAX_RESTARTS:
                self.failed = f"the mapping process died {len(restarts)} times within {RESTART_WINDOW_S:.0f} s"
                log.error("%s; giving up", self.failed)
                self._ready.set()
                self.on_fatal()
                return
            log.error("the mapping process exited (code %s); restarting it on the same database", proc.exitcode)

    def _read(self, conn: Connection) -> None:
        while True:
            try:
                msg = self._decoder.decode(conn.recv_bytes())
            except (EOFError, OSError):
                return
            if isinstance(msg, Failed):
                self.failed, self._store_refused = msg.message, True
                self._ready.set()
                return
            if isinstance(msg, Reply):
                with self._reply_cond:
                    self._replies[msg.id] = msg.events
                    self._reply_cond.notify_all()
                continue
            self._take_stats(msg.stats)
            if isinstance(msg, Ready):
                self._set_snapshot(msg.snapshot)
                self._ready.set()
            elif isinstance(msg, Batch):
                self._set_snapshot(msg.snapshot)
                with self._lock:
                    listeners = list(self._listeners)
                for listener in listeners:
                    listener(msg.events)

    def _take_stats(self, stats: Stats) -> None:
        self.frames_applied, self.last_apply_ms, self.bus_stats = stats.frames_applied, stats.last_apply_ms, stats.bus
        self.robot_state = stats.robot
        self.mapping_counts = stats.counts

    def _set_snapshot(self, data: bytes) -> None:
        snap = msgspec.json.decode(data, type=MapSnapshot)
        self._cached = CachedSnapshot(snap, data)

    def _send(self, msg: Down) -> None:
        conn = self._conn
        if conn is None:
            raise OSError("the mapping process is not running")
        with self._send_lock:
            conn.send_bytes(self._encoder.encode(msg))

    def _ask(self, make: Callable[[int], Down], timeout_s: float = 30.0) -> list[MapEvent]:
        """Send a request to the child and wait for its reply; MapperUnavailable if it cannot answer."""
        with self._reply_cond:
            self._next_id += 1
            rid, conn = self._next_id, self._conn
        try:
            self._send(make(rid))
        except (OSError, ValueError) as e:
            raise MapperUnavailable(f"the mapping process is restarting ({e})") from e
        deadline = time.monotonic() + timeout_s
        with self._reply_cond:
            while rid not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self._conn is not conn:
                    raise MapperUnavailable("the mapping process did not answer (it may be restarting)")
                self._reply_cond.wait(left)
            return self._replies.pop(rid)

    # ------------------------------------------------------------------------- MapSource
    @property
    def store(self) -> JournalReader:
        assert self._store is not None, "start() first"
        return self._store

    def cached(self) -> CachedSnapshot:
        assert self._cached is not None, "start() first"
        return self._cached

    def snapshot(self) -> MapSnapshot:
        return self.cached().snapshot

    def counts(self) -> MappingCounts:
        """As the mapping process last reported them (at most STATS_PERIOD_S ago)."""
        return self.mapping_counts

    def path(self, a: str, b: str) -> list[str]:
        rooms = self.snapshot().rooms
        graph = self._rooms
        if graph is None or graph[0] != rooms:  # each snapshot decodes its own list; rooms change on reset only
            graph = self._rooms = (rooms, RoomGraph(rooms))
        return graph[1].shortest_room_path(a, b)

    def add_listener(self, listener: EventListener) -> None:
        with self._lock:
            self._listeners.append(listener)

    def remove_listener(self, listener: EventListener) -> None:
        with self._lock:
            self._listeners.remove(listener)

    def remove_object(self, object_id: str) -> list[MapEvent]:
        return self._ask(lambda rid: RemoveObject(rid, object_id))

    def reset(self, rooms: list[Room] | None = None) -> list[MapEvent]:
        return self._ask(lambda rid: Reset(rid, rooms))
