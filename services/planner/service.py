"""``timesight planner``: wires the task planner, executor, HTTP API, mapstore client and robot link."""

from __future__ import annotations

import argparse
import logging
import threading
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import uvicorn

from services.planner.api import PlannerCore, create_app
from services.planner.clients import HttpMapClient, ZenohRobotLink
from services.planner.executor import Executor
from services.planner.executor_config import ExecutorConfig
from services.planner.explainer import Explainer, RulesExplainer
from services.planner.llm import ChatClient, LLMExplainer, OpenAIBackend
from services.planner.planning import Backend, TaskPlanner, Uncertainty
from services.planner.rules import RulesBackend
from services.planner.settings import BackendKind, PlannerSettings
from services.planner.skill_planner import Geometry, SkillPlanner
from services.planner.store import TaskStore
from services.planner.tasks import TaskBook
from services.planner.worldmap import facings, furniture_boxes, landmarks
from services.planner.worldmap import user_xy as world_user_xy
from services.runtime import add_common_arguments, check_http_token, run_service, settings_from_args
from shared.bus import Bus
from shared.config import ConfigError
from shared.topics import ACTION_FEEDBACK, ACTION_RESULT, DETECTIONS, MAP_EVENTS, STATE
from shared.vocabulary import Synonyms, load_synonyms
from shared.world import WorldError, load_world

log = logging.getLogger("timesight.planner")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument("--backend", choices=[b.value for b in BackendKind], help="task-planner backend")
    parser.add_argument("--map-url", help="the mapstore's HTTP base URL")
    parser.add_argument("--host", help="HTTP bind address")
    parser.add_argument("--port", type=int, help="HTTP port")
    parser.add_argument("--database", "--db", dest="database", help="SQLite file of tasks")
    parser.add_argument("--llm-url", help="OpenAI-compatible base URL, e.g. http://127.0.0.1:8080/v1")
    parser.add_argument("--llm-model", help="model name sent to the LLM endpoint")
    parser.add_argument("--world", help="world file or shipped world name (user position, furniture)")
    parser.add_argument("--user-position", type=float, nargs=2, metavar=("X", "Y"), help="map-frame x y of the user")


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for flag, key in (("backend", "backend"), ("map_url", "map_url"), ("host", "http_host"), ("port", "http_port"),
                      ("database", "database"), ("world", "world")):  # fmt: skip
        if getattr(args, flag, None) is not None:
            out[key] = getattr(args, flag)
    llm = {k: v for k, v in (("url", args.llm_url), ("model", args.llm_model)) if v is not None}
    if llm:
        out["llm"] = llm
    if args.user_position is not None:
        out["user_position"] = list(args.user_position)
    return out


def make_chat_client(settings: PlannerSettings) -> ChatClient:
    llm = settings.llm
    return ChatClient(
        llm.url,
        llm.model,
        llm.api_key,
        llm.timeout_s,
        llm.retries,
        llm.response_format,
        llm.temperature,
        llm.max_tokens,
    )


def make_backend(settings: PlannerSettings, synonyms: Synonyms | None = None) -> tuple[Backend, Explainer]:
    """The configured task-planner backend and explainer (``synonyms``: the rules backend's names for labels)."""
    rules_explainer: Explainer = RulesExplainer()
    if settings.backend == BackendKind.OPENAI:
        client = make_chat_client(settings)
        explainer = LLMExplainer(client) if settings.llm.explain else rules_explainer
        return OpenAIBackend(client), explainer
    rules: Backend = RulesBackend(synonyms=synonyms)
    return rules, rules_explainer


def build_core(settings: PlannerSettings, map_source: Any, robot: Any) -> PlannerCore:
    """Everything but the transport: book, task planner, skill planner, explainer, executor."""
    synonyms = load_synonyms(*(Path(p) for p in settings.synonyms_files))  # checked by main()
    backend, explainer = make_backend(settings, synonyms)
    planner = TaskPlanner(
        backend, settings.max_plan_attempts, Uncertainty(std_m=settings.look_std_m, age_s=settings.look_age_s)
    )
    world = load_world(settings.world) if settings.world else None
    geometry = Geometry(
        approach_distance_m=settings.approach_distance_m,
        reach_m=settings.reach_m,
        look_standoff_m=settings.look_standoff_m,
        robot_radius_m=settings.robot_radius_m,
        goal_timeout_s=settings.goal_timeout_s,
    )
    skills = SkillPlanner(
        geometry, furniture_boxes(world) if world is not None else None, facings(world) if world is not None else ()
    )
    user_xy = world_user_xy(world) if world is not None else None
    if len(settings.user_position) >= 2:
        user_xy = (settings.user_position[0], settings.user_position[1])
    book = TaskBook(TaskStore(settings.database))
    config = ExecutorConfig(
        max_replans=settings.max_replans,
        moved_tolerance_m=settings.moved_tolerance_m,
        result_grace_s=settings.result_grace_s,
        look_settle_s=settings.look_settle_s,
        look_frames=settings.look_frames,
        search_places=settings.search_places,
        max_searches=settings.max_searches,
        ask_candidates=settings.ask_candidates,
        map_wait_s=settings.map_wait_s,
        glance_deg=(settings.glance_deg[0], settings.glance_deg[1]),
        camera_height_m=settings.camera_height_m,
    )
    visit = landmarks(world, settings.camera_height_m) if world is not None else []
    executor = Executor(book, planner, skills, explainer, map_source, robot, user_xy, config, landmarks=visit)
    return PlannerCore(book, executor, planner, map_source, user_xy, settings.token, synonyms)


def serve(settings: PlannerSettings, bus: Bus, stop: threading.Event) -> None:
    """Run the planner until ``stop`` is set (blocks)."""
    with ExitStack() as stack:
        map_client = HttpMapClient(settings.map_url, settings.map_timeout_s)
        stack.callback(map_client.close)
        core = build_core(settings, map_client, ZenohRobotLink(bus))
        executor = core.executor
        bus.subscribe(ACTION_RESULT, executor.post)
        bus.subscribe(ACTION_FEEDBACK, executor.post)
        bus.subscribe(STATE, executor.post)
        bus.subscribe(MAP_EVENTS, executor.post)
        bus.subscribe(DETECTIONS, executor.post)  # counts perception's frames: when a look has been seen
        worker = threading.Thread(target=executor.run, args=(stop,), name="planner-executor", daemon=True)
        worker.start()
        stack.callback(worker.join, 10.0)
        server = uvicorn.Server(
            uvicorn.Config(
                create_app(core, bus.metrics),
                host=settings.http_host,
                port=settings.http_port,
                log_level=settings.log_level,
                access_log=settings.log_level == "debug",  # clients poll GET /tasks/{id}; keep info logs readable
            )
        )
        http = threading.Thread(target=server.run, name="planner-http", daemon=True)
        http.start()
        log.info(
            "planner HTTP on http://%s:%d (%s backend)", settings.http_host, settings.http_port, settings.backend.value
        )
        if not settings.token:
            log.info("dev mode: no token and HTTP on loopback, so any local process may POST tasks, cancel and "
                     "answer; set TIMESIGHT_PLANNER__TOKEN to require a bearer token")  # fmt: skip
        stop.wait()
        server.should_exit = True
        http.join(10.0)
        executor.wake()


def main(args: argparse.Namespace) -> int:
    settings = settings_from_args(PlannerSettings, "planner", args, overrides(args))
    check_http_token("TIMESIGHT_PLANNER__TOKEN", settings.token, settings.http_host, open_without_token=True)
    if settings.world:
        try:
            load_world(settings.world)
        except WorldError as e:
            raise ConfigError(f"planner world: {e}") from e
    try:
        load_synonyms(*(Path(p) for p in settings.synonyms_files))
    except ValueError as e:
        raise ConfigError(f"planner synonyms_files: {e}") from e
    return run_service("planner", settings, lambda bus, stop: serve(settings, bus, stop))
