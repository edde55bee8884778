"""Two robots through one router: each robot's map and tasks stay its own (the scaling story of docs/DEPLOY.md)."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import msgspec
import pytest

from services.mapstore.synthetic import Box
from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.messages import ActionGoal
from shared.topics import ACTION_GOAL, DETECTIONS
from tests.conftest import free_port, wait_for_port
from tests.mapstore.test_service import BOTTLE, TABLE, frames, wait_for

pytestmark = [pytest.mark.e2e, pytest.mark.integration]

# Robot r2 lives in the office: a red cup on a desk (office world coordinates).
DESK = Box("desk", "desk", (1.5, 1.5, 0.375), (1.2, 0.7, 0.75), "brown")
CUP = Box("cup", "cup", (1.4, 1.4, 0.8), (0.08, 0.08, 0.1), "red")


def start_robot(spawn: object, router: str, robot: str, world: str, tmp: Path) -> tuple[str, str]:
    map_port, planner_port = free_port(), free_port()
    common = ["--connect", router, "--robot", robot]
    spawn(
        ["mapstore", *common, "--world", world, "--port", str(map_port), "--database", str(tmp / f"{robot}-map.sqlite")]
    )  # type: ignore[operator]
    map_url = f"http://127.0.0.1:{map_port}"
    spawn(["planner", *common, "--world", world, "--port", str(planner_port), "--map-url", map_url,  # type: ignore[operator]
           "--database", str(tmp / f"{robot}-tasks.sqlite3")])  # fmt: skip
    for port in (map_port, planner_port):
        wait_for_port(port, 60)
    return map_url, f"http://127.0.0.1:{planner_port}"


def test_two_robots_share_a_router_without_crossing(router: str, spawn: object, tmp_path: Path) -> None:
    map1, plan1 = start_robot(spawn, router, "r1", "apartment", tmp_path)
    map2, plan2 = start_robot(spawn, router, "r2", "office", tmp_path)
    goals: dict[str, list[ActionGoal]] = {"r1": [], "r2": []}
    settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router]))
    with Bus.open(settings) as bus:
        for robot in ("r1", "r2"):
            bus.subscribe(ACTION_GOAL, goals[robot].append, robot=robot)
        assert bus.wait_for_services({"mapstore", "planner"}, 60, robot="r1") == set()
        assert bus.wait_for_services({"mapstore", "planner"}, 60, robot="r2") == set()
        pub1, pub2 = bus.publisher(DETECTIONS, robot="r1"), bus.publisher(DETECTIONS, robot="r2")
        time.sleep(0.3)
        for d1, d2 in zip(frames(8, [TABLE, BOTTLE]), frames(8, [DESK, CUP]), strict=True):
            pub1.put(d1)
            pub2.put(msgspec.structs.replace(d2, robot="r2"))
            time.sleep(0.05)
        wait_for(lambda: len(httpx.get(map1 + "/objects", timeout=5).json()) == 2)
        wait_for(lambda: len(httpx.get(map2 + "/objects", timeout=5).json()) == 2)
        labels1 = {o["label"] for o in httpx.get(map1 + "/objects", timeout=5).json()}
        labels2 = {o["label"] for o in httpx.get(map2 + "/objects", timeout=5).json()}
        assert labels1 == {"table", "bottle"} and labels2 == {"desk", "cup"}
        # Each planner grounds in its own robot's map and commands only its own robot: r1's map holds no red
        # cup (r2's does), so r1's planner would search for it (that task is cancelled again at once).
        search = httpx.post(plan1 + "/tasks", json={"instruction": "pick the red cup"}, timeout=10).json()
        assert search["search_plans"] == [1], search
        assert httpx.post(f"{plan1}/tasks/{search['id']}/cancel", timeout=10).status_code == 202
        t1 = httpx.post(plan1 + "/tasks", json={"instruction": "pick the blue bottle"}, timeout=10)
        t2 = httpx.post(plan2 + "/tasks", json={"instruction": "pick the red cup"}, timeout=10)
        assert t1.status_code == 202 and t2.status_code == 202, (t1.text, t2.text)
        wait_for(lambda: goals["r1"] and goals["r2"], 30)
        time.sleep(0.5)
    assert all(g.goal_id not in {h.goal_id for h in goals["r2"]} for g in goals["r1"])
    assert {g.action for g in goals["r1"]} <= {"navigate", "look_at", "pick"}
    ids1 = [t["id"] for t in httpx.get(plan1 + "/tasks", timeout=5).json()["tasks"]]
    ids2 = [t["id"] for t in httpx.get(plan2 + "/tasks", timeout=5).json()["tasks"]]
    assert t1.json()["id"] in ids1 and t1.json()["id"] not in ids2
    assert t2.json()["id"] in ids2 and t2.json()["id"] not in ids1
