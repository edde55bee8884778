"""HTTP API of the map store: the map, objects, rooms, relations, live events, health, admin, viewer."""

import asyncio
import logging
import math
import re
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from fastapi import Depends, FastAPI, Header, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.sse import EventSourceResponse, ServerSentEvent
from prometheus_client import CollectorRegistry, generate_latest

from services.mapstore.prompt import render_map
from services.mapstore.runner import MapSource
from services.metrics import HttpRejections
from services.runtime import MAX_HTTP_BODY_BYTES, harden_http, token_matches
from shared.messages import MapEvent, MapObject, MapRelation, MapSnapshot, Room
from shared.vocabulary import COLOURS
from shared.world import WORLD_SUFFIXES, WorldError

VIEWER = Path(__file__).resolve().parent / "static" / "viewer.html"
MAX_REVISION = 2**63 - 1  # SQLite's largest integer: a later revision cannot be looked up, so it is a 422
WORLD_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")  # a file name in the worlds folder, no path
log = logging.getLogger("timesight.mapstore")


class MsgspecJSON(JSONResponse):
    """JSON rendered by msgspec (Structs are not pydantic models)."""

    def render(self, content: Any) -> bytes:
        if isinstance(content, bytes):
            return content
        return msgspec.json.encode(content)


class RoomPath(msgspec.Struct, frozen=True):
    rooms: list[str]


class RobotPose(msgspec.Struct, frozen=True):
    """The robot's latest reported base pose: map frame x, y (metres), yaw (radians)."""

    x: float
    y: float
    yaw: float
    holding: str | None
    stamp_ns: int


class Health(msgspec.Struct, frozen=True):
    status: str
    revision: int
    objects: int
    routers: int
    frames_applied: int


Responses = dict[int | str, dict[str, Any]]  # FastAPI's ``responses=``: status -> OpenAPI response


def _schema(name: str) -> Responses:
    return {200: {"content": {"application/json": {"schema": {"$ref": f"#/components/schemas/{name}"}}}}}


def _list_schema(name: str) -> Responses:
    item = {"$ref": f"#/components/schemas/{name}"}
    return {200: {"content": {"application/json": {"schema": {"type": "array", "items": item}}}}}


def create_app(
    runner: MapSource,
    admin_token: str = "",
    routers: Callable[[], int] = lambda: 1,
    worlds: Callable[[str], list[Room]] | None = None,
    metrics: Callable[[], bytes] | None = None,
    lifespan: Any = None,
) -> FastAPI:
    """The FastAPI app over ``runner``. ``routers()`` counts connected Zenoh routers (readiness);
    ``worlds(name)`` gives the rooms of a world named in POST /admin/world (:func:`worlds_in`)."""
    app = FastAPI(
        title="timesight mapstore",
        version="1",
        description="The semantic map of one robot: rooms, objects with positions ± std, relations, live events.",
        default_response_class=MsgspecJSON,
        lifespan=lifespan,
        max_body_size=MAX_HTTP_BODY_BYTES,
    )
    harden_http(app)
    http_metrics = CollectorRegistry()
    app.add_middleware(HttpRejections, registry=http_metrics)
    bearer = HTTPBearer(auto_error=False)

    def require_admin(creds: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> None:
        if not admin_token:
            raise HTTPException(403, "admin endpoints are disabled: configure admin_token")
        if creds is None:
            raise HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})
        if not token_matches(creds.credentials, admin_token):
            raise HTTPException(403, "wrong bearer token")

    def resume_after(
        since: Annotated[
            int | None, Query(ge=0, le=MAX_REVISION, description="replay events after this revision")
        ] = None,
        last_event_id: Annotated[str | None, Header()] = None,
    ) -> int | None:
        """The revision an event stream resumes after: Last-Event-ID (as sent by EventSource), else ``since``."""
        if last_event_id is None:
            return since
        if not (last_event_id.isascii() and last_event_id.isdigit()) or int(last_event_id) > MAX_REVISION:
            raise HTTPException(
                422, f"Last-Event-ID must be a revision number (0 to {MAX_REVISION}), got {last_event_id!r}"
            )
        return int(last_event_id)

    # ---------------------------------------------------------------------------- map
    # The reads are coroutines: they only take the runner's latest committed snapshot, which never waits for
    # the mapping thread, so they need no thread-pool hop (one less thread contending for the GIL).

    @app.get("/map", responses={**_schema("MapSnapshot"), 200: {
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/MapSnapshot"}},
                    "text/plain": {"schema": {"type": "string"}}}}})  # fmt: skip
    async def get_map(format: Literal["json", "prompt"] = "json") -> Response:
        """The whole map; ``format=prompt`` is the compact text an LLM planner puts in its prompt."""
        cached = runner.cached()
        if format == "prompt":
            return PlainTextResponse(await asyncio.to_thread(render_map, cached.snapshot))
        return Response(cached.json, media_type="application/json")

    @app.get("/objects", responses=_list_schema("MapObject"))
    async def get_objects(
        label: str | None = None,
        attribute: Annotated[list[str] | None, Query(description="name:value, e.g. colour:blue")] = None,
        room: str | None = None,
        state: Literal["present", "missing", "held"] | None = None,
        near: Annotated[str | None, Query(description="x,y,r: within r metres of map point x,y")] = None,
    ) -> Response:
        """Objects matching every filter given."""
        wanted = [_attribute(a) for a in attribute or []]
        centre = _near(near) if near else None
        out = []
        for o in runner.snapshot().objects:
            if (label and o.label != label) or (room and o.room != room) or (state and o.state != state):
                continue
            if any(o.attributes.get(k) != v for k, v in wanted):
                continue
            if centre and math.hypot(o.position[0] - centre[0], o.position[1] - centre[1]) > centre[2]:
                continue
            out.append(o)
        return MsgspecJSON(out)

    @app.get("/objects/{object_id}", responses={**_schema("MapObject"), 404: {"description": "no such object"}})
    async def get_object(object_id: str) -> Response:
        for o in runner.snapshot().objects:
            if o.id == object_id:
                return MsgspecJSON(o)
        raise HTTPException(404, f"no object {object_id!r} in the map")

    @app.get("/rooms", responses=_list_schema("Room"))
    async def get_rooms() -> Response:
        return MsgspecJSON(runner.snapshot().rooms)

    @app.get("/rooms/{a}/path/{b}", responses={**_schema("RoomPath"), 404: {"description": "unknown room or no path"}})
    def get_path(a: str, b: str) -> Response:
        """Room ids from ``a`` to ``b`` through doors."""
        known = {r.id for r in runner.snapshot().rooms}
        for r in (a, b):
            if r not in known:
                raise HTTPException(404, f"no room {r!r} (rooms: {', '.join(sorted(known))})")
        path = runner.path(a, b)
        if not path:
            raise HTTPException(404, f"no path from {a!r} to {b!r}")
        return MsgspecJSON(RoomPath(path))

    @app.get("/relations", responses=_list_schema("MapRelation"))
    async def get_relations(
        subject: str | None = None, predicate: str | None = None, object: str | None = None
    ) -> Response:
        rels: list[MapRelation] = [
            r
            for r in runner.snapshot().relations
            if (not subject or r.subject == subject)
            and (not predicate or r.predicate == predicate)
            and (not object or r.object == object)
        ]
        return MsgspecJSON(rels)

    @app.get("/robot", responses={**_schema("RobotPose"), 404: {"description": "no RobotState received yet"}})
    async def get_robot() -> Response:
        state = runner.robot_state
        if state is None:
            raise HTTPException(404, "no RobotState received yet")
        T = state.T_map_base
        return MsgspecJSON(RobotPose(T[3], T[7], math.atan2(T[4], T[0]), state.holding, state.stamp_ns))

    # ------------------------------------------------------------------------- events

    # The resume point is a dependency, checked before the stream's 200 is sent: a bad one is a 422.
    @app.get("/events", response_class=EventSourceResponse)
    async def get_events(
        request: Request, after: Annotated[int | None, Depends(resume_after)]
    ) -> AsyncIterator[ServerSentEvent]:
        """Server-sent MapEvents (``id`` = revision); resumes after ``Last-Event-ID`` or ``since``."""
        loop = asyncio.get_running_loop()
        live: asyncio.Queue[list[MapEvent]] = asyncio.Queue()

        def listener(events: list[MapEvent]) -> None:
            loop.call_soon_threadsafe(live.put_nowait, events)

        runner.add_listener(listener)
        try:
            sent = runner.snapshot().revision if after is None else after
            if after is not None:
                for e in await asyncio.to_thread(runner.store.events_after, after):
                    yield _sse(e)
                    sent = e.revision
            while not await request.is_disconnected():
                try:
                    batch = await asyncio.wait_for(live.get(), timeout=15.0)
                except TimeoutError:
                    yield ServerSentEvent(comment="keep-alive")
                    continue
                for e in batch:
                    if e.revision > sent:
                        yield _sse(e)
                        sent = e.revision
        finally:
            runner.remove_listener(listener)

    # ------------------------------------------------------------------------- health

    @app.get("/healthz", responses=_schema("Health"))
    async def healthz() -> Response:
        return MsgspecJSON(health())

    def health() -> Health:
        snap = runner.snapshot()
        return Health("ok", snap.revision, len(snap.objects), routers(), runner.frames_applied)

    @app.get("/readyz", responses={**_schema("Health"), 503: {"description": "no Zenoh router"}})
    def readyz() -> Response:
        h = health()
        return MsgspecJSON(h, status_code=200 if h.routers else 503)

    @app.get("/metrics", response_class=PlainTextResponse)
    def get_metrics() -> Response:
        """Prometheus exposition."""
        exposition = (metrics() if metrics else b"") + generate_latest(http_metrics)
        return Response(exposition, media_type="text/plain; version=0.0.4")

    # -------------------------------------------------------------------------- admin

    @app.post("/admin/reset", dependencies=[Depends(require_admin)], responses=_schema("Health"))
    def admin_reset() -> Response:
        """Forget every object (bearer token)."""
        runner.reset()
        return MsgspecJSON(health())

    @app.post("/admin/world", dependencies=[Depends(require_admin)], responses=_schema("Health"))
    def admin_world(
        world: Annotated[str, Query(pattern=WORLD_NAME.pattern, description="a world's name in the worlds folder")],
    ) -> Response:
        """Reset the map onto another world's rooms (bearer token)."""
        if worlds is None:
            raise HTTPException(403, "loading worlds is disabled")
        try:
            rooms = worlds(world)
        except LookupError as e:
            raise HTTPException(404, str(e)) from None
        except WorldError as e:
            log.warning("admin/world %s: %s", world, e)  # the parser's words stay in the log
            raise HTTPException(422, f"world {world!r} is not a valid world file (the mapstore log says why)") from None
        runner.reset(rooms)
        return MsgspecJSON(health())

    @app.delete("/objects/{object_id}", dependencies=[Depends(require_admin)], responses=_list_schema("MapEvent"))
    def delete_object(object_id: str) -> Response:
        """Remove one object (bearer token); answers the events it produced."""
        events = runner.remove_object(object_id)
        if not events:
            raise HTTPException(404, f"no object {object_id!r} in the map")
        return MsgspecJSON(events)

    # ------------------------------------------------------------------------- viewer

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def viewer() -> HTMLResponse:
        return HTMLResponse(VIEWER.read_text())

    _merge_schemas(app, [MapSnapshot, MapObject, MapRelation, Room, MapEvent, RoomPath, Health, RobotPose])
    return app


def worlds_in(folder: Path) -> Callable[[str], list[Room]]:
    """Rooms of a world named ``name`` (``<folder>/<name>.toml`` or ``.json``, never a path or a link out of
    ``folder``); raises LookupError naming the worlds there, WorldError for a file that is not a world."""
    from shared.world import load_world

    root = folder.resolve()

    def rooms(name: str) -> list[Room]:
        if WORLD_NAME.fullmatch(name):
            for suffix in WORLD_SUFFIXES:
                path = (root / f"{name}{suffix}").resolve()
                if path.is_relative_to(root) and path.is_file():
                    return load_world(path).rooms()
        known = sorted({p.stem for p in root.iterdir() if p.suffix in WORLD_SUFFIXES}) if root.is_dir() else []
        raise LookupError(f"no world {name!r} in the worlds folder (worlds: {', '.join(known) or 'none'})")

    return rooms


def _sse(e: MapEvent) -> ServerSentEvent:
    return ServerSentEvent(raw_data=msgspec.json.encode(e).decode(), event=e.kind, id=str(e.revision))


def _attribute(text: str) -> tuple[str, str]:
    name, sep, value = text.partition(":")
    if not sep or not name or not value:
        raise HTTPException(422, f"attribute filter {text!r} must be name:value, e.g. colour:blue")
    if name == "colour" and value not in COLOURS:
        raise HTTPException(422, f"unknown colour {value!r} (known: {', '.join(COLOURS)})")
    return name, value


def _near(text: str) -> tuple[float, float, float]:
    try:
        x, y, r = (float(v) for v in text.split(","))
    except ValueError:
        raise HTTPException(422, f"near={text!r} must be x,y,r in metres, e.g. near=1.0,2.5,0.5") from None
    if not all(math.isfinite(v) for v in (x, y, r)) or r <= 0:
        raise HTTPException(422, f"near={text!r}: x and y must be finite and r > 0")
    return x, y, r


def _merge_schemas(app: FastAPI, types: list[type[msgspec.Struct]]) -> None:
    """Put the msgspec Structs' JSON schemas into the OpenAPI document."""
    _, components = msgspec.json.schema_components(types, ref_template="#/components/schemas/{name}")
    original = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = original()
        schema.setdefault("components", {}).setdefault("schemas", {}).update(components)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
