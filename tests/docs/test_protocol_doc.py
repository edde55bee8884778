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
