"""``timesight mapstore``: Detections and RobotState in over Zenoh; the map out over HTTP, SSE and Zenoh.

| direction | what |
| --- | --- |
| subscribes | `timesight/{robot}/perception/detections` (Detections), `timesight/{robot}/state` (RobotState) |
| publishes | `timesight/{robot}/map/events` (MapEvent, after each is journalled) |
| serves | queryable `timesight/{robot}/map` (MapSnapshot; `room=`, `label=`), HTTP on `http_host:http_port` |
| token | `timesight/{robot}/alive/mapstore` once the map is restored and subscriptions are up |
| settings | `[mapstore]` TOML or `TIMESIGHT_MAPSTORE__*`: world, database, http_*, admin_token, snapshot_*, core.* |
"""

from __future__ import annotations

import argparse
import contextlib
import logging
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import msgspec

from services.mapstore.settings import MapstoreSettings
from services.runtime import add_common_arguments, check_http_token, serve_http, settings_from_args
from shared.lifecycle import setup_logging, stop_on_signals

log = logging.getLogger("timesight.mapstore")


# the mapping worker's queue and what its core left out or renamed (MappingCounts), read at scrape time
MAPPING_GAUGES = [
    ("timesight_map_queued", "inputs waiting to be mapped", "queued"),
    ("timesight_map_labels_outside_vocabulary", "entities mapped under a label outside the vocabulary",
     "outside_vocabulary"),
    ("timesight_map_labels_dropped", "entities whose label the label map drops", "labels_dropped"),
    ("timesight_map_entities_over_frame_cap", "entities beyond max_entities_per_frame, not mapped",
     "over_frame_cap"),
]  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument("--world", help="world whose rooms the map uses (name or file)")
    parser.add_argument("--database", help="SQLite map database")
    parser.add_argument("--port", type=int, help="HTTP port")


def main(args: argparse.Namespace) -> int:
    extra: dict[str, Any] = {}
    for key, value in (("world", args.world), ("database", args.database), ("http_port", args.port)):
        if value is not None:
            extra[key] = value
    settings = settings_from_args(MapstoreSettings, "mapstore", args, extra)
    check_http_token(
        "TIMESIGHT_MAPSTORE__ADMIN_TOKEN", settings.admin_token, settings.http_host, open_without_token=False
    )
    setup_logging(settings.log_level)
    from services.mapstore.store import StoreError
    from shared.world import WorldError

    try:
        return serve(settings)
    except (StoreError, WorldError, RuntimeError) as e:
        log.error("%s", e)
        return 2


def serve(settings: MapstoreSettings) -> int:
    """Run until SIGINT/SIGTERM; everything is released on the way out. 1 if the mapping process failed."""
    stop = stop_on_signals()
    from prometheus_client import CollectorRegistry, Gauge, generate_latest

    from services.mapstore.api import create_app, worlds_in
    from services.mapstore.mapper import MapperProcess
    from services.mapstore.runner import MapRunner, MapSource, world_rooms
    from services.mapstore.store import MapStore
    from services.metrics import register_bus
    from shared.bus import Bus
    from shared.world import WORLDS_DIR

    db_path = Path(settings.database or f"var/mapstore-{settings.robot}.sqlite").resolve()
    with contextlib.ExitStack() as cleanup:
        runner: MapSource
        rooms = world_rooms(settings.world)  # a bad world is refused here, before anything starts
        if settings.mapping_process:
            db_path.parent.mkdir(parents=True, exist_ok=True)
            mapper = MapperProcess(msgspec.structs.replace(settings, database=str(db_path)), on_fatal=stop.set)
            mapper.start()
            cleanup.callback(mapper.stop)
            runner, extra = mapper, (lambda: mapper.bus_stats)
        else:
            store = MapStore(db_path, settings.robot, settings.synchronous)
            cleanup.callback(store.close)
            local = MapRunner(
                rooms, settings.core, store, settings.seed,
                settings.snapshot_every_revisions, settings.snapshot_interval_s,
            )  # fmt: skip
            cleanup.callback(local.stop)
            runner, extra = local, None
        bus = cleanup.enter_context(Bus.open(settings))
        registry = CollectorRegistry()
        register_bus(bus.metrics, registry, extra)
        Gauge("timesight_map_revision", "map revision", registry=registry).set_function(
            lambda: runner.snapshot().revision
        )
        Gauge("timesight_map_objects", "objects in the map", registry=registry).set_function(
            lambda: len(runner.snapshot().objects)
        )
        Gauge("timesight_map_apply_ms", "time of the latest update", registry=registry).set_function(
            lambda: runner.last_apply_ms
        )

        def count_of(field: str) -> Callable[[], float]:
            return lambda: float(getattr(runner.counts(), field))

        for name, doc, field in MAPPING_GAUGES:
            Gauge(name, doc, registry=registry).set_function(count_of(field))
        if isinstance(runner, MapRunner):
            runner.attach(bus)

        @contextlib.asynccontextmanager
        async def lifespan(app: object) -> AsyncIterator[None]:
            # Ready only once HTTP serves (and uvicorn's SIGINT/SIGTERM handlers are installed).
            bus.declare_alive("mapstore")
            yield

        app = create_app(
            runner,
            lifespan=lifespan,
            admin_token=settings.admin_token,
            routers=lambda: len(bus.routers()),
            worlds=worlds_in(WORLDS_DIR),
            metrics=lambda: generate_latest(registry),
        )
        where = "a child process" if settings.mapping_process else "this process"
        log.info("mapstore for robot %s: http://%s:%d/ (database %s; mapping in %s)", settings.robot,
                 settings.http_host, settings.http_port, db_path, where)  # fmt: skip
        serve_http(app, settings.http_host, settings.http_port, stop)
    if settings.mapping_process and mapper.failed is not None:
        log.error("mapstore stopped: %s", mapper.failed)
        return 1
    log.info("mapstore stopped")
    return 0
