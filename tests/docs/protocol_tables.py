"""Renders the field tables of docs/PROTOCOL.md from the structs (the doc test compares them)."""

from __future__ import annotations

import types
import typing
from typing import Any, Literal

import msgspec

from shared import messages as m

DOCUMENTED: tuple[type[msgspec.Struct], ...] = (
    m.CameraInfo,
    m.RGBDFrame,
    m.RobotState,
    m.RLEMask,
    m.Entity,
    m.Relation,
    m.DepthCoarse,
    m.Detections,
    m.Room,
    m.MapObject,
    m.MapRelation,
    m.MapSnapshot,
    m.MapEvent,
    m.Target,
    m.ActionGoal,
    m.ActionFeedback,
    m.ActionResult,
    m.ActionCancel,
    m.TruthObject,
    m.GroundTruth,
)


def describe(tp: Any) -> str:
    """A short, stable spelling of a field type: list[float][3], "a" | "b", bytes, X | null."""
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        base, *meta = typing.get_args(tp)
        text = describe(base)
        for item in meta:
            if isinstance(item, msgspec.Meta) and item.min_length is not None and item.min_length == item.max_length:
                text += f"[{item.min_length}]"
        return text
    if origin is Literal:
        return " | ".join(f'"{a}"' for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " | ".join("null" if a is type(None) else describe(a) for a in typing.get_args(tp))
    if origin is list:
        return f"list[{describe(typing.get_args(tp)[0])}]"
    if origin is dict:
        k, v = typing.get_args(tp)
        return f"map[{describe(k)}, {describe(v)}]"
    if tp is memoryview:
        return "bytes"
    return str(getattr(tp, "__name__", tp))


def fields(cls: type[msgspec.Struct]) -> list[tuple[str, str]]:
    hints = typing.get_type_hints(cls, include_extras=True)
    return [(f.name, describe(hints[f.name])) for f in msgspec.structs.fields(cls)]


def table(cls: type[msgspec.Struct]) -> str:
    rows = ["| field | type | meaning |", "| --- | --- | --- |"]
    rows += [f"| `{name}` | `{tp.replace('|', chr(92) + '|')}` | |" for name, tp in fields(cls)]
    return "\n".join(rows)


def parse_tables(markdown: str) -> dict[str, list[tuple[str, str]]]:
    """``#### Name`` sections of a document -> the (field, type) rows of the table under each."""
    out: dict[str, list[tuple[str, str]]] = {}
    current: str | None = None
    for line in markdown.splitlines():
        if line.startswith("#"):
            current = line[5:].split()[0].strip("`") if line.startswith("#### ") else None
            if current:
                out[current] = []
            continue
        elif current and line.startswith("| `"):
            cells = [c.strip() for c in line.replace("\\|", "\0").split("|")[1:-1]]
            name, tp = (c.strip("`").replace("\0", "|") for c in cells[:2])
            out[current].append((name, tp))
    return out


if __name__ == "__main__":
    for cls in DOCUMENTED:
        print(f"#### {cls.__name__}\n\n{table(cls)}\n")
