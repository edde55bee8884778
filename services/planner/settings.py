"""The planner's settings Struct (TOML section + ``TIMESIGHT_PLANNER__*`` environment)."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from shared.config import CommonSettings

PositiveFloat = Annotated[float, Meta(gt=0.0)]


class BackendKind(StrEnum):
    """Which task-planner backend turns instructions into plans."""

    RULES = "rules"
    OPENAI = "openai"


class LLMSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """An OpenAI-compatible chat-completions endpoint (vLLM, Ollama /v1, llama.cpp server, OpenAI)."""

    url: str = "http://127.0.0.1:8080/v1"  # base URL; /chat/completions is appended
    model: str = "default"
    api_key: str = ""  # sent as a bearer token when set (env TIMESIGHT_PLANNER__LLM__API_KEY)
    timeout_s: PositiveFloat = 30.0  # per HTTP request
    retries: Annotated[int, Meta(ge=0, le=10)] = 2  # extra tries after a timeout or a 5xx/429
    temperature: Annotated[float, Meta(ge=0.0, le=2.0)] = 0.0
    max_tokens: Annotated[int, Meta(gt=0)] = 512
    # "auto" tries json_schema, then llama.cpp's json_object+schema, then plain prompting.
    response_format: Literal["auto", "json_schema", "json_object", "prompt"] = "auto"
    explain: bool = False  # also ask the LLM to phrase failure explanations


class PlannerSettings(CommonSettings, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Everything ``timesight planner`` needs; units are in the names."""

    backend: BackendKind = BackendKind.RULES
    llm: LLMSettings = LLMSettings()
    map_url: str = "http://127.0.0.1:8077"  # the mapstore's HTTP API (its default http_port)
    http_host: str = "127.0.0.1"
    http_port: Annotated[int, Meta(ge=0, le=65535)] = 8082
    # bearer token of POST /tasks, cancel and answer; empty (open to any caller) is refused off loopback
    token: str = ""
    database: str = "var/planner.sqlite3"  # SQLite file of tasks and their events
    world: str = ""  # a world file or shipped world name: the user's position and furniture obstacles
    user_position: list[float] = msgspec.field(default_factory=list)  # map-frame x, y of "me"; overrides world
    max_plan_attempts: Annotated[int, Meta(ge=1, le=10)] = 3  # backend tries per plan, errors fed back
    max_replans: Annotated[int, Meta(ge=0, le=20)] = 3  # per task, after a failure or a moved target
    look_std_m: PositiveFloat = 0.12  # a PICK target with a larger position std is looked at first
    look_age_s: PositiveFloat = 120.0  # ... or one last seen longer ago than this
    moved_tolerance_m: PositiveFloat = 0.10  # a target displaced more than this aborts the step
    approach_distance_m: PositiveFloat = 0.6  # base-to-object distance of an approach pose
    reach_m: PositiveFloat = 0.88  # the farthest approach pose accepted for pick and place (the sim's arm: 0.9)
    look_standoff_m: Annotated[float, Meta(ge=0.0, le=2.0)] = 0.2  # a search look stands this much farther back
    camera_height_m: PositiveFloat = 1.4  # the robot's camera above the floor: a search skips boards 0.2 m above it
    robot_radius_m: PositiveFloat = 0.25  # clearance from walls and furniture
    goal_timeout_s: PositiveFloat = 120.0  # per ActionGoal
    result_grace_s: PositiveFloat = 10.0  # how long past a goal's timeout to wait for its result
    map_timeout_s: PositiveFloat = 5.0  # HTTP calls to the mapstore
    map_wait_s: Annotated[float, Meta(ge=0.0)] = 30.0  # a step waits this long for an unreachable mapstore
    look_settle_s: Annotated[float, Meta(ge=0.0)] = 2.0  # after LOOK_AT, the longest wait for the map to see it
    look_frames: Annotated[int, Meta(ge=0, le=100)] = 3  # ... ended once this many Detections arrived (0: never)
    # after each look of a search, a second view with the head turned left and down by these degrees
    glance_deg: Annotated[list[Annotated[float, Meta(ge=-30.0, le=30.0)]], Meta(min_length=2, max_length=2)] = (
        msgspec.field(default_factory=lambda: [8.0, 6.0])
    )  # [0, 0]: one view per look
    search_places: Annotated[int, Meta(ge=0, le=100)] = 60  # looks a search for a lost target makes at most (0: none)
    max_searches: Annotated[int, Meta(ge=1, le=5)] = 2  # searches a task makes at most (docs/PLANNER.md)
    # objects the question after a fruitless search offers the user at most (0: it asks where the object is)
    ask_candidates: Annotated[int, Meta(ge=0, le=5)] = 2
    # a deployment's synonyms files (shared/synonyms.toml's format) merged over the shipped one, in order
    synonyms_files: list[str] = msgspec.field(default_factory=list)
