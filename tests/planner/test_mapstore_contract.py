"""The planner's HTTP map client against the real ``timesight mapstore`` (rooms of a world, no objects yet)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from services.planner.clients import HttpMapClient
from services.planner.grounding import GroundingError
from services.planner.mapview import MapView
from services.planner.request import PlanRequest
from services.planner.rules import RulesBackend
from services.planner.validator import validate
from shared.world import load_world
from tests.conftest import free_port, wait_for_port

pytestmark = pytest.mark.integration


def test_snapshot_and_prompt_from_the_real_mapstore(spawn: Any, router: str, tmp_path: Path) -> None:
    port = free_port()
    proc = spawn(["mapstore", "--world", "apartment", "--connect", router, "--port", str(port),
                  "--database", str(tmp_path / "map.sqlite3")])  # fmt: skip
    try:
        wait_for_port(port, 30)
    except TimeoutError:
        raise AssertionError(proc.log()) from None
    client = HttpMapClient(f"http://127.0.0.1:{port}")
    try:
        snapshot = client.snapshot()
        prompt = client.prompt()
    finally:
        client.close()
    world = load_world("apartment")
    assert {r.id for r in snapshot.rooms} == {r.id for r in world.room_specs}
    assert prompt is not None and "kitchen" in prompt
    view = MapView(snapshot, (world.user.position[0], world.user.position[1]))
    request = PlanRequest("go to the kitchen", view, map_prompt=prompt)
    plan = RulesBackend().propose(request, [])
    assert [(s.skill, s.target) for s in plan.steps] == [("GOTO", "kitchen")] and validate(plan, request) == []
    with pytest.raises(GroundingError, match="no object matching 'cup'"):
        RulesBackend().propose(PlanRequest("bring me the cup", view), [])
