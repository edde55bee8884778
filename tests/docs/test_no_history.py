"""Docs and sources state what the software is now: no tracked file narrates the sessions that built it."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from tests.conftest import ROOT

SUFFIXES = (".md", ".py", ".toml", ".html", ".js")

HISTORY = re.compile(
    r"\bsessions?[ -]\d+|\b(?:previous|last|earlier|next|this|later|that) session\b|\bin round \d+",
    re.IGNORECASE,
)

# "session" as a Zenoh, HTTP or database session: the transport named on the line, or the word used as code.
TRANSPORT_WORDS = re.compile(r"zenoh|router|liveliness|sqlite|database|http|websocket", re.IGNORECASE)
SESSION_IN_CODE = re.compile(r"[._]session\b|\bsession[._(\[]|\bsession\s*=|\bSession\(|[A-Za-z.]Session\b")


def history_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, line) for each line of ``path`` that narrates history rather than describing the code."""
    hits = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if HISTORY.search(line) and not (TRANSPORT_WORDS.search(line) or SESSION_IN_CODE.search(line)):
            hits.append((number, line.strip()))
    return hits


def tracked_files() -> list[Path]:
    """Every git-tracked file with a scanned suffix, less this one (its planted examples are history)."""
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    paths = [ROOT / name for name in listed.decode().split("\0") if name.endswith(SUFFIXES)]
    return [path for path in paths if path.is_file() and path.resolve() != Path(__file__).resolve()]


def test_no_tracked_file_narrates_history() -> None:
    files = tracked_files()
    assert any(path.name == "README.md" for path in files), "git ls-files listed none of the docs"
    found = [f"{path.relative_to(ROOT)}:{n}: {line}" for path in files for n, line in history_lines(path)]
    assert not found, "history belongs in git log, not in the tree:\n" + "\n".join(found)


# The planted lines are written with "SESSION" for the word, so that this file itself narrates nothing (the
# tree-wide scan, and any other scanner of the tree, reads it too).
def planted(text: str) -> str:
    return text.replace("SESSION", "session")


def test_a_planted_history_line_is_caught(tmp_path: Path) -> None:
    doc = tmp_path / "NOTE.md"
    doc.write_text(
        planted(
            "# Latency\n"
            "Inference p50 is 24.8 ms (`bench/model.py`).\n"
            "This figure was measured in SESSION 12 on a slower host.\n"
            "The previous SESSION shipped another model.\n"
            "SESSIONs 5-7 trained at 256x320.\n"
        )
    )
    assert [n for n, _ in history_lines(doc)] == [3, 4, 5]


def test_transport_sessions_are_not_history(tmp_path: Path) -> None:
    source = tmp_path / "bus.py"
    source.write_text(
        planted(
            "# one Zenoh SESSION per process; this SESSION owns every publisher\n"
            "session.put(key, payload)  # next SESSION reuses the key\n"
            "store = Session(engine)  # the last SESSION of the pool\n"
            "self._session = open_bus()  # this SESSION closes last\n"
            "The HTTP client opens a SESSION 2 times at most.\n"
        )
    )
    assert history_lines(source) == []
