"""The ``openai`` backend: any OpenAI-compatible chat-completions endpoint, structured output with fallbacks.

Servers differ in what structured output they accept: OpenAI and vLLM take
``response_format={"type": "json_schema", ...}``; llama.cpp's Python server answers that with
HTTP 500 and wants ``{"type": "json_object", "schema": S}`` with ``$defs`` inlined; anything
else can still be prompted. ``auto`` mode walks that list once and keeps the first mode that
answers; every plan is validated whatever the mode.
"""

from __future__ import annotations

import json
import logging
import re
import time
from collections.abc import Callable, Sequence
from typing import Any

import httpx
import msgspec

from services.planner.explainer import Explainer, Explanation, Failure, RulesExplainer
from services.planner.mapview import MapView
from services.planner.request import BackendError, BackendOutputError, PlanRequest, Rejection
from services.planner.skills import Plan, decode_plan, inline_refs, plan_schema, skills_json
from shared.messages import MapEvent, RobotState

log = logging.getLogger("timesight.planner.llm")

MODES = ("json_schema", "json_object", "prompt")
FALLBACK_STATUS = frozenset({400, 404, 415, 422, 500, 501})  # a server that refuses the response_format
RETRY_STATUS = frozenset({408, 429, 502, 503, 504})
_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.S)
_THINK = re.compile(r"<think>.*?</think>", re.S)


class ChatClient:
    """POST ``{url}/chat/completions`` with timeouts, retries with backoff, and response-format fallback.

    Blocks for up to ``(retries + 1) * timeout_s`` per call and mode.
    """

    def __init__(
        self,
        url: str,
        model: str,
        api_key: str = "",
        timeout_s: float = 30.0,
        retries: int = 2,
        response_format: str = "auto",
        temperature: float = 0.0,
        max_tokens: int = 512,
        backoff_s: float = 0.5,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if response_format != "auto" and response_format not in MODES:
            raise ValueError(f"response_format {response_format!r} is not auto or one of {', '.join(MODES)}")
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self.url = url.rstrip("/")
        self.model = model
        self.retries = retries
        self.temperature = temperature
        self.max_tokens = max_tokens
        self.backoff_s = backoff_s
        self._sleep = sleep
        self._modes: list[str] = list(MODES) if response_format == "auto" else [response_format]
        self._http = httpx.Client(timeout=timeout_s, headers=headers)

    @property
    def mode(self) -> str:
        """The response-format mode the next call tries first."""
        return self._modes[0]

    def complete(self, messages: list[dict[str, str]], schema: dict[str, Any], name: str = "plan") -> str:
        """The assistant's text for ``messages``, constrained by ``schema`` where the server allows."""
        last_error = ""
        while True:
            mode = self._modes[0]
            body: dict[str, Any] = {
                "model": self.model,
                "messages": messages,
                "temperature": self.temperature,
                "max_tokens": self.max_tokens,
            }
            if mode == "json_schema":
                body["response_format"] = {
                    "type": "json_schema",
                    "json_schema": {"name": name, "strict": True, "schema": schema},
                }
            elif mode == "json_object":
                body["response_format"] = {"type": "json_object", "schema": inline_refs(schema)}
            response = self._post(body)
            if response.status_code == 200:
                return _content(response)
            last_error = f"HTTP {response.status_code}: {response.text[:300]}"
            if response.status_code in FALLBACK_STATUS and len(self._modes) > 1:
                log.warning("%s refused response_format %s (%s); falling back", self.url, mode, last_error)
                self._modes.pop(0)
                continue
            raise BackendError(f"{self.url}/chat/completions answered {last_error}")

    def _post(self, body: dict[str, Any]) -> httpx.Response:
        error = ""
        for attempt in range(self.retries + 1):
            try:
                response = self._http.post(f"{self.url}/chat/completions", json=body)
            except httpx.TimeoutException as e:
                error = f"timed out ({e.__class__.__name__})"
            except httpx.TransportError as e:
                error = f"unreachable: {e}"
            else:
                if response.status_code not in RETRY_STATUS:
                    return response
                error = f"HTTP {response.status_code}"
            log.warning("%s attempt %d/%d %s", self.url, attempt + 1, self.retries + 1, error)
            if attempt < self.retries:
                self._sleep(self.backoff_s * 2**attempt)
        raise BackendError(f"{self.url}/chat/completions {error} after {self.retries + 1} tries")

    def close(self) -> None:
        self._http.close()


def _content(response: httpx.Response) -> str:
    try:
        data = response.json()
        choice = data["choices"][0]
        content = choice["message"]["content"]
    except (ValueError, KeyError, IndexError, TypeError) as e:
        raise BackendOutputError(f"not a chat completion: {e}", response.text[:2000]) from e
    if not isinstance(content, str):
        raise BackendOutputError("the completion has no text content", response.text[:2000])
    content = _THINK.sub("", content)  # reasoning models (DeepSeek-R1, Qwen3) think out loud first
    if choice.get("finish_reason") == "length":
        raise BackendOutputError("the reply was cut off at max_tokens; answer with a shorter plan", content)
    return content


def extract_json(text: str) -> Any:
    """The JSON object in a completion: the whole text, a ```json fence, or the outermost braces."""
    candidates = [text.strip()]
    candidates += [m.strip() for m in _FENCE.findall(text)]
    if "{" in text and "}" in text:
        candidates.append(text[text.index("{") : text.rindex("}") + 1])
    error = "no JSON object in the reply"
    for cand in candidates:
        try:
            return json.loads(cand)
        except json.JSONDecodeError as e:
            error = f"not valid JSON: {e}"
    raise BackendOutputError(error, text)


SYSTEM_PROMPT = """You are the task planner of an assistive mobile robot with one arm.
Turn the user's instruction into a plan: a list of skill calls, using ONLY ids that appear in the map.
The person speaking is "user" ("me", "here"). Skills (with preconditions and effects):
{skills}
Rules: GOTO an object before LOOK_AT or PICK it; GOTO a piece of furniture before PLACE on it; GOTO "user"
before HANDOVER; the gripper holds one object at a time. When several objects fit the instruction equally well,
return no steps and a short question in "question". Never act on another object than the one named: when no
object has the colour, label or place the user said, return no steps and ask whether the closest one will do
("There is no green cup; there is a white cup on the kitchen counter. Shall I bring that one?").
Reply with one JSON object matching this schema, nothing else:
{schema}
Example, for "bring me the red cup" with cup-2 the only red cup:
{{"reasoning": "cup-2 is the red cup", "steps": [{{"skill": "GOTO", "target": "cup-2", "object": null}},
{{"skill": "PICK", "target": "cup-2", "object": null}}, {{"skill": "GOTO", "target": "user", "object": null}},
{{"skill": "HANDOVER", "target": "user", "object": "cup-2"}}], "question": null}}"""


class OpenAIBackend:
    """Task-planner backend over a ChatClient; validation errors go back into the conversation."""

    name = "openai"

    def __init__(self, client: ChatClient) -> None:
        self.client = client

    def messages(self, request: PlanRequest, rejections: Sequence[Rejection]) -> list[dict[str, str]]:
        """The chat for one request, including earlier refused attempts and why they were refused."""
        schema = plan_schema(sorted(request.view.ids()))
        system = SYSTEM_PROMPT.format(skills=json.dumps(skills_json()), schema=json.dumps(inline_refs(schema)))
        view = request.view
        user = (
            "at an unknown position" if view.user_xy is None else f"at ({view.user_xy[0]:.2f}, {view.user_xy[1]:.2f})"
        )
        situation = [
            f"The user (id 'user') is {user}.",
            f"The robot is in {view.room_name(request.start_room)}.",
            f"It holds {request.holding}." if request.holding else "Its gripper is empty.",
        ]
        if request.look_again:
            situation.append("LOOK_AT these before acting on them: " + ", ".join(sorted(request.look_again)))
        if request.answers:
            situation.append(
                "The user answered earlier questions about this instruction: " + " / ".join(request.answers)
            )
        if request.avoid:
            situation.append("Do not put things on these, they failed: " + ", ".join(sorted(request.avoid)))
        if request.feedback:
            situation.append("Earlier attempts of this task failed: " + " ".join(request.feedback))
        text = (
            f"Map:\n{request.map_prompt or view.prompt()}\n\n"
            + " ".join(situation)
            + f"\n\nInstruction: {request.instruction}"
        )
        chat = [{"role": "system", "content": system}, {"role": "user", "content": text}]
        for r in rejections:
            chat.append({"role": "assistant", "content": r.raw})
            chat.append(
                {
                    "role": "user",
                    "content": "That plan was rejected:\n- "
                    + "\n- ".join(r.problems)
                    + "\nReply with a corrected plan as one JSON object.",
                }
            )
        return chat

    def propose(self, request: PlanRequest, rejections: list[Rejection]) -> Plan:
        schema = plan_schema(sorted(request.view.ids()))
        text = self.client.complete(self.messages(request, rejections), schema)
        data = extract_json(text)
        try:
            return decode_plan(data)
        except msgspec.ValidationError as e:
            raise BackendOutputError(f"the JSON is not a plan: {e}", text) from e


EXPLAIN_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {"text": {"type": "string"}, "suggestion": {"type": "string"}},
    "required": ["text", "suggestion"],
    "additionalProperties": False,
}


class LLMExplainer:
    """Phrases the rules explainer's facts with an LLM; the rules' hint decides what happens next.

    Falls back to the rules explanation when the endpoint fails or answers nonsense.
    """

    def __init__(self, client: ChatClient, rules: Explainer | None = None) -> None:
        self.client = client
        self.rules = rules or RulesExplainer()

    def explain(
        self, failure: Failure, view: MapView, history: Sequence[MapEvent], robot: RobotState | None
    ) -> Explanation:
        base = self.rules.explain(failure, view, history, robot)
        facts = {
            "failure_reason": failure.reason,
            "robot_message": failure.message,
            "step": None if failure.step is None else msgspec.to_builtins(failure.step),
            "facts": base.text,
            "objects": [view.describe(o) for o in base.objects],
        }
        chat = [
            {
                "role": "system",
                "content": "Explain a robot's failed step to its user in one or two sentences, and suggest what the "
                "planner should do next. Reply as JSON: " + json.dumps(EXPLAIN_SCHEMA),
            },
            {"role": "user", "content": json.dumps(facts)},
        ]
        try:
            data = extract_json(self.client.complete(chat, EXPLAIN_SCHEMA, name="explanation"))
            text, suggestion = str(data["text"]).strip(), str(data["suggestion"]).strip()
        except (BackendError, BackendOutputError, KeyError, TypeError) as e:
            log.warning("LLM explanation failed (%s); using the rules explanation", e)
            return base
        if not text:
            return base
        return Explanation(
            reason=base.reason,
            text=text,
            suggestion=suggestion or base.suggestion,
            hint=base.hint,
            objects=base.objects,
            stamp_ns=base.stamp_ns,
            source="llm",
        )
