"""Task records: the state machine, the event log, SQLite persistence across a reopen; settings."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.planner.explainer import Explanation
from services.planner.llm import OpenAIBackend
from services.planner.service import make_backend
from services.planner.settings import BackendKind, PlannerSettings
from services.planner.skills import Step
from services.planner.store import TaskStore
from services.planner.tasks import TaskBook, TransitionError
from shared.config import load_settings

STEPS = [Step(skill="GOTO", target="cup-1"), Step(skill="PICK", target="cup-1")]


def test_state_machine_allows_the_documented_moves_only(tmp_path: Path) -> None:
    book = TaskBook(TaskStore(tmp_path / "t.sqlite3"))
    task = book.create("pick up the cup", "rules", STEPS)
    assert task.state == "queued" and [s.skill for s in task.current_steps()] == ["GOTO", "PICK"]
    with pytest.raises(TransitionError):
        book.transition(task.id, "succeeded")
    book.transition(task.id, "running")
    book.transition(task.id, "replanning")
    book.add_plan(task.id, [Step(skill="GOTO", target="cup-2")])
    book.transition(task.id, "running")
    done = book.transition(task.id, "succeeded")
    assert done.plans == 2 and [s.status for s in done.steps] == ["skipped", "skipped", "pending"]
    with pytest.raises(TransitionError):
        book.transition(task.id, "running")


def test_a_search_and_the_plan_that_found_the_target_are_not_replans(tmp_path: Path) -> None:
    book = TaskBook(TaskStore(tmp_path / "t.sqlite3"))
    task = book.create("bring me the cup", "rules", STEPS)
    assert task.replans == 0
    book.add_plan(task.id, STEPS)  # after a failure
    assert book.get(task.id).replans == 1  # type: ignore[union-attr]
    search = book.add_plan(task.id, [Step(skill="GOTO", target="shelf"), Step(skill="LOOK_AT", target="shelf")],
                           search=True)  # fmt: skip
    assert search.searching and search.replans == 1
    found = book.add_plan(task.id, STEPS)  # the search's look found it
    assert not found.searching and found.plans == 4 and found.replans == 1
    assert book.add_plan(task.id, STEPS).replans == 2  # its grasp failed: a replan again

    looks = [Step(skill="GOTO", target="shelf"), Step(skill="LOOK_AT", target="shelf")]
    first = book.create("bring me the green cup", "rules", looks, search=True)  # no green cup in the map yet
    assert first.searching and first.search_plans == [1] and first.replans == 0
    found = book.add_plan(first.id, STEPS)
    assert not found.searching and found.replans == 0
    assert book.add_plan(first.id, STEPS).replans == 1
    assert book.get(first.id).search_plans == [1]  # type: ignore[union-attr]  # and it is stored


def test_tasks_and_events_survive_a_reopen(tmp_path: Path) -> None:
    path = tmp_path / "t.sqlite3"
    store = TaskStore(path)
    book = TaskBook(store)
    task = book.create("pick up the cup", "rules", STEPS)
    book.transition(task.id, "running")
    book.add_explanation(
        task.id,
        Explanation(reason="no_path", text="blocked", suggestion="retry", hint="replan", objects=[], stamp_ns=5),
    )
    kinds = [e.kind for e in book.events(task.id)]
    store.close()
    again = TaskBook(TaskStore(path))
    loaded = again.get(task.id)
    assert loaded is not None and loaded.state == "running" and loaded.explanations[0].text == "blocked"
    assert [e.kind for e in again.events(task.id)] == kinds == ["created", "plan", "state", "explanation"]
    assert [t.id for t in again.unfinished()] == [task.id]
    again.log(task.id, "log", "after reopen")
    assert again.events(task.id)[-1].seq == len(kinds) + 1


def test_wait_events_returns_new_events_and_times_out(tmp_path: Path) -> None:
    book = TaskBook(TaskStore(":memory:"))
    task = book.create("go to the kitchen", "rules", [Step(skill="GOTO", target="kitchen")])
    assert [e.seq for e in book.wait_events(task.id, 0, 0.1)] == [1, 2]
    assert book.wait_events(task.id, 2, 0.05) == []
    cancelled = book.request_cancel(task.id)
    assert cancelled.cancel_requested and book.wait_events(task.id, 2, 0.1)[0].message == "cancel requested"


def test_settings_from_environment_select_the_openai_backend() -> None:
    env = {
        "TIMESIGHT_PLANNER__BACKEND": "openai",
        "TIMESIGHT_PLANNER__LLM__URL": "http://127.0.0.1:9/v1",
        "TIMESIGHT_PLANNER__LLM__API_KEY": "k",
        "TIMESIGHT_PLANNER__USER_POSITION": "[1.5, 2.0]",
        "TIMESIGHT_PLANNER__TOKEN": "t",
    }
    settings = load_settings(PlannerSettings, "planner", env=env)
    assert settings.backend == BackendKind.OPENAI and settings.llm.api_key == "k"
    assert settings.user_position == [1.5, 2.0] and settings.token == "t"
    backend, _ = make_backend(settings)
    assert isinstance(backend, OpenAIBackend) and backend.client.url == "http://127.0.0.1:9/v1"
