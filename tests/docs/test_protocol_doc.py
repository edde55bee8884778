"""docs/PROTOCOL.md cannot drift from the structs and key expressions."""

from __future__ import annotations

import re

from shared.topics import MAP_QUERY, TOPICS
from tests.conftest import ROOT
from tests.docs.protocol_tables import DOCUMENTED, fields, parse_tables

DOC = (ROOT / "docs" / "PROTOCOL.md").read_text()


def test_every_message_table_matches_its_struct() -> None:
    tables = parse_tables(DOC)
    for cls in DOCUMENTED:
        assert cls.__name__ in tables, f"docs/PROTOCOL.md has no '#### {cls.__name__}' table"
        assert tables[cls.__name__] == fields(cls), f"the {cls.__name__} table differs from the struct"
    assert set(tables) == {c.__name__ for c in DOCUMENTED}, "the doc documents a struct that does not exist"


def test_key_table_matches_topics() -> None:
    rows = dict(re.findall(r"^\| `(timesight/\{robot\}/[^`]+)` \| ([^|]+?) \|", DOC, re.M))
    for topic in TOPICS:
        assert rows.get(topic.pattern) == topic.type.__name__, f"{topic.pattern} is missing or has the wrong type"
    assert MAP_QUERY.pattern in rows
    documented_topics = {k for k, v in rows.items() if not v.startswith(("queryable", "liveliness"))}
    assert documented_topics == {t.pattern for t in TOPICS}


def test_encoding_example_is_what_the_code_sends() -> None:
    from shared.messages import RGBDFrame

    assert f"`{RGBDFrame.encoding()}`" in DOC


def test_limits_table_is_what_the_code_enforces() -> None:
    from shared import limits
    from shared.topics import DETECTIONS, RGBD, SIM_TRUTH, STATE

    section = DOC.split("## Limits", 1)[1].split("\n## ", 1)[0]
    rows = {m[0]: m[1] for m in re.findall(r"^\| ([^|]+?) \| ([^|]+?) \|", section, re.M)}

    def number(label: str) -> int:
        value = rows[label].split(" (")[0]
        if value.endswith("MiB"):
            return int(value.split()[0]) * limits.MIB
        return int(value.split(" = ")[-1].replace(",", "").split()[0])

    assert number("payload bytes of `sensors/rgbd`") == RGBD.max_bytes
    assert number("payload bytes of `perception/detections`") == DETECTIONS.max_bytes
    replies = number("payload bytes of `sim/truth` and of query replies (`map`, `sim/control`)")
    assert replies == SIM_TRUTH.max_bytes == MAP_QUERY.max_bytes
    assert number("payload bytes of every other key") == STATE.max_bytes
    assert number("entities per Detections") == limits.MAX_ENTITIES
    assert number("relations per Detections") == limits.MAX_RELATIONS
    assert number("mask size (height x width, equal to the camera's)") == limits.MAX_MASK_PIXELS
    assert number("runs per mask (`runs`)") == limits.MAX_MASK_RUNS
    assert number("points per entity") == limits.MAX_POINTS
    assert number("attributes per entity") == limits.MAX_ATTRIBUTES
    assert number("entries of `timings_ms`") == limits.MAX_TIMINGS
