"""Detections samples just over each limit of shared/limits.py, and maximal ones just within them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np

from shared import limits
from tests.shared.factories import CAMERA, detections_builtins

PIXELS = CAMERA.width * CAMERA.height
Builtins = dict[str, Any]


def _entities(d: Builtins) -> None:
    d["entities"] = [{**d["entities"][0], "index": i} for i in range(limits.MAX_ENTITIES + 1)]
    d["relations"] = []


def _relations(d: Builtins) -> None:
    d["relations"] = d["relations"][:1] * (limits.MAX_RELATIONS + 1)


def runs(*counts: int) -> bytes:
    return np.asarray(counts, dtype="<u4").tobytes()


def _mask_runs(d: Builtins) -> None:
    d["entities"][0]["mask"]["runs"] = runs(*[0] * limits.MAX_MASK_RUNS, PIXELS)


def _mask_pixels(d: Builtins) -> None:
    height, width = limits.MAX_MASK_PIXELS // 1024 + 1, 1024
    d["camera"] = {**d["camera"], "height": height, "width": width}
    for e in d["entities"]:
        e["mask"] = {"height": height, "width": width, "runs": runs(height * width)}


def _points(d: Builtins) -> None:
    d["entities"][0]["points"] = bytes(limits.MAX_POINTS_BYTES + 12)


def _attributes(d: Builtins) -> None:
    d["entities"][0]["attributes"] = {f"a{i}": "x" for i in range(limits.MAX_ATTRIBUTES + 1)}


def _timings(d: Builtins) -> None:
    d["timings_ms"] = {f"stage{i}": 1.0 for i in range(limits.MAX_TIMINGS + 1)}


OVER_LIMIT: dict[str, Callable[[Builtins], None]] = {
    "entities": _entities,
    "relations": _relations,
    "mask_runs": _mask_runs,
    "mask_pixels": _mask_pixels,
    "points": _points,
    "attributes": _attributes,
    "timings": _timings,
}


def over_limit(name: str) -> bytes:
    """A Detections payload over one limit (all else valid), as msgpack."""
    d = detections_builtins()
    OVER_LIMIT[name](d)
    return msgspec.msgpack.encode(d)


def too_large() -> bytes:
    """A valid-looking Detections payload of more than MAX_DETECTIONS_BYTES (a long model name)."""
    d = detections_builtins()
    d["model"] = "x" * limits.MAX_DETECTIONS_BYTES
    return msgspec.msgpack.encode(d)


def many_entities(n: int = 30_000) -> bytes:
    """One Detections of ``n`` entities (35 MB at 30,000)."""
    d = detections_builtins()
    d["entities"] = [{**d["entities"][0], "index": i} for i in range(n)]
    d["relations"] = []
    return msgspec.msgpack.encode(d)


def maximal(seq: int = 0) -> bytes:
    """A valid Detections just within MAX_DETECTIONS_BYTES whose decoded form is as large as the limits allow:
    every count at its limit with the objects that cost the most per byte (entities, attributes, relations),
    the rest of the bytes in the model name."""
    d = detections_builtins(2)
    d["seq"] = seq
    template = d["entities"][1]
    template["attributes"] = {f"attribute{i:02d}": f"value{i:02d}" for i in range(limits.MAX_ATTRIBUTES)}
    d["entities"] = [{**template, "index": i} for i in range(limits.MAX_ENTITIES)]
    d["relations"] = d["relations"][:1] * limits.MAX_RELATIONS
    d["timings_ms"] = {f"stage{i:02d}": 1.0 for i in range(limits.MAX_TIMINGS)}
    d["model"] = ""
    d["model"] = "m" * (limits.MAX_DETECTIONS_BYTES - len(msgspec.msgpack.encode(d)) - 16)
    payload = msgspec.msgpack.encode(d)
    assert limits.MAX_DETECTIONS_BYTES - 64 <= len(payload) <= limits.MAX_DETECTIONS_BYTES
    return payload
