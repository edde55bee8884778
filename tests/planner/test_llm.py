"""The openai backend against a local OpenAI-compatible server: good, malformed, hallucinated, slow, llama.cpp."""

from __future__ import annotations

import json

import pytest

from services.planner.explainer import Failure
from services.planner.llm import ChatClient, LLMExplainer, OpenAIBackend, extract_json
from services.planner.planning import TaskPlanner
from services.planner.request import BackendOutputError, PlanRequest
from services.planner.skills import Step
from tests.planner.fake_llm import FakeOpenAI, Reply
from tests.planner.golden import view

GOOD = [
    ("GOTO", "bottle-1", None),
    ("PICK", "bottle-1", None),
    ("GOTO", "user", None),
    ("HANDOVER", "user", "bottle-1"),
]


def planner(url: str, timeout_s: float = 5.0, retries: int = 1, mode: str = "auto") -> TaskPlanner:
    client = ChatClient(url, "fake-model", api_key="k", timeout_s=timeout_s, retries=retries, response_format=mode,
                        backoff_s=0.01)  # fmt: skip
    return TaskPlanner(OpenAIBackend(client), max_attempts=3)


def request(instruction: str = "bring me the blue bottle") -> PlanRequest:
    return PlanRequest(instruction, view("apartment"), robot_xy=(3.0, 1.0))


def test_a_good_plan_is_accepted_with_json_schema_and_the_map_in_the_prompt() -> None:
    with FakeOpenAI([Reply.plan(GOOD)]) as llm:
        outcome = planner(llm.url).plan(request())
    assert outcome.status == "ok" and outcome.plan is not None and outcome.attempts == 1
    assert [(s.skill, s.target) for s in outcome.plan.steps] == [(s, t) for s, t, _ in GOOD]
    body = llm.requests[0]
    fmt = body["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    assert "bottle-1" in fmt["json_schema"]["schema"]["$defs"]["Step"]["properties"]["target"]["enum"]
    assert body["model"] == "fake-model" and body["temperature"] == 0.0
    assert "bottle-1: bottle, blue, kitchen" in body["messages"][1]["content"]
    assert body["messages"][1]["content"].endswith("Instruction: bring me the blue bottle")


def test_malformed_json_is_fed_back_and_the_retry_succeeds() -> None:
    with FakeOpenAI([Reply("Sure! Here is the plan: {steps: [GOTO bottle"), Reply.plan(GOOD)]) as llm:
        outcome = planner(llm.url).plan(request())
    assert outcome.status == "ok" and outcome.attempts == 2
    retry = llm.requests[1]["messages"]
    assert retry[-2] == {"role": "assistant", "content": "Sure! Here is the plan: {steps: [GOTO bottle"}
    assert "not valid JSON" in retry[-1]["content"]


def test_a_hallucinated_id_is_rejected_then_corrected() -> None:
    bad = [("GOTO", "bottle-7", None), ("PICK", "bottle-7", None)]
    with FakeOpenAI([Reply.plan(bad), Reply.plan(GOOD)]) as llm:
        outcome = planner(llm.url).plan(request())
    assert outcome.status == "ok" and outcome.attempts == 2
    assert "'bottle-7', which is not in the map" in llm.requests[1]["messages"][-1]["content"]


def test_a_backend_that_keeps_hallucinating_fails_clearly_after_the_bound() -> None:
    bad = Reply.plan([("GOTO", "bottle-7", None)])
    with FakeOpenAI([bad, bad, bad, bad]) as llm:
        outcome = planner(llm.url).plan(request())
    assert outcome.status == "failed" and outcome.attempts == 3 and len(llm.requests) == 3
    assert outcome.error is not None and "no valid plan after 3 attempts" in outcome.error


def test_a_guess_among_ambiguous_bottles_becomes_a_question() -> None:
    guess = Reply.plan([("GOTO", "bottle-2", None), ("PICK", "bottle-2", None)])
    with FakeOpenAI([guess, guess, guess]) as llm:
        outcome = planner(llm.url).plan(request("pick up the bottle"))
    assert outcome.status == "clarify" and outcome.question is not None and "Which bottle" in outcome.question
    with FakeOpenAI([Reply.plan([], question="Which bottle, the blue or the red one?")]) as llm:
        asked = planner(llm.url).plan(request("pick up the bottle"))
    assert asked.status == "clarify" and asked.question == "Which bottle, the blue or the red one?"


def test_a_timeout_is_retried_and_then_reported_unavailable() -> None:
    slow = Reply(Reply.plan(GOOD).content, delay_s=5.0)
    with FakeOpenAI([slow, Reply.plan(GOOD)]) as llm:
        outcome = planner(llm.url, timeout_s=0.3, retries=1).plan(request())
    assert outcome.status == "ok" and len(llm.requests) == 2
    with FakeOpenAI([slow, slow]) as llm:
        outcome = planner(llm.url, timeout_s=0.3, retries=1).plan(request())
    assert outcome.status == "unavailable" and outcome.error is not None and "timed out" in outcome.error


def test_llamacpp_refuses_json_schema_so_the_backend_inlines_the_schema_as_json_object() -> None:
    with FakeOpenAI([Reply.plan(GOOD), Reply.plan(GOOD)], llamacpp=True) as llm:
        p = planner(llm.url)
        first = p.plan(request())
        second = p.plan(request())
    assert first.status == "ok" and second.status == "ok"
    types = [r.get("response_format", {}).get("type") for r in llm.requests]
    assert types == ["json_schema", "json_object", "json_object"]  # the fallback sticks
    schema = llm.requests[1]["response_format"]["schema"]
    assert "$defs" not in json.dumps(schema) and schema["properties"]["steps"]["items"]["type"] == "object"


def test_a_server_without_structured_output_is_prompted_and_fenced_json_is_read() -> None:
    fenced = Reply("```json\n" + Reply.plan(GOOD).content + "\n```")
    with FakeOpenAI([Reply("no", status=400), Reply("no", status=400), fenced]) as llm:
        outcome = planner(llm.url).plan(request())
    assert outcome.status == "ok"
    assert "response_format" not in llm.requests[2] and "schema" in llm.requests[2]["messages"][0]["content"]


def test_auth_errors_are_not_retried() -> None:
    with FakeOpenAI([Reply("bad key", status=401)]) as llm:
        outcome = planner(llm.url).plan(request())
    assert outcome.status == "unavailable" and "401" in (outcome.error or "") and len(llm.requests) == 1


def test_extract_json_finds_the_object_or_says_why_not() -> None:
    assert extract_json('noise {"a": 1} trailing') == {"a": 1}
    with pytest.raises(BackendOutputError, match="not valid JSON"):
        extract_json("no braces at all")


def test_llm_explainer_phrases_and_falls_back_to_rules() -> None:
    v = view("apartment")
    failure = Failure("no_path", "blocked", Step(skill="GOTO", target="bottle-1"), None, v.now_ns)
    phrased = Reply(json.dumps({"text": "The hallway is blocked.", "suggestion": "Try the other door."}))
    with FakeOpenAI([phrased, Reply("oops", status=500)]) as llm:
        client = ChatClient(llm.url, "m", retries=0, response_format="json_schema", backoff_s=0.01)
        explainer = LLMExplainer(client)
        good = explainer.explain(failure, v, [], None)
        fallback = explainer.explain(failure, v, [], None)
    assert good.source == "llm" and good.text == "The hallway is blocked." and good.hint == "replan"
    assert fallback.source == "rules" and "no path" in fallback.text


def test_thinking_is_stripped_and_a_truncated_reply_is_fed_back() -> None:
    thought = Reply("<think>The user wants {the bottle}.</think>" + Reply.plan(GOOD).content)
    cut = Reply('{"reasoning": "x", "steps": [{"skill": "GO', finish_reason="length")
    with FakeOpenAI([cut, thought]) as llm:
        outcome = planner(llm.url).plan(request())
    assert outcome.status == "ok" and outcome.attempts == 2
    assert "cut off" in llm.requests[1]["messages"][-1]["content"]
