"""Opt-in protocol check against a real OpenAI-compatible server (``make test-llm``; not part of CI).

Collected only when TIMESIGHT_LLM_URL is set, e.g. a llama.cpp server serving the PyPI gemma3-270m GGUF
(see docs/PLANNER.md). That base model writes junk plans, so this checks the protocol — the
request shape the server accepts, the fallback the backend settles on, a decodable reply, the
validator's verdict — not plan quality.
"""

from __future__ import annotations

import os

import pytest

from services.planner.llm import ChatClient, OpenAIBackend
from services.planner.planning import TaskPlanner
from services.planner.request import PlanRequest
from tests.planner.golden import view

URL = os.environ.get("TIMESIGHT_LLM_URL", "")
# Marked llm: tests/conftest.py deselects it (not a skip) unless TIMESIGHT_LLM_URL is set.
pytestmark = [pytest.mark.slow, pytest.mark.llm]


def test_a_real_server_answers_in_a_structured_mode_and_the_plan_is_judged() -> None:
    client = ChatClient(URL, os.environ.get("TIMESIGHT_LLM_MODEL", "default"), timeout_s=120.0, retries=1)
    planner = TaskPlanner(OpenAIBackend(client), max_attempts=2)
    outcome = planner.plan(PlanRequest("bring me the blue bottle", view("apartment"), robot_xy=(3.0, 1.0)))
    assert outcome.status != "unavailable", outcome.error
    assert client.mode in ("json_schema", "json_object", "prompt")
    assert outcome.status in ("ok", "failed", "clarify")
    if outcome.status == "ok":
        assert outcome.plan is not None and outcome.plan.steps
    else:
        assert outcome.error or outcome.question
