"""The e2e benchmark's scoring: success with 95 % Wilson intervals, paired differences, failure causes, plot."""

from __future__ import annotations

import math
import statistics
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import binomtest

from bench.e2e_episodes import MATCH_M

CAUSES = ("wrong_place", "ghost", "object_not_found", "wrong_object", "timeout", "other")
# words of an explanation that say the object is not where it was: moved, taken, not seen, not found there
MOVED_WORDS = ("moved", "taken", "not been seen", "disappeared", "within grasp", "not found", "did not find")


def wilson(k: int, n: int) -> list[float]:
    """The 95 % Wilson score interval of ``k`` successes in ``n`` (scipy's binomtest)."""
    if n == 0:
        return [0.0, 1.0]
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return [float(ci.low), float(ci.high)]


def paired(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> dict[str, Any]:
    """Success of arm ``a`` minus arm ``b`` on the episodes both ran (same world, index and seed).

    The 95 % interval is conditional on the discordant episodes (one arm succeeded, the other not): the
    Wilson interval of ``a``'s share of them, mapped onto the difference, d = (a_only - b_only) / n;
    ``p_mcnemar`` is the exact McNemar test (binomtest of a_only against the discordant count)."""
    won = lambda rs: {(r["world"], r["index"], r["seed"]): r["state"] == "succeeded" for r in rs}  # noqa: E731
    sa, sb = won(a), won(b)
    keys = sorted(set(sa) & set(sb))
    n = len(keys)
    a_only = sum(sa[k] and not sb[k] for k in keys)
    b_only = sum(sb[k] and not sa[k] for k in keys)
    both = sum(sa[k] and sb[k] for k in keys)
    disc = a_only + b_only
    lo, hi = wilson(a_only, disc) if disc else [0.5, 0.5]
    return {
        "episodes": n,
        "both": both,
        "a_only": a_only,
        "b_only": b_only,
        "difference": (a_only - b_only) / n if n else 0.0,
        "ci95": [disc / n * (2 * lo - 1), disc / n * (2 * hi - 1)] if n else [0.0, 0.0],
        "p_mcnemar": float(binomtest(a_only, disc).pvalue) if disc else 1.0,
    }


def paired_all(records: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """``paired`` for every two arms, keyed "a-b" (a the earlier arm)."""
    return {f"{a}-{b}": paired(records[a], records[b]) for a, b in combinations(records, 2)}


def cause(r: dict[str, Any]) -> str | None:
    """Why an episode failed (None: it succeeded): wrong_object (another object handed over), timeout,
    object_not_found (the robot searched and asked, or refused: nothing in its map fits), wrong_place (its
    last failed grasp reached for where the target had been before it was moved: a stale map), ghost (that
    grasp was where the target never was: the map held an object that is not there), other."""
    state = r["state"]
    if state == "succeeded":
        return None
    if state in ("wrong_object", "timeout"):
        return str(state)
    if state.startswith("refused") or state == "needs_clarification":
        return "object_not_found"
    if any(e.get("reason") == "not_found" for e in r.get("explanations", [])):
        return "object_not_found"
    grasps = [a for a in r.get("acted_on", []) if a["status"] == "failed" and a.get("goal_xy")]
    if grasps and grasps[-1]["goal_xy"][0] is not None:
        xy = grasps[-1]["goal_xy"]
        before = r.get("from", {}).get("position")
        after = (r.get("moved") or {}).get("position")
        if before is not None and math.dist(xy, before[:2]) <= MATCH_M:
            return "wrong_place"
        if after is None or math.dist(xy, after[:2]) > MATCH_M:
            return "ghost"
    return "other"


def explained(r: dict[str, Any], names: dict[str, str]) -> bool | None:
    """Whether the episode's first explanation names the disturbance it was given: the target's class, that
    it is not where it was (moved, taken, not seen, not within grasp), and a place it was or went to (a
    furniture label or room name of ``names``: id -> words). None when nothing was injected or nothing
    failed (there was nothing to explain)."""
    if r.get("moved") is None or not r.get("explanations"):
        return None
    text = (r["explanations"][0].get("text") or "").lower()
    places = [r.get("from", {}).get(k) for k in ("furniture", "room")] + [
        r["moved"].get(k) for k in ("furniture", "room")
    ]
    words = {names.get(p, p).replace("_", " ").lower() for p in places if p}
    return r["label"] in text and any(w in text for w in MOVED_WORDS) and any(w in text for w in words)


def summarise(records: list[dict[str, Any]], names: dict[str, str]) -> dict[str, Any]:
    """One arm's figures over its episodes."""
    n = len(records)
    won = [r for r in records if r["state"] == "succeeded"]
    times = [r["seconds"] for r in won]
    states: dict[str, int] = {}
    for r in records:
        states[r["state"]] = states.get(r["state"], 0) + 1
    causes = dict.fromkeys(CAUSES, 0)
    for r in records:
        c = cause(r)
        if c is not None:
            causes[c] += 1
    scored = [v for v in (explained(r, names) for r in records) if v is not None]
    return {
        "episodes": n,
        "succeeded": len(won),
        "success_rate": len(won) / n if n else 0.0,
        "ci95": wilson(len(won), n),
        "wrong_object": sum(r["state"] == "wrong_object" for r in records),
        "failure_causes": causes,
        "explained": {"scored": len(scored), "correct": sum(scored)},
        "mapped_rate": sum(bool(r.get("mapped")) for r in records) / n if n else 0.0,
        "time_to_success_s": {
            "mean": statistics.fmean(times) if times else None,
            "median": statistics.median(times) if times else None,
            "max": max(times) if times else None,
        },
        "seconds_per_episode": statistics.fmean(r["seconds"] for r in records) if records else None,
        "plans_mean": statistics.fmean(r["plans"] for r in records) if records else None,
        "goals_mean": statistics.fmean(r["goals"] for r in records) if records else None,
        "states": states,
        "failure_reasons": failure_reasons(records),
        "failed_with_new_object_at_target": seen_as(records),
        "per_world": {
            w: sum(r["state"] == "succeeded" for r in records if r["world"] == w)
            / max(1, sum(r["world"] == w for r in records))
            for w in sorted({r["world"] for r in records})
        },
    }


def explainer_cause_accuracy(arms: dict[str, dict[str, Any]]) -> float | None:
    """Correct first explanations over scored episodes, all arms together (None: none scored)."""
    scored = sum(a["explained"]["scored"] for a in arms.values())
    return sum(a["explained"]["correct"] for a in arms.values()) / scored if scored else None


def seen_as(records: list[dict[str, Any]]) -> dict[str, int]:
    """Failed episodes with a target that was moved, by what the map first saw during the episode where the
    target was put (``seen_there``): the target's label (in another colour), only other labels, or nothing;
    and ``named_by_planner``: those whose failure explanation named one of the new objects there (the planner's
    "under another name" sightings, services/planner/executor.py)."""
    out = {"same_label": 0, "other_label": 0, "nothing_new": 0, "named_by_planner": 0}
    for r in records:
        if "seen_there" not in r:
            continue
        new = [o for o in r["seen_there"] if o["new"]]
        named = set(r["explanations"][-1].get("objects", [])) if r["explanations"] else set()
        out["named_by_planner"] += any(o["id"] in named for o in new)
        label = r["label"]
        if any(o["label"] == label for o in new):
            out["same_label"] += 1
        elif new:
            out["other_label"] += 1
        else:
            out["nothing_new"] += 1
    return out


def failure_reasons(records: list[dict[str, Any]]) -> dict[str, int]:
    """Failed episodes by why: the task's error with names cut off, else its last explanation's reason."""
    out: dict[str, int] = {}
    for r in records:
        if r["state"] == "succeeded":
            continue
        error = r.get("error") or ""
        if error.startswith("no object matching"):
            why = "not in the map: " + ("refused" if r["state"].startswith("refused") else "after a replan")
        elif "approach pose" in error or "free pose" in error:
            why = "no approach pose"
        elif error.startswith("gave up after"):
            why = "gave up: " + (r["explanations"][-1]["reason"] if r["explanations"] else "?")
        else:
            why = r["state"] + (": " + r["explanations"][-1]["reason"] if r["explanations"] else "")
        out[why] = out.get(why, 0) + 1
    return out


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = list(result["arms"])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.2))
    # outcome shares stacked per arm, success at the bottom: the bar's lowest segment is the success rate
    outcomes = ["succeeded", "failed", "refused_422", "timeout", "wrong_object", "needs_clarification"]
    seen = {st for a in arms for st in result["arms"][a]["states"]}
    outcomes = [o for o in outcomes if o in seen or o == "succeeded"] + sorted(seen - set(outcomes) - {"succeeded"})
    colours = {"succeeded": "C2", "failed": "C3", "refused_422": "C7", "timeout": "C1", "wrong_object": "C4",
               "needs_clarification": "C9"}  # fmt: skip
    bottom = np.zeros(len(arms))
    for o in outcomes:
        share = np.array([result["arms"][a]["states"].get(o, 0) / max(1, result["arms"][a]["episodes"]) for a in arms])
        alpha = 1.0 if o == "succeeded" else 0.35
        ax.bar(
            range(len(arms)), share, bottom=bottom, color=colours.get(o, "C5"), alpha=alpha, label=o.replace("_", " ")
        )
        bottom += share
    for i, a in enumerate(arms):
        x = result["arms"][a]
        ax.text(i, x["success_rate"] / 2 if x["success_rate"] > 0.08 else 0.02, f"{x['success_rate']:.0%}\n"
                f"{x['succeeded']}/{x['episodes']}", ha="center", va="center" if x["success_rate"] > 0.08 else "bottom",
                fontsize=9)  # fmt: skip
    rate = np.array([result["arms"][a]["success_rate"] for a in arms])
    ci = np.array([result["arms"][a]["ci95"] for a in arms])
    ax.errorbar(range(len(arms)), rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], fmt="none", ecolor="black",
                capsize=4, linewidth=1, label="95 % Wilson interval")  # fmt: skip
    ax.axhline(0.9, color="black", linestyle="--", linewidth=1, label="target 90 %")
    ax.set_xticks(range(len(arms)), [a.replace("_", "\n") for a in arms])
    ax.set_ylim(0, 1.0)
    ax.set_ylabel("share of episodes (green: task success rate)")
    regime = ", disturbed" if result["settings"].get("disturbed") else ""
    ax.set_title(f"{result['episodes']} episodes per arm (targets from the ground truth{regime})", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    data = [[r["seconds"] for r in result["arms"][a]["records"] if r["state"] == "succeeded"] for a in arms]
    bx.boxplot([d if d else [math.nan] for d in data], showfliers=False)
    for i, d in enumerate(data, 1):
        jitter = np.random.default_rng(i).uniform(-0.12, 0.12, len(d))
        bx.scatter(np.full(len(d), i) + jitter, d, s=14, alpha=0.7, color="C2")
        if not d:
            bx.text(i, 0.5, "no success", ha="center", fontsize=8, transform=bx.get_xaxis_transform())
    bx.set_ylim(bottom=0, top=max([v for d in data for v in d], default=10.0) * 1.15)
    bx.set_xticks(range(1, len(arms) + 1), [a.replace("_", "\n") for a in arms])
    bx.set_ylabel("wall seconds to success")
    bx.set_title(f"time to success (sim at {result['settings']['time_scale']:g}x real time)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
