"""bench/mapquality.py's scoring on hand-made maps: one-to-one matching, duplicates, misses, precision, recall, IDF1."""

from __future__ import annotations

import pytest

from bench.mapquality_score import MIN_SEEN, IdFrame, Mapped, Thing, idf1, match, score_map


def thing(id: str, label: str, x: float, y: float, half: float = 0.05, seen: int = MIN_SEEN) -> Thing:
    return Thing(id, label, (x, y, 0.8), (x - half, y - half, 0.75), (x + half, y + half, 0.85), seen)


def node(id: str, label: str, x: float, y: float) -> Mapped:
    return Mapped(id, label, (x, y, 0.8))


def test_a_second_node_of_a_thing_is_a_duplicate_and_an_unmapped_thing_a_miss() -> None:
    truth = [thing("cup_a", "cup", 0.0, 0.0), thing("cup_b", "cup", 3.0, 0.0), thing("shelf", "shelf", 5, 0, half=0.5)]
    mapped = [node("cup-1", "cup", 0.05, 0.0), node("cup-2", "cup", 0.3, 0.1), node("shelf-1", "shelf", 5.1, 0.0)]
    s = score_map(truth, mapped)
    assert s["roles"]["matched"] == {"cup_a": "cup-1", "shelf": "shelf-1"}
    assert s["roles"]["duplicates"] == {"cup-2": "cup_a"}
    assert s["roles"]["missed"] == ["cup_b"]
    assert s["roles"]["off_centre"] == {} and s["off_centre"] == 0
    assert (s["true_objects"], s["map_objects"], s["matched"], s["duplicates"], s["missed"]) == (3, 3, 2, 1, 1)
    assert s["precision"] == pytest.approx(2 / 3, abs=1e-4)
    assert s["recall"] == pytest.approx(2 / 3, abs=1e-4)
    assert s["per_class"]["cup"]["duplicates"] == 1 and s["per_class"]["shelf"]["duplicates"] == 0
    assert (s["furniture"]["matched"], s["small_objects"]["matched"]) == (1, 1)
    assert s["position_error_p50_m"] == pytest.approx(0.075, abs=1e-3)  # median of 0.05 and 0.1


def test_matching_is_one_to_one_with_the_least_total_distance() -> None:
    # greedy nearest-first would give a -> 1 (0.1) and leave b without a partner within 0.5 m
    truth = [thing("a", "cup", 0.0, 0.0), thing("b", "cup", 0.45, 0.0)]
    mapped = [node("1", "cup", 0.1, 0.0), node("2", "cup", -0.3, 0.0)]
    m = match(truth, mapped)
    assert m.pairs["a"][0] == "2" and m.pairs["b"][0] == "1"
    assert not m.duplicates and not m.spurious and not m.missed


def test_another_class_or_a_far_node_is_no_match() -> None:
    truth = [thing("a", "cup", 0.0, 0.0), thing("b", "mug", 2.0, 0.0)]
    mapped = [node("m-1", "mug", 0.0, 0.0), node("b-1", "mug", 2.52, 0.0)]
    s = score_map(truth, mapped)
    assert s["matched"] == 0 and s["precision"] == 0.0
    assert s["roles"]["spurious"] == ["m-1"]  # no mug near it
    assert s["roles"]["duplicates"] == {}
    assert s["roles"]["off_centre"] == {"b-1": "b"}  # b's one node, placed too far off to match it
    assert s["roles"]["missed"] == ["a", "b"]


def test_recall_counts_only_things_seen_often_enough() -> None:
    truth = [thing("a", "cup", 0.0, 0.0), thing("b", "cup", 3.0, 0.0, seen=MIN_SEEN - 1)]
    s = score_map(truth, [node("cup-1", "cup", 0.0, 0.0)])
    assert (s["seen_objects"], s["recall"], s["missed"]) == (1, 1.0, 0)


def test_an_empty_map_has_no_precision_and_zero_recall() -> None:
    s = score_map([thing("a", "cup", 0.0, 0.0)], [])
    assert s["precision"] is None and s["recall"] == 0.0 and s["position_error_p50_m"] is None


def test_idf1_is_one_for_a_steady_identity_and_drops_when_the_map_swaps_ids() -> None:
    cup = ("cup_a", "cup", (0.0, 0.0, 0.8))
    steady = [IdFrame([cup], [("cup-1", "cup", (0.02, 0.0, 0.8))]) for _ in range(6)]
    assert idf1(steady)["idf1"] == 1.0
    swapped = steady[:3] + [IdFrame([cup], [("cup-2", "cup", (0.02, 0.0, 0.8))]) for _ in range(3)]
    result = idf1(swapped)
    assert result["idf1"] == pytest.approx(0.5)
    assert result["id_switches"] == 1
    far = [IdFrame([cup], [("cup-1", "cup", (0.9, 0.0, 0.8))]) for _ in range(2)]
    assert idf1(far)["idf1"] == 0.0
