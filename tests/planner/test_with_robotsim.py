"""The planner process driving the real simulator (``timesight sim``) over a real router.

The map is the truth-fed stand-in (tests/planner/truth_map.py; tests/e2e runs the real perception +
mapstore loop); the geometry the planner sends is judged by the simulator's own reach, grasp, support
and handover checks.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.robotsim.bridge import SIM_CONTROL
from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.world import load_world
from tests.conftest import free_port, wait_for_port
from tests.planner.map_server import GoldenMapServer
from tests.planner.truth_map import TruthMap

pytestmark = [pytest.mark.integration, pytest.mark.slow]
SIM_ENV = {
    "TIMESIGHT_SIM__CAMERA__WIDTH": "160",
    "TIMESIGHT_SIM__CAMERA__HEIGHT": "120",
    "TIMESIGHT_SIM__CAMERA__FX": "131.25",
    "TIMESIGHT_SIM__CAMERA__FY": "131.25",
    "TIMESIGHT_SIM__TRUTH_RATE_HZ": "5",
}


@pytest.fixture
def stack(spawn: Any, router: str, tmp_path: Path) -> Iterator[dict[str, Any]]:
    world = load_world("apartment")
    sim = spawn(["sim", "--world", "apartment", "--connect", router, "--time-scale", "8", "--frame-rate", "0.5"],
                SIM_ENV)  # fmt: skip
    settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router]))
    with Bus.open(settings) as bus, GoldenMapServer(_empty()) as maps:
        truth = TruthMap(bus, world, maps)
        assert truth.first.wait(30), sim.log()
        port = free_port()
        planner = spawn(
            ["planner", "--connect", router, "--map-url", maps.url, "--port", str(port), "--world", "apartment",
             "--database", str(tmp_path / "p.sqlite3")]
        )  # fmt: skip
        wait_for_port(port, 30)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as http:
            yield {"http": http, "bus": bus, "truth": truth, "sim": sim, "planner": planner}


def _empty() -> Any:
    from shared.messages import MapSnapshot

    return MapSnapshot(revision=0, stamp_ns=0, rooms=[], objects=[], relations=[])


def run(http: httpx.Client, instruction: str, logs: list[Any], timeout_s: float = 120.0) -> dict[str, Any]:
    created = http.post("/tasks", json={"instruction": instruction})
    assert created.status_code == 202, created.text
    task_id = created.json()["id"]
    deadline = time.monotonic() + timeout_s
    with http.stream("GET", f"/tasks/{task_id}/events", timeout=timeout_s) as r:
        for _ in r.iter_lines():
            if time.monotonic() > deadline:
                break
    task = http.get(f"/tasks/{task_id}").json()
    assert task["state"] == "succeeded", (task, *(p.log()[-3000:] for p in logs))
    return task  # type: ignore[no-any-return]


def test_the_simulator_accepts_the_planners_geometry_and_replans_after_a_move(stack: dict[str, Any]) -> None:
    http, bus, truth = stack["http"], stack["bus"], stack["truth"]
    logs = [stack["sim"], stack["planner"]]

    task = run(http, "bring me the blue bottle on the kitchen table", logs)
    assert [s["skill"] for s in task["steps"]] == ["GOTO", "PICK", "GOTO", "HANDOVER"]
    gt = bus.query(SIM_CONTROL, {"op": "truth"})
    assert next(o for o in gt.objects if o.id == "blue_bottle").attributes.get("holder") == "user"

    run(http, "put the red cup on the kitchen counter", logs)
    gt = bus.query(SIM_CONTROL, {"op": "truth"})
    cup = next(o for o in gt.objects if o.id == "red_cup")
    counter = next(f for f in load_world("apartment").furniture if f.id == "kitchen_counter")
    assert abs(cup.position[2] - counter.size[2]) < 0.15 and not cup.held

    created = http.post("/tasks", json={"instruction": "bring me the purple book"})
    task_id = created.json()["id"]
    with http.stream("GET", f"/tasks/{task_id}/events", timeout=30) as r:
        for line in r.iter_lines():
            if line == "event: step":
                break  # the first goal is out: someone moves the book now
    bus.query(SIM_CONTROL, {"op": "move", "id": "purple_book", "x": "1.0", "y": "1.0", "z": "0.0"})
    with http.stream("GET", f"/tasks/{task_id}/events", timeout=120) as r:
        for _ in r.iter_lines():
            pass
    task = http.get(f"/tasks/{task_id}").json()
    assert task["state"] == "succeeded", (task, *(p.log()[-3000:] for p in logs))
    assert task["plans"] >= 2 and "was moved from" in task["explanations"][0]["text"]
    assert any(e.kind == "object_moved" and e.payload.id == "purple_book" for e in truth.events)
