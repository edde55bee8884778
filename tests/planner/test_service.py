"""``timesight planner`` as a process: HTTP API, auth, SSE, 422s, and a SIGKILL restart mid-goal.

The robot is the scripted peer on a real Zenoh router; the map is the golden-map HTTP stand-in
(tests/planner/map_server.py), to be replaced by the real mapstore in the e2e issue.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import msgspec
import pytest

from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from tests.conftest import free_port, wait_for_port
from tests.planner.fake_llm import FakeOpenAI, Reply
from tests.planner.golden import scene, snapshot
from tests.planner.map_server import GoldenMapServer
from tests.planner.robot_peer import ScriptedRobot

pytestmark = pytest.mark.integration
TOKEN = "s3cret"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class Stack:
    def __init__(self, spawn: Any, router: str, maps: GoldenMapServer, db: Path) -> None:
        self.spawn, self.router, self.maps, self.db = spawn, router, maps, db
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = self.start()

    def start(self) -> Any:
        user = scene("apartment")["user_xy"]
        args = ["planner", "--connect", self.router, "--map-url", self.maps.url, "--port", str(self.port)]
        args += ["--database", str(self.db), "--user-position", str(user[0]), str(user[1])]
        proc = self.spawn(args, env={"TIMESIGHT_PLANNER__TOKEN": TOKEN, "TIMESIGHT_PLANNER__RESULT_GRACE_S": "2"})
        try:
            wait_for_port(self.port, 30)
        except TimeoutError:
            raise RuntimeError(f"planner did not start:\n{proc.log()}") from None
        return proc

    def wait_state(self, task_id: str, states: set[str], timeout_s: float = 30.0) -> dict[str, Any]:
        """Follow the task's event stream to its end (it ends with the task), then read the task."""
        with httpx.Client(base_url=self.url, timeout=timeout_s) as http:
            with http.stream("GET", f"/tasks/{task_id}/events") as r:
                for _ in r.iter_lines():
                    pass
            task: dict[str, Any] = http.get(f"/tasks/{task_id}").json()
        assert task["state"] in states, f"task {task_id} is {task['state']}, not one of {states}:\n{self.proc.log()}"
        return task


@pytest.fixture
def stack(spawn: Any, module_router: str, tmp_path: Path) -> Iterator[tuple[Stack, ScriptedRobot]]:
    router = module_router
    with (
        GoldenMapServer(snapshot("apartment")) as maps,
        Bus.open(CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router]))) as robot_bus,
    ):
        robot = ScriptedRobot(robot_bus, hold={"navigate"})
        try:
            yield Stack(spawn, router, maps, tmp_path / "planner.sqlite3"), robot
        finally:
            robot.close()


def sse(url: str, task_id: str, headers: dict[str, str] | None = None) -> list[dict[str, str]]:
    """Every event of a finished task's stream (the stream ends with the task)."""
    events: list[dict[str, str]] = []
    current: dict[str, str] = {}
    with httpx.stream("GET", f"{url}/tasks/{task_id}/events", headers=headers or {}, timeout=10) as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if not line:
                if current:
                    events.append(current)
                current = {}
                continue
            key, _, value = line.partition(":")
            current[key] = value.strip()
    return events


def test_http_api_auth_grounding_sse_and_restart(stack: tuple[Stack, ScriptedRobot]) -> None:
    s, robot = stack
    http = httpx.Client(base_url=s.url, timeout=10)
    body = {"instruction": "bring me the blue bottle"}
    assert http.post("/tasks", json=body).status_code == 401
    assert http.post("/tasks", json=body, headers={"Authorization": "Bearer nope"}).status_code == 403
    bad = http.post("/tasks", json={"instruction": "bring me the piano"}, headers=AUTH)
    assert bad.status_code == 422 and "no room named 'piano'" in bad.json()["detail"]["reason"]
    ask = http.post("/tasks", json={"instruction": "bring me the bottle"}, headers=AUTH)
    assert ask.status_code == 202 and ask.json()["state"] == "needs_clarification"
    assert ask.json()["question"].startswith("Which bottle")

    created = http.post("/tasks", json=body, headers=AUTH)
    assert created.status_code == 202, created.text
    task_id = created.json()["id"]
    assert [s["skill"] for s in created.json()["steps"]] == ["GOTO", "PICK", "GOTO", "HANDOVER"]
    held = robot.wait_goals(1)[0]
    assert held.action == "navigate" and held.goal_id.startswith(task_id)

    s.proc.kill()  # SIGKILL mid-goal; the robot then finishes the goal unobserved
    robot.release()
    assert robot.idle.wait(10)
    s.proc = s.start()
    task = s.wait_state(task_id, {"succeeded", "failed"})
    assert task["state"] == "succeeded", task
    ids = [g.goal_id for g in robot.goals]
    assert ids.count(held.goal_id) == 1 and len(ids) == len(set(ids)) == 4

    events = sse(s.url, task_id)
    kinds = [e["event"] for e in events]
    assert (
        kinds[0] == "created"
        and "state" in kinds
        and [int(e["id"]) for e in events] == sorted(int(e["id"]) for e in events)
    )
    assert json.loads(events[-1]["data"])["message"] == "all steps succeeded"
    resumed = sse(s.url, task_id, {"Last-Event-ID": events[-3]["id"]})
    assert [e["id"] for e in resumed] == [e["id"] for e in events[-2:]]

    listed = http.get("/tasks").json()["tasks"]
    assert {t["id"] for t in listed} >= {task_id, ask.json()["id"]}
    assert http.post(f"/tasks/{task_id}/cancel", headers=AUTH).status_code == 409
    assert http.post(f"/tasks/{task_id}/cancel").status_code == 401
    assert http.get("/tasks/nope").status_code == 404
    skills = http.get("/skills").json()
    assert [k["name"] for k in skills["skills"]] == ["GOTO", "LOOK_AT", "PICK", "PLACE", "HANDOVER"]
    assert http.get("/healthz").json()["backend"] == "rules"
    metrics = http.get("/metrics").text
    assert 'planner_tasks{state="succeeded"} 1.0' in metrics
    http.close()


def test_a_clarification_is_answered_and_a_task_is_cancelled_over_http(stack: tuple[Stack, ScriptedRobot]) -> None:
    s, robot = stack
    with httpx.Client(base_url=s.url, timeout=10) as http:
        task_id = http.post("/tasks", json={"instruction": "go to the bedroom"}, headers=AUTH).json()["id"]
        goal = robot.wait_goals(1)[0]  # held by the robot until cancelled
        assert http.post(f"/tasks/{task_id}/cancel", headers=AUTH).status_code == 202
        task = s.wait_state(task_id, {"cancelled", "failed", "succeeded"})
        assert task["state"] == "cancelled" and goal.goal_id in robot.cancels

        ask = http.post("/tasks", json={"instruction": "pick up the bottle"}, headers=AUTH).json()
        assert ask["state"] == "needs_clarification"
        again = http.post(f"/tasks/{ask['id']}/answer", json={"answer": "the green one"}, headers=AUTH)
        assert again.status_code == 202 and again.json()["state"] == "needs_clarification"
        answered = http.post(f"/tasks/{ask['id']}/answer", json={"answer": "the one in the bedroom"}, headers=AUTH)
        assert answered.status_code == 202 and answered.json()["state"] == "queued"
        assert answered.json()["answers"] == ["the green one", "the one in the bedroom"]
        task = s.wait_state(ask["id"], {"succeeded", "failed", "cancelled"})
        assert task["state"] == "succeeded" and [p["target"] for p in task["plan"]] == ["bottle-3", "bottle-3"]
        assert http.post(f"/tasks/{ask['id']}/answer", json={"answer": "x"}, headers=AUTH).status_code == 409


def test_an_object_not_in_the_map_is_searched_for_and_fetched_once_seen(
    spawn: Any, module_router: str, tmp_path: Path
) -> None:
    router = module_router
    with (
        GoldenMapServer(snapshot("apartment")) as maps,
        Bus.open(CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router]))) as robot_bus,
    ):
        robot = ScriptedRobot(robot_bus)
        port = free_port()
        env = {"TIMESIGHT_PLANNER__LOOK_SETTLE_S": "0.3", "TIMESIGHT_PLANNER__SEARCH_PLACES": "4"}
        user = scene("apartment")["user_xy"]
        proc = spawn(["planner", "--connect", router, "--map-url", maps.url, "--port", str(port),
                      "--database", str(tmp_path / "p.sqlite3"), "--user-position", str(user[0]), str(user[1])],
                     env)  # fmt: skip
        try:
            wait_for_port(port, 30)
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
                # nowhere in the map: searched for, and when the search finds nothing the robot says where it
                # looked and asks, offering the banana of another colour it knows
                r = http.post("/tasks", json={"instruction": "bring me the purple banana"})
                assert r.status_code == 202, (r.text, proc.log())
                assert r.json()["search_plans"] == [1]
                assert [s["skill"] for s in r.json()["plan"]][:2] == ["GOTO", "LOOK_AT"]
                deadline = time.monotonic() + 60
                while http.get(f"/tasks/{r.json()['id']}").json()["state"] != "needs_clarification":
                    assert time.monotonic() < deadline, proc.log()
                    time.sleep(0.2)
                asked = http.get(f"/tasks/{r.json()['id']}").json()
                why = asked["explanations"][-1]["text"]
                assert "4 places" in why and "not in the map when the task was given" in why, asked
                assert asked["question"].startswith("I did not find the purple banana"), asked
                assert "a yellow banana" in asked["question"], asked
                # an answer that picks none of the question's candidates asks again; one naming one takes it
                r = http.post(f"/tasks/{asked['id']}/answer", json={"answer": "the green one"})
                assert r.status_code == 202 and r.json()["state"] == "needs_clarification", r.text
                assert r.json()["question"] == asked["question"], r.text
                r = http.post(f"/tasks/{asked['id']}/answer", json={"answer": "yes, the first one"})
                assert r.status_code == 202 and r.json()["state"] == "queued", r.text
                assert [s["target"] for s in r.json()["plan"]] == ["banana-1", "banana-1", "user", "user"], r.text
                deadline = time.monotonic() + 60
                while (done := http.get(f"/tasks/{asked['id']}").json())["state"] not in ("succeeded", "failed"):
                    assert time.monotonic() < deadline, proc.log()
                    time.sleep(0.2)
                assert done["state"] == "succeeded", done
                assert next(g for g in reversed(robot.goals) if g.action == "pick").label == "banana"

                # the banana itself, in another room than the one named: asked at once; a "no" starts the search
                r = http.post("/tasks", json={"instruction": "bring me the banana from the bedroom"})
                assert r.status_code == 202 and r.json()["state"] == "needs_clarification", r.text
                assert r.json()["search_plans"] == [] and "not in the bedroom" in r.json()["question"], r.text
                declined = http.post(f"/tasks/{r.json()['id']}/answer", json={"answer": "no"})
                assert declined.status_code == 202, declined.text
                assert declined.json()["state"] == "queued" and declined.json()["search_plans"] == [2], declined.text
                assert http.post(f"/tasks/{r.json()['id']}/cancel").status_code == 202
                deadline = time.monotonic() + 60
                while http.get(f"/tasks/{r.json()['id']}").json()["state"] != "cancelled":
                    assert time.monotonic() < deadline, proc.log()
                    time.sleep(0.2)

                # a clause no skill can do is skipped, and the reply says so
                r = http.post("/tasks", json={"instruction": "bring me the banana and sit down"})
                assert r.status_code == 202 and "sit down" in (r.json()["reasoning"] or ""), r.text
                assert http.post(f"/tasks/{r.json()['id']}/cancel").status_code == 202

                # a green bottle the map has not seen: it turns up during the search, and is brought
                r = http.post("/tasks", json={"instruction": "bring me the green bottle"})
                assert r.status_code == 202 and r.json()["search_plans"] == [1], r.text
                task_id = r.json()["id"]
                looks = len([g for g in robot.goals if g.action == "look_at"])
                deadline = time.monotonic() + 30
                while len([g for g in robot.goals if g.action == "look_at"]) == looks:
                    assert time.monotonic() < deadline, proc.log()
                    time.sleep(0.05)
                snap = maps.get()
                cup = next(o for o in snap.objects if o.id == "cup-1")
                green = msgspec.structs.replace(
                    cup, id="bottle-9", label="bottle", attributes={"colour": "green"},
                    first_seen_ns=snap.stamp_ns + 1, last_seen_ns=snap.stamp_ns + 1,
                )  # fmt: skip
                maps.set(msgspec.structs.replace(snap, revision=snap.revision + 1, objects=[*snap.objects, green]))
                deadline = time.monotonic() + 60
                while (task := http.get(f"/tasks/{task_id}").json())["state"] not in ("succeeded", "failed"):
                    assert time.monotonic() < deadline, proc.log()
                    time.sleep(0.2)
            assert task["state"] == "succeeded", task
            assert task["plans"] == 2 and task["search_plans"] == [1] and not task["explanations"]
            assert [s["target"] for s in task["plan"]] == ["bottle-9", "bottle-9", "user", "user"]
            pick = next(g for g in reversed(robot.goals) if g.action == "pick")
            assert pick.label == "bottle" and pick.target is not None and pick.target.x == green.position[0]
        finally:
            robot.close()


def test_the_openai_backend_plans_through_the_service(spawn: Any, module_router: str, tmp_path: Path) -> None:
    router = module_router
    good = Reply.plan([("GOTO", "cup-1", None), ("PICK", "cup-1", None)])
    hallucinated = Reply.plan([("GOTO", "cup-9", None), ("PICK", "cup-9", None)])
    with (
        GoldenMapServer(snapshot("apartment")) as maps,
        FakeOpenAI([hallucinated, good], llamacpp=True) as llm,
        Bus.open(CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router]))) as robot_bus,
    ):
        robot = ScriptedRobot(robot_bus)
        port = free_port()
        env = {"TIMESIGHT_PLANNER__BACKEND": "openai", "TIMESIGHT_PLANNER__LLM__URL": llm.url}
        proc = spawn(["planner", "--connect", router, "--map-url", maps.url, "--port", str(port),
                      "--database", str(tmp_path / "p.sqlite3")], env)  # fmt: skip
        try:
            wait_for_port(port, 30)
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
                created = http.post("/tasks", json={"instruction": "pick up the red cup"})
                assert created.status_code == 202, (created.text, proc.log())
                assert created.json()["backend"] == "openai"
                assert [s["target"] for s in created.json()["plan"]] == ["cup-1", "cup-1"]
            assert robot.wait_goals(2)[1].action == "pick"
        finally:
            robot.close()
    kinds = [r.get("response_format", {}).get("type") for r in llm.requests]
    assert kinds == ["json_schema", "json_object", "json_object"]  # llama.cpp fallback, then the retry
    assert "cup-9" in llm.requests[2]["messages"][-1]["content"]


def test_a_deployment_synonyms_file_names_map_labels_and_a_malformed_one_stops_the_planner(
    spawn: Any, module_router: str, tmp_path: Path
) -> None:
    extra = tmp_path / "synonyms.toml"
    extra.write_text('[synonyms]\nbanana = ["plantain"]\n')
    broken = tmp_path / "broken.toml"
    broken.write_text("[synonyms\nbanana = \n")
    user = scene("apartment")["user_xy"]
    with GoldenMapServer(snapshot("apartment")) as maps:
        port = free_port()
        args = ["planner", "--connect", module_router, "--map-url", maps.url, "--port", str(port)]
        args += ["--database", str(tmp_path / "p.sqlite3"), "--user-position", str(user[0]), str(user[1])]
        proc = spawn(args, {"TIMESIGHT_PLANNER__SYNONYMS_FILES": str(extra)})
        wait_for_port(port, 30)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
            r = http.post("/tasks", json={"instruction": "bring me the plantain"})
        assert r.status_code == 202 and r.json()["plan"][1]["target"] == "banana-1", (r.text, proc.log())
        proc.stop()

        again = [*args[:5], "--port", str(free_port()), "--database", str(tmp_path / "q.sqlite3")]
        bad = spawn(again, {"TIMESIGHT_PLANNER__SYNONYMS_FILES": str(broken)})
        assert bad.popen.wait(30) != 0
        assert "synonyms_files" in bad.log() and "broken.toml" in bad.log(), bad.log()
