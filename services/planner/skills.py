"""The robot's skills: names, arguments, preconditions, effects, and the plan JSON schema (pure)."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import msgspec

SkillName = Literal["GOTO", "PICK", "PLACE", "HANDOVER", "LOOK_AT"]
SKILL_NAMES: tuple[str, ...] = ("GOTO", "LOOK_AT", "PICK", "PLACE", "HANDOVER")
USER = "user"  # the target id of the person who gives the instruction ("me")
MAX_ENUM = 400  # OpenAI's strict mode caps enum sizes; beyond this ids are left free (the validator checks them)


class Step(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One skill call. ``target`` is a map id (object or room) or ``"user"``; ``object`` is the
    object being carried by PLACE and HANDOVER (the held object when omitted)."""

    skill: str
    target: str
    object: str | None = None


class Plan(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A backend's answer: steps to run, or a question to ask the user when the instruction is ambiguous."""

    steps: list[Step] = []
    question: str | None = None
    reasoning: str = ""


@dataclass(frozen=True)
class SkillSpec:
    """What a skill does, in words the LLM and a person read; the validator enforces the same rules."""

    name: SkillName
    action: str  # the ActionGoal action it becomes
    description: str
    target: str
    object: str
    preconditions: tuple[str, ...]
    effects: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "action": self.action,
            "description": self.description,
            "arguments": {"target": self.target, "object": self.object},
            "preconditions": list(self.preconditions),
            "effects": list(self.effects),
        }


SKILLS: tuple[SkillSpec, ...] = (
    SkillSpec(
        name="GOTO",
        action="navigate",
        description="Drive the base to a room, to an approach pose ~0.6 m from an object, or to the user.",
        target="a room id, an object id, or 'user'",
        object="unused",
        preconditions=("target is a room, an object of the map, or the user", "target is not the held object"),
        effects=("robot is at target",),
    ),
    SkillSpec(
        name="LOOK_AT",
        action="look_at",
        description="Point the camera at an object so the map refreshes its position before acting on it.",
        target="an object id",
        object="unused",
        preconditions=("target is an object of the map", "robot is at target or in its room"),
        effects=("target has been observed again",),
    ),
    SkillSpec(
        name="PICK",
        action="pick",
        description="Grasp a small object at its believed map position.",
        target="an object id (a graspable class)",
        object="unused",
        preconditions=("the gripper is empty", "target is a graspable object, not held", "robot is at target"),
        effects=("robot holds target",),
    ),
    SkillSpec(
        name="PLACE",
        action="place",
        description="Put the held object down on a piece of furniture.",
        target="a furniture object id (the support)",
        object="the held object id",
        preconditions=("robot holds object", "target is furniture", "robot is at target"),
        effects=("the gripper is empty", "object is on target"),
    ),
    SkillSpec(
        name="HANDOVER",
        action="handover",
        description="Give the held object to the user.",
        target="'user'",
        object="the held object id",
        preconditions=("robot holds object", "robot is at the user"),
        effects=("the gripper is empty", "the user has object"),
    ),
)
SKILLS_BY_NAME: dict[str, SkillSpec] = {s.name: s for s in SKILLS}


def skills_json() -> list[dict[str, Any]]:
    """The skill catalogue as served at ``GET /skills``."""
    return [s.to_json() for s in SKILLS]


def plan_schema(ids: Sequence[str] | None = None) -> dict[str, Any]:
    """JSON schema of a :class:`Plan` (with a ``$defs`` Step, as OpenAI and vLLM accept it).

    ``ids`` (map ids plus ``"user"``) become an enum on ``target`` and ``object``, so a
    constrained decoder cannot name an id that is not in the map (up to ``MAX_ENUM`` ids).
    """
    id_schema: dict[str, Any] = {"type": "string"}
    if ids and len(set(ids)) <= MAX_ENUM:
        id_schema = {"type": "string", "enum": sorted(set(ids))}
    step = {
        "type": "object",
        "properties": {
            "skill": {"type": "string", "enum": list(SKILL_NAMES)},
            "target": id_schema,
            "object": {"anyOf": [id_schema, {"type": "null"}]},
        },
        "required": ["skill", "target", "object"],
        "additionalProperties": False,
    }
    return {
        "type": "object",
        "properties": {
            "reasoning": {"type": "string"},
            "steps": {"type": "array", "items": {"$ref": "#/$defs/Step"}},
            "question": {"anyOf": [{"type": "string"}, {"type": "null"}]},
        },
        "required": ["reasoning", "steps", "question"],
        "additionalProperties": False,
        "$defs": {"Step": step},
    }


def inline_refs(schema: dict[str, Any]) -> dict[str, Any]:
    """The same schema with every local ``#/$defs/...`` reference replaced by its definition.

    llama.cpp's server (llama-cpp-python) cannot resolve ``$defs``; recursive definitions are refused.
    """
    defs = schema.get("$defs", {})

    def resolve(node: Any, seen: tuple[str, ...]) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str):
                if not ref.startswith("#/$defs/"):
                    raise ValueError(f"cannot inline non-local reference {ref!r}")
                name = ref.removeprefix("#/$defs/")
                if name in seen:
                    raise ValueError(f"cannot inline recursive definition {name!r}")
                if name not in defs:
                    raise ValueError(f"reference to undefined definition {name!r}")
                return resolve(copy.deepcopy(defs[name]), (*seen, name))
            return {k: resolve(v, seen) for k, v in node.items() if k != "$defs"}
        if isinstance(node, list):
            return [resolve(v, seen) for v in node]
        return node

    out: dict[str, Any] = resolve(schema, ())
    return out


def decode_plan(data: Any) -> Plan:
    """A Plan from decoded JSON; raises msgspec.ValidationError saying what is wrong."""
    return msgspec.convert(data, Plan, strict=True)
