"""``bench/e2e.py --targets-from``: an earlier result's episodes are read back in order, and a bad file is refused."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from tests.conftest import ROOT


def load_bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_e2e", ROOT / "bench" / "e2e.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


e2e = load_bench()


def result(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The part of an e2e result that a replay reads: the first arm's records (every arm ran the same)."""
    return {"arms": {"robust_replan": {"records": records}, "paper_replan": {"records": []}}}


def record(world: str, index: int, target: str, seed: int) -> dict[str, Any]:
    return {"arm": "robust_replan", "world": world, "index": index, "target": target, "seed": seed}


def test_episodes_come_back_per_world_in_episode_order_with_their_seeds(tmp_path: Path) -> None:
    path = tmp_path / "e2e.json"
    records = [record("office", 1, "white_box", 1101), record("apartment", 0, "red_cup", 1000),
               record("office", 0, "blue_bottle", 1100)]  # fmt: skip
    path.write_text(json.dumps(result(records)))
    assert e2e.replayed_episodes(path, ["office", "apartment"]) == {
        "office": [("blue_bottle", 1100), ("white_box", 1101)],
        "apartment": [("red_cup", 1000)],
    }


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        ("{not json", "not JSON"),
        (json.dumps({"episodes": 3}), "not an e2e result (no 'arms')"),
        (json.dumps({"arms": {}}), "it has no arms"),
        (json.dumps(result([record("office", 0, "blue_bottle", 1100)])), "it has no episodes in hospital"),
        (json.dumps(result([record("office", 0, "blue_unicorn", 1100)])), "office has no object ['blue_unicorn']"),
    ],
)
def test_a_file_that_cannot_be_replayed_is_refused_with_the_reason(tmp_path: Path, content: str, reason: str) -> None:
    path = tmp_path / "e2e.json"
    path.write_text(content)
    worlds = ["office", "hospital"] if "hospital" in reason else ["office"]
    with pytest.raises(SystemExit, match=f"--targets-from {path}: .*") as failure:
        e2e.replayed_episodes(path, worlds)
    assert reason in str(failure.value)


def test_a_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="No such file"):
        e2e.replayed_episodes(tmp_path / "absent.json", ["office"])
