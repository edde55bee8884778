"""Scoring a map against the truth: one-to-one matching, precision, recall, duplicates, IDF1 (pure)."""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import motmetrics as mm  # type: ignore[import-untyped]
import numpy as np
from scipy.optimize import linear_sum_assignment

from shared.vocabulary import FURNITURE_CLASSES

MATCH_M = 0.5  # a map object of the same class whose centroid is this close (3-D) to a true thing can be it
DUPLICATE_M = 0.5  # an unmatched map object this close to a true thing's box, of its class, is a second node for it
MIN_SEEN = 3  # recall counts the things at least this many processed frames showed


@dataclass(frozen=True)
class Thing:
    """A true object or piece of furniture: centre and box corners (map frame, m), frames that showed it."""

    id: str
    label: str
    position: tuple[float, float, float]
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    seen: int = 0


@dataclass(frozen=True)
class Mapped:
    """One object of the map (GET /map), present or held."""

    id: str
    label: str
    position: tuple[float, float, float]


@dataclass(frozen=True)
class Matching:
    """The outcome of :func:`match`: pairs (truth id -> map id, distance), and every map object's role."""

    pairs: dict[str, tuple[str, float]]
    duplicates: dict[str, str]  # map id -> the truth id it duplicates
    off_centre: dict[str, str]  # map id -> the unmatched truth id it stands for, too far from its centre
    spurious: list[str]  # map ids that are no real thing
    missed: list[str]  # truth ids shown at least MIN_SEEN times and not matched


def match(truth: Sequence[Thing], mapped: Sequence[Mapped]) -> Matching:
    """One-to-one matching (same class, centroid within MATCH_M, least total distance: Hungarian).

    An unmatched map object is a duplicate of the nearest true thing of its class whose box lies within
    DUPLICATE_M of it when that thing has another map object (matched or not); otherwise, when it is
    near such a thing, it becomes that thing's one map object (a node placed off its centre), and when
    it is near none it is spurious.
    """
    pairs: dict[str, tuple[str, float]] = {}
    if truth and mapped:
        cost = np.full((len(truth), len(mapped)), 1e6)
        for i, t in enumerate(truth):
            for j, m in enumerate(mapped):
                if t.label == m.label:
                    d = math.dist(t.position, m.position)
                    if d <= MATCH_M:
                        cost[i, j] = d
        rows, cols = linear_sum_assignment(cost)
        for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
            if cost[i, j] <= MATCH_M:
                pairs[truth[i].id] = (mapped[j].id, float(cost[i, j]))
    taken = {m for m, _ in pairs.values()}
    owner: dict[str, list[str]] = {t.id: [pairs[t.id][0]] if t.id in pairs else [] for t in truth}
    spurious = []
    for m in mapped:
        if m.id in taken:
            continue
        near = [(box_distance(t, m.position), t.id) for t in truth if t.label == m.label]
        near = [x for x in near if x[0] <= DUPLICATE_M]
        if not near:
            spurious.append(m.id)
            continue
        owner[min(near)[1]].append(m.id)
    duplicates = {m: t for t, ms in owner.items() for m in ms[1:]}
    off_centre = {ms[0]: t for t, ms in owner.items() if ms and t not in pairs}
    missed = [t.id for t in truth if t.seen >= MIN_SEEN and t.id not in pairs]
    return Matching(pairs, duplicates, off_centre, spurious, missed)


def box_distance(t: Thing, p: Sequence[float]) -> float:
    """Distance (m) from point ``p`` to the thing's axis-aligned box (0 inside)."""
    gap = np.maximum(np.maximum(np.subtract(t.lo, p), np.subtract(p, t.hi)), 0.0)
    return float(np.linalg.norm(gap))


def score(
    truth: Sequence[Thing], mapped: Sequence[Mapped], m: Matching, labels: Iterable[str] | None = None
) -> dict[str, Any]:
    """The figures of one subset of classes (all when ``labels`` is None) under matching ``m``."""
    keep = None if labels is None else set(labels)
    ts = [t for t in truth if keep is None or t.label in keep]
    ms = [x for x in mapped if keep is None or x.label in keep]
    seen = [t for t in ts if t.seen >= MIN_SEEN]
    matched = [t for t in ts if t.id in m.pairs]
    errors = [m.pairs[t.id][1] for t in matched]
    ids = {x.id for x in ms}
    return {
        "true_objects": len(ts),
        "seen_objects": len(seen),
        "map_objects": len(ms),
        "matched": len(matched),
        "precision": _ratio(len(matched), len(ms)),
        "recall": _ratio(sum(t.id in m.pairs for t in seen), len(seen)),
        "duplicates": sum(d in ids for d in m.duplicates),
        "off_centre": sum(o in ids for o in m.off_centre),
        "spurious": sum(s in ids for s in m.spurious),
        "missed": sum(t.id in m.missed for t in ts),
        "position_error_p50_m": round(statistics.median(errors), 4) if errors else None,
    }


def score_map(truth: Sequence[Thing], mapped: Sequence[Mapped]) -> dict[str, Any]:
    """Everything the JSON holds for one map: totals, per class, furniture, small objects, and the roles."""
    m = match(truth, mapped)
    labels = sorted({t.label for t in truth} | {x.label for x in mapped})
    furniture = [lb for lb in labels if lb in FURNITURE_CLASSES]
    return {
        **score(truth, mapped, m),
        "per_class": {lb: score(truth, mapped, m, [lb]) for lb in labels},
        "furniture": score(truth, mapped, m, furniture),
        "small_objects": score(truth, mapped, m, [lb for lb in labels if lb not in FURNITURE_CLASSES]),
        "roles": {
            "matched": {t: mid for t, (mid, _) in m.pairs.items()},
            "duplicates": m.duplicates,
            "off_centre": m.off_centre,
            "spurious": m.spurious,
            "missed": m.missed,
        },
    }


def _ratio(a: int, b: int) -> float | None:
    return round(a / b, 4) if b else None


@dataclass(frozen=True)
class IdFrame:
    """One processed frame for the identity metric: the true things it showed and the map objects in view."""

    truth: list[tuple[str, str, tuple[float, float, float]]]  # id, label, position
    mapped: list[tuple[str, str, tuple[float, float, float]]]


def idf1(frames: Sequence[IdFrame]) -> dict[str, Any]:
    """IDF1, identity switches and the counts behind them over ``frames`` (motmetrics; same class, MATCH_M)."""
    acc = mm.MOTAccumulator(auto_id=True)
    numbers: dict[str, int] = {}

    def num(key: str) -> int:  # motmetrics 1.4 with pandas 2 needs numeric ids
        return numbers.setdefault(key, len(numbers) + 1)

    for f in frames:
        dist = np.full((len(f.truth), len(f.mapped)), np.nan)
        for i, (_, tl, tp) in enumerate(f.truth):
            for j, (_, ml, mp) in enumerate(f.mapped):
                d = math.dist(tp, mp)
                if tl == ml and d <= MATCH_M:
                    dist[i, j] = d
        acc.update([num("t:" + t[0]) for t in f.truth], [num("m:" + x[0]) for x in f.mapped], dist)
    if not frames:
        return {"idf1": None, "id_switches": 0, "idtp": 0, "idfp": 0, "idfn": 0, "frames": 0}
    s = mm.metrics.create().compute(acc, metrics=["idf1", "num_switches", "idtp", "idfp", "idfn"], name="run")
    value = float(s["idf1"].iloc[0])
    return {
        "idf1": round(value, 4) if math.isfinite(value) else None,
        "id_switches": int(s["num_switches"].iloc[0]),
        "idtp": int(s["idtp"].iloc[0]),
        "idfp": int(s["idfp"].iloc[0]),
        "idfn": int(s["idfn"].iloc[0]),
        "frames": len(frames),
    }
