"""Tasks through the whole stack while a person changes the world (issue #9, part 3).

The simulator renders, perception runs the shipped model, the mapstore tracks, the planner plans,
executes and replans: no part is replaced. The test plays the person who moves or takes the target.
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.stack import Stack, ended, running_a_step

pytestmark = [pytest.mark.e2e, pytest.mark.integration, pytest.mark.slow]

INSTRUCTION = "bring me the blue bottle from the kitchen"
KITCHEN = {"kitchen_table", "kitchen_counter"}


@pytest.fixture
def stack(router: str, spawn: Any, tmp_path: Path) -> Iterator[Stack]:
    s = Stack(spawn, router, tmp_path)
    try:
        s.survey(KITCHEN)
        yield s
    finally:
        s.close()


def blue_bottles(stack: Stack) -> list[dict[str, Any]]:
    return [o for o in stack.objects(label="bottle") if o["attributes"].get("colour") == "blue"]


def handed_over(stack: Stack, object_id: str) -> bool:
    truth = stack.control("truth")
    obj = next((o for o in truth.objects if o.id == object_id), None)
    return obj is not None and obj.attributes.get("holder") == "user"


def test_a_target_moved_during_the_task_is_followed_and_delivered(stack: Stack) -> None:
    assert [o["room"] for o in blue_bottles(stack)] == ["kitchen"], stack.objects()
    r = stack.post_task(INSTRUCTION)
    assert r.status_code == 202, r.text
    task_id = r.json()["id"]
    stack.wait_task(task_id, running_a_step)
    stack.control("move", id="blue_bottle", x=1.85, y=1.25, z=0.75)  # 0.38 m along the table, while it drives
    task = stack.wait_task(task_id, ended)
    assert task["state"] == "succeeded", (task, stack.logs())
    assert handed_over(stack, "blue_bottle")
    pick = next(s for s in reversed(task["steps"]) if s["skill"] == "PICK" and s["status"] == "succeeded")
    target = pick["goal"]["target"]
    assert abs(target["x"] - 1.85) < 0.1 and abs(target["y"] - 1.25) < 0.1, pick  # where it is now, not was
    assert task["plans"] >= 2 and task["explanations"], task  # it noticed the move and replanned


def test_a_target_taken_away_is_searched_for_then_the_robot_asks_and_says_why(stack: Stack) -> None:
    refused = stack.post_task("bring me the piano")  # no such thing: refused, with the reason
    assert refused.status_code == 422 and "piano" in refused.json()["detail"]["reason"]
    missing = stack.post_task("bring me the green banana")  # not in the map: searched for, first in the kitchen
    assert missing.status_code == 202 and missing.json()["search_plans"] == [1], missing.text
    assert stack.http.post(f"{stack.planner_url}/tasks/{missing.json()['id']}/cancel").status_code == 202
    assert stack.wait_task(missing.json()["id"], ended, timeout_s=60)["state"] == "cancelled"
    r = stack.post_task(INSTRUCTION)
    assert r.status_code == 202, r.text
    task_id = r.json()["id"]
    stack.wait_task(task_id, running_a_step)
    stack.control("remove", id="blue_bottle")  # someone took it away for good
    # ... and the world's other blue bottle (on the bathroom cabinet, unmapped after the kitchen survey):
    # a search that finds it cannot tell it from the kitchen's bottle carried there, and brings it
    stack.control("remove", id="bathroom_bottle")
    task = stack.wait_task(task_id, ended, timeout_s=400)
    assert task["state"] == "needs_clarification", (task, stack.logs())
    assert task["question"].startswith("I did not find the blue bottle"), task
    assert task["explanations"][-1]["reason"] == "not_found", task
    assert task["explanations"] and all(e["text"] for e in task["explanations"]), task
    # the first explanation is about the bottle not being where the map said; then it searched
    assert task["explanations"][0]["reason"] in ("no_object_at_target", "target_vanished", "target_moved"), task
    assert task["plans"] >= 2, task  # it did not give up at the first failure: it replanned or searched
    looks = [s for s in task["steps"] if s["skill"] == "LOOK_AT" and s["status"] == "succeeded"]
    tried = [s for s in task["steps"] if s["status"] in ("succeeded", "failed") and s["plan"] > 1]
    assert looks or len(tried) >= 2, [(s["plan"], s["skill"], s["target"], s["status"]) for s in task["steps"]]
    truth = stack.control("truth")
    assert not any(o.attributes.get("holder") == "user" for o in truth.objects)  # nothing else was handed over
    assert not any(s["skill"] == "PICK" and s["status"] == "succeeded" for s in task["steps"])  # nor grasped


def test_killing_the_mapstore_mid_task_loses_no_map_state_and_the_task_carries_on(stack: Stack) -> None:
    r = stack.post_task(INSTRUCTION)
    assert r.status_code == 202, r.text
    task_id = r.json()["id"]
    stack.wait_task(task_id, running_a_step)
    acked = stack.http.get(f"{stack.map_url}/map").json()  # an answer sent: acknowledged
    assert any(o["label"] == "bottle" for o in acked["objects"])
    mapstore = stack.procs["mapstore"]
    os.killpg(mapstore.popen.pid, signal.SIGKILL)
    mapstore.popen.wait(10)
    stack.start_mapstore()  # same database, same port
    after = stack.http.get(f"{stack.map_url}/map").json()
    assert after["revision"] >= acked["revision"]
    removed = {
        e["payload"]["id"]
        for e in events_between(stack, acked["revision"], after["revision"])
        if e["kind"] == "object_removed"
    }
    kept = {o["id"] for o in after["objects"]}
    assert {o["id"] for o in acked["objects"]} - kept <= removed  # gone only through a journalled removal
    task = stack.wait_task(task_id, ended)
    assert task["state"] == "succeeded", (task, stack.logs())
    assert handed_over(stack, "blue_bottle")


def events_between(stack: Stack, since: int, until: int) -> list[dict[str, Any]]:
    """The MapEvents with ``since < revision <= until``, replayed by GET /events (SSE)."""
    out: list[dict[str, Any]] = []
    if until <= since:
        return out
    with stack.http.stream("GET", f"{stack.map_url}/events", params={"since": since}) as r:
        for line in r.iter_lines():
            if line.startswith("data:"):
                event = json.loads(line[5:])
                out.append(event)
                if event["revision"] >= until:
                    break
    return out
