"""docs/PLANNER.md cannot drift from the settings Struct and the HTTP routes."""

from __future__ import annotations

import re

import msgspec
from fastapi.routing import APIRoute

from services.planner.api import create_app
from services.planner.clients import HttpMapClient
from services.planner.service import build_core
from services.planner.settings import LLMSettings, PlannerSettings
from shared.config import CommonSettings
from shared.messages import ActionGoal
from tests.conftest import ROOT

DOC = (ROOT / "docs" / "PLANNER.md").read_text()


def test_every_setting_is_documented() -> None:
    section = DOC.split("### Settings", 1)[1].split("\n## ", 1)[0]
    documented = set()
    for cell in re.findall(r"^\| ([^|]+) \|", section, re.M):
        documented |= set(re.findall(r"`([a-z_.]+)`", cell))
    common = {f.name for f in msgspec.structs.fields(CommonSettings)}
    own = {f.name for f in msgspec.structs.fields(PlannerSettings)} - common - {"llm"}
    llm = {f"llm.{f.name}" for f in msgspec.structs.fields(LLMSettings)}
    assert own | llm <= documented, f"undocumented settings: {sorted((own | llm) - documented)}"
    assert documented <= own | llm, f"documented settings that do not exist: {sorted(documented - own - llm)}"


class Unplugged:
    """No robot: building the app sends nothing."""

    def send_goal(self, goal: ActionGoal) -> None:
        raise AssertionError("no goal may be sent")

    def cancel_goal(self, goal_id: str) -> None:
        raise AssertionError("no goal may be cancelled")


def test_every_route_is_documented() -> None:
    core = build_core(PlannerSettings(database=":memory:"), HttpMapClient("http://127.0.0.1:9"), Unplugged())
    app = create_app(core)
    routes = {
        (method, r.path)
        for r in app.routes
        if isinstance(r, APIRoute)
        for method in r.methods
        if not r.path.startswith(("/docs", "/openapi", "/redoc"))
    }
    table = DOC.split("### HTTP API", 1)[1].split("\n### ", 1)[0]
    for method, path in routes:
        path = path.replace("{task_id}", "{id}")
        assert re.search(rf"`{method} {re.escape(path)}[ ?`]", table), f"{method} {path} is not in docs/PLANNER.md"
