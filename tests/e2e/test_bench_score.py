"""``bench/e2e_score.py``: Wilson intervals, paired differences and failure causes from episode records."""

from __future__ import annotations

import sys
from typing import Any

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT))  # bench/ is not a package the tests import otherwise

from bench.e2e_score import cause, explained, paired, summarise, wilson


def rec(state: str, index: int = 0, **extra: Any) -> dict[str, Any]:
    return {"world": "office", "index": index, "seed": 100 + index, "state": state, "seconds": 10.0, "plans": 1,
            "goals": 3, "label": "bottle", "explanations": [], **extra}  # fmt: skip


def test_the_interval_is_wilsons() -> None:
    # the Wilson score interval of 26/30 (z = 1.96): centre (26 + 1.92) / 33.84, half-width 0.120
    lo, hi = wilson(26, 30)
    assert lo == pytest.approx(0.7029, abs=1e-3) and hi == pytest.approx(0.9472, abs=1e-3)
    assert wilson(0, 0) == [0.0, 1.0]
    assert wilson(60, 60)[1] == pytest.approx(1.0) and wilson(60, 60)[0] < 1.0


def test_the_paired_difference_counts_the_episodes_where_one_arm_alone_succeeded() -> None:
    a = [rec("succeeded", i) for i in range(10)]
    b = [rec("succeeded" if i < 6 else "failed", i) for i in range(10)] + [rec("failed", 99)]  # 99: a ran none
    p = paired(a, b)
    assert (p["episodes"], p["both"], p["a_only"], p["b_only"]) == (10, 6, 4, 0), p
    assert p["difference"] == pytest.approx(0.4)
    # 4 of 4 discordant pairs favour a: Wilson [0.51, 1.0] of that share, scaled by the 0.4 discordant
    lo, hi = p["ci95"]
    assert lo == pytest.approx(0.4 * (2 * wilson(4, 4)[0] - 1)) and 0.0 < lo < 0.4, p
    assert hi == pytest.approx(0.4), p
    assert p["p_mcnemar"] == pytest.approx(0.125)  # exact: 2 * 0.5**4
    same = paired(a, a)
    assert same["difference"] == 0.0 and same["ci95"] == [0.0, 0.0] and same["p_mcnemar"] == 1.0


def test_a_failure_is_put_down_to_its_cause() -> None:
    moved = {"from": {"position": [1.0, 1.0, 0.8]}, "moved": {"position": [4.0, 2.0, 0.8]}}
    grasp = lambda xy: [{"id": "b-1", "status": "failed", "reason": "no_object_at_target", "goal_xy": xy}]  # noqa: E731
    assert cause(rec("succeeded")) is None
    assert cause(rec("wrong_object")) == "wrong_object"
    assert cause(rec("timeout")) == "timeout"
    assert cause(rec("needs_clarification")) == "object_not_found"
    assert cause(rec("refused_422")) == "object_not_found"
    assert cause(rec("failed", **moved, acted_on=grasp([1.1, 1.0]))) == "wrong_place"  # where it had been
    assert cause(rec("failed", **moved, acted_on=grasp([6.0, 6.0]))) == "ghost"  # where it never was
    assert cause(rec("failed", **moved, acted_on=grasp([4.0, 2.1]))) == "other"  # at it, and still missed
    assert cause(rec("failed", **moved)) == "other"


def test_an_explanation_is_right_when_it_names_the_object_that_it_moved_and_a_place() -> None:
    names = {"kitchen_table": "table", "kitchen": "kitchen", "office_desk": "desk", "office": "office"}
    moved = {"from": {"furniture": "kitchen_table", "room": "kitchen"},
             "moved": {"furniture": "office_desk", "room": "office"}}  # fmt: skip
    said = lambda text: [{"reason": "target_moved", "text": text}]  # noqa: E731
    right = rec("failed", **moved, explanations=said("The blue bottle was moved from the kitchen table to the desk."))
    vague = rec("failed", **moved, explanations=said("No bottle was within grasp tolerance at (1.00, 2.00)."))
    other = rec("failed", **moved, explanations=said("The robot found no path to its goal in the kitchen."))
    assert explained(right, names) is True
    assert explained(vague, names) is False  # it does not say where
    assert explained(other, names) is False  # it does not say the bottle is not there
    assert explained(rec("succeeded", **moved), names) is None  # nothing failed: nothing to explain
    assert explained(rec("failed"), names) is None  # nothing was injected


def test_an_arm_summary_counts_wrong_objects_and_causes() -> None:
    records = [rec("succeeded", 0), rec("wrong_object", 1), rec("timeout", 2), rec("needs_clarification", 3)]
    s = summarise(records, {})
    assert s["episodes"] == 4 and s["succeeded"] == 1 and s["wrong_object"] == 1
    assert s["ci95"] == wilson(1, 4)
    assert s["failure_causes"]["timeout"] == 1 and s["failure_causes"]["object_not_found"] == 1
    assert sum(s["failure_causes"].values()) == 3
