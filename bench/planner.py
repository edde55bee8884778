"""Planner benchmark: valid, correctly grounded plans and planning latency on the shipped worlds.

Maps are built from the world files (``shared.world``) as a perfect map store would hold them.
Instructions come from templates over every graspable object, each object named by the
shortest phrase that picks it out in the world (label, colour, room, support) — computed from
the world file, not by the planner. A plan counts when the validator passes it and its targets
are the intended ids. The baseline in the same run is label-only grounding (the same templates
with the phrase reduced to "a <label>": the nearest object of the class), which shows what the
qualifiers are worth. Ambiguous probes ("the bottle" among several) must ask a question and
probes naming an absent colour must ask about it ("There is no green bottle; ...") and not act.

The generated instruction set (tests/planner/instructions.py, heldout.py: template families over
the worlds' facts, with fillers, typos and several clause orders) is reported per kind for its
tuning families, the held-out families whose misses were read (``exposed_families``) and the
held-out families never looked at (``heldout_families``): valid and correct rate, and silent
substitutions (a plan that picks an object the instruction did not name).

    .venv/bin/python bench/planner.py                       # rules backend
    .venv/bin/python bench/planner.py --llm-url http://127.0.0.1:8080/v1 --llm-model gemma --limit 20
    .venv/bin/python bench/planner.py --execute 6           # + deliveries in the simulator, controller on/off

Writes bench/results/planner.json (valid_grounded_rate, ..., tuning/exposed/heldout_families, execution)
and bench/results/planner.png.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the instruction generator lives beside the planner's tests

from services.planner.llm import ChatClient, OpenAIBackend  # noqa: E402
from services.planner.mapview import MapView  # noqa: E402
from services.planner.planning import Backend, PlanOutcome, TaskPlanner  # noqa: E402
from services.planner.request import PlanRequest  # noqa: E402
from services.planner.rules import RulesBackend  # noqa: E402
from services.planner.worldmap import map_from_world, user_xy  # noqa: E402
from shared.vocabulary import COLOURS, OBJECT_CLASSES  # noqa: E402
from shared.world import ObjectSpec, World, load_world  # noqa: E402
from tests.planner import instructions as grammar  # noqa: E402
from tests.planner.heldout import EXPOSED, HELD_OUT  # noqa: E402

RESULTS = Path(__file__).parent / "results"
WORLDS = ("apartment", "office", "hospital")
STAMP_NS = 1_765_000_000_000_000_000


@dataclass(frozen=True)
class Case:
    world: str
    instruction: str
    baseline: str  # the same command with label-only grounding
    expect: tuple[tuple[str, str], ...]  # (skill, target) pairs the plan must contain, in order; "@room" = any in room
    kind: str  # act | clarify | refuse


def _supports(world: World) -> dict[str, tuple[str, str | None]]:
    return {f.id: (f.label, world.room_of(f.position)) for f in world.furniture}


def object_phrase(world: World, obj: ObjectSpec) -> str | None:
    """The shortest phrase naming ``obj`` alone, from the world's own facts."""
    sup = _supports(world)
    room_names = {r.id: r.name for r in world.room_specs}

    def facts(o: ObjectSpec) -> dict[str, Any]:
        return {
            "label": o.label,
            "colour": o.colour,
            "room": world.room_of(world.object_base(o)[:2]),
            "support": sup[o.on][0] if o.on else None,
        }

    mine = facts(obj)
    others = [facts(o) for o in world.objects if o.id != obj.id and o.label == obj.label]
    for keys in (("label",), ("label", "colour"), ("label", "room"), ("label", "support"), ("label", "colour", "room")):
        if all(any(f[k] != mine[k] for k in keys) for f in others):
            words = ["the"]
            if "colour" in keys:
                words.append(mine["colour"])
            words.append(obj.label)
            if "room" in keys and mine["room"]:
                words.append(f"in the {room_names[mine['room']]}")
            if "support" in keys and mine["support"]:
                words.append(f"on the {mine['support']}")
            return " ".join(words)
    return None


def furniture_phrase(world: World, fid: str) -> str | None:
    sup = _supports(world)
    label, room = sup[fid]
    room_names = {r.id: r.name for r in world.room_specs}
    same = [k for k, (lab, _) in sup.items() if lab == label]
    if len(same) == 1:
        return f"the {label}"
    if room and [k for k in same if sup[k][1] == room] == [fid]:
        return f"the {label} in the {room_names[room]}"
    return None


def cases(name: str) -> Iterator[Case]:
    world = load_world(name)
    rooms = {r.id: r.name for r in world.room_specs}
    furniture = [f.id for f in world.furniture if f.label in ("table", "counter", "desk", "shelf", "cabinet")]
    for i, obj in enumerate(world.objects):
        np_ = object_phrase(world, obj)
        if np_ is None or obj.label not in OBJECT_CLASSES:
            continue
        base = f"a {obj.label}"
        deliver = (("PICK", obj.id), ("HANDOVER", "user"))
        templates = [
            ("bring me {np}", deliver),
            ("could you fetch {np}, please", deliver),
            ("hand me {np}", deliver),
            ("grab {np} and bring it to me", deliver),
            ("I need {np}", deliver),
            ("get {np} for me", deliver),
            ("can I have {np}?", deliver),
            ("pick up {np}", (("PICK", obj.id),)),
            ("look at {np}", (("LOOK_AT", obj.id),)),
        ]
        for tpl, expect in templates:
            yield Case(name, tpl.format(np=np_), tpl.format(np=base), expect, "act")
        dest = [f for f in furniture if f != obj.on and furniture_phrase(world, f)]
        if dest:
            fid = dest[i % len(dest)]
            fnp = furniture_phrase(world, fid)
            yield Case(name, f"put {np_} on {fnp}", f"put {base} on {fnp}", (("PICK", obj.id), ("PLACE", fid)), "act")
        here = world.room_of(world.object_base(obj)[:2])
        furnished = {world.room_of(world.furniture_by_id()[f].position) for f in furniture}
        other_rooms = [r for r in rooms if r != here and r in furnished]  # a room without surfaces is refused
        if other_rooms:
            room = other_rooms[i % len(other_rooms)]
            yield Case(
                name,
                f"take {np_} to the {rooms[room]}",
                f"take {base} to the {rooms[room]}",
                (("PICK", obj.id), ("PLACE", f"@{room}")),
                "act",
            )
    for room_id, room_name in rooms.items():
        yield Case(name, f"go to the {room_name}", f"go to the {room_name}", (("GOTO", room_id),), "act")
    labels = sorted({o.label for o in world.objects})
    for label in labels:
        same = [o for o in world.objects if o.label == label]
        if len(same) > 1:
            yield Case(name, f"bring me the {label}", "", (), "clarify")
        absent = next(c for c in COLOURS if c not in {o.colour for o in same})
        yield Case(name, f"bring me the {absent} {label}", "", (), "refuse")


def grounded(outcome: PlanOutcome, case: Case, view: MapView) -> bool:
    if case.kind == "clarify":
        return outcome.status == "clarify" and bool(outcome.question)
    if case.kind == "refuse":  # an absent colour: asked about, naming it, never acted on
        phrase = case.instruction.removeprefix("bring me the ")
        return outcome.status == "clarify" and f"There is no {phrase}" in (outcome.question or "")
    if outcome.status != "ok" or outcome.plan is None:
        return False
    steps = [(s.skill, s.target) for s in outcome.plan.steps]
    i = 0
    for skill, target in steps:
        if i == len(case.expect):
            break
        want_skill, want = case.expect[i]
        if skill != want_skill:
            continue
        if want.startswith("@"):
            obj = view.objects.get(target)
            ok = obj is not None and view.room_of(obj) == want[1:]
        else:
            ok = target == want
        if ok:
            i += 1
    return i == len(case.expect)


def judge(outcome: PlanOutcome, case: grammar.Case, view: MapView) -> tuple[bool, bool, bool]:
    """(valid, correct, silent substitution) of one generated case. Valid: the answer has the expected form
    (a plan, a question, a refusal); correct: and it is the expected one (targets, or the words the question
    or reason must hold); a silent substitution is a plan that picks an object the instruction did not name."""
    expect = case.expect
    picks = [s.target for s in outcome.plan.steps if s.skill == "PICK"] if outcome.plan is not None else []
    substituted = outcome.status == "ok" and (
        any(p not in expect.allowed for p in picks) if expect.status == "ok" else bool(picks) and case.kind == "absent"
    )
    if outcome.status != expect.status:
        return False, False, substituted
    if expect.status != "ok":
        said = outcome.question if expect.status == "clarify" else outcome.error
        options_apart = expect.status != "clarify" or _options_apart(outcome.question or "")
        return True, all(w in (said or "") for w in expect.says) and options_apart, substituted
    assert outcome.plan is not None
    return True, _subsequence(expect.steps, [(s.skill, s.target) for s in outcome.plan.steps], view), substituted


def _options_apart(question: str) -> bool:
    """No option of a "Which ...: a, b or c?" question is said twice."""
    if ":" not in question:
        return True
    listed = question.split(":", 1)[1].rstrip("?").replace(" or ", ", ").split(", ")
    return len(listed) == len(set(listed))


def _subsequence(expect: tuple[tuple[str, str], ...], steps: list[tuple[str, str]], view: MapView) -> bool:
    """Whether the expected (skill, target) pairs occur in order ("@room": an object in the room)."""
    i = 0
    for skill, target in steps:
        if i == len(expect):
            break
        want_skill, want = expect[i]
        if skill != want_skill:
            continue
        if want.startswith("@"):
            obj = view.objects.get(target)
            ok = obj is not None and view.room_of(obj) == want[1:]
        else:
            ok = target == want
        i += ok
    return i == len(expect)


def run_families(backend: Backend, families: tuple[grammar.Family, ...], label: str) -> dict[str, Any]:
    """valid and correct rates per kind over the generated instructions of ``families`` in every world."""
    planner = TaskPlanner(backend)
    tally: dict[str, list[int]] = {}
    latencies: list[float] = []
    substitutions: list[dict[str, str]] = []
    failures: list[dict[str, str]] = []
    for name in WORLDS:
        world = load_world(name)
        view = MapView(map_from_world(world, STAMP_NS), user_xy(world))
        robot = (world.robot.pose[0], world.robot.pose[1])
        batch = list(grammar.cases(name, families))
        t_world = time.perf_counter()
        for case in batch:
            t0 = time.perf_counter()
            outcome = planner.plan(PlanRequest(case.instruction, view, robot_xy=robot))
            latencies.append(time.perf_counter() - t0)
            valid, correct, substituted = judge(outcome, case, view)
            counts = tally.setdefault(case.kind, [0, 0, 0])
            counts[0] += 1
            counts[1] += valid
            counts[2] += correct
            plan = ", ".join(f"{s.skill} {s.target}" for s in outcome.plan.steps) if outcome.plan else ""
            said = outcome.error or outcome.question or ""
            record = {"world": name, "family": case.family, "kind": case.kind, "instruction": case.instruction,
                      "status": outcome.status, "said": said, "plan": plan}  # fmt: skip
            if substituted:
                substitutions.append(record)
            if not correct:
                failures.append(record)
        print(f"  {label} {name}: {len(batch)} instructions in {time.perf_counter() - t_world:.1f} s", flush=True)
    ms = sorted(x * 1e3 for x in latencies)
    by_family: dict[str, list[int]] = {}
    for f in failures:
        by_family.setdefault(f["family"], [0])[0] += 1
    return {
        "families": [f[0] for f in families],
        "instructions": len(latencies),
        "valid_rate": {k: v[1] / v[0] for k, v in sorted(tally.items())},
        "correct_rate": {k: v[2] / v[0] for k, v in sorted(tally.items())},
        "count": {k: v[0] for k, v in sorted(tally.items())},
        "silent_substitutions": len(substitutions),
        "latency_ms_p50": statistics.median(ms),
        "latency_ms_p95": ms[int(0.95 * (len(ms) - 1))],
        "latency_ms_max": ms[-1],
        "misses_per_family": {k: v[0] for k, v in sorted(by_family.items(), key=lambda kv: -kv[1][0])},
        "substitution_examples": substitutions[:20],
        "failures": failures[:: max(1, len(failures) // 60)][:60],
    }


def run(backend: Backend, limit: int | None) -> dict[str, Any]:
    planner = TaskPlanner(backend)
    per_world: dict[str, dict[str, Any]] = {}
    latencies: list[float] = []
    base_latencies: list[float] = []
    attempts: list[int] = []
    totals = {"act": [0, 0], "clarify": [0, 0], "refuse": [0, 0], "baseline": [0, 0]}
    failures: list[dict[str, str]] = []
    for name in WORLDS:
        world = load_world(name)
        view = MapView(map_from_world(world, STAMP_NS), user_xy(world))
        robot = (world.robot.pose[0], world.robot.pose[1])
        counts = {"act": [0, 0], "clarify": [0, 0], "refuse": [0, 0], "baseline": [0, 0]}
        for case in list(cases(name))[:limit]:
            t0 = time.perf_counter()
            outcome = planner.plan(PlanRequest(case.instruction, view, robot_xy=robot))
            latencies.append(time.perf_counter() - t0)
            attempts.append(outcome.attempts)
            ok = grounded(outcome, case, view)
            counts[case.kind][0] += ok
            counts[case.kind][1] += 1
            if not ok:
                failures.append({"world": name, "instruction": case.instruction, "status": outcome.status,
                                 "error": outcome.error or outcome.question or ""})  # fmt: skip
            if case.kind == "act":
                t0 = time.perf_counter()
                base = planner.plan(PlanRequest(case.baseline, view, robot_xy=robot))
                base_latencies.append(time.perf_counter() - t0)
                counts["baseline"][0] += grounded(base, case, view)
                counts["baseline"][1] += 1
        per_world[name] = {k: (v[0] / v[1] if v[1] else None) for k, v in counts.items()} | {
            "instructions": counts["act"][1]
        }
        for k in totals:
            totals[k][0] += counts[k][0]
            totals[k][1] += counts[k][1]

    def rate(k: str) -> float:
        return totals[k][0] / totals[k][1] if totals[k][1] else 0.0

    ms = sorted(x * 1e3 for x in latencies)
    return {
        "backend": backend.name,
        "valid_grounded_rate": rate("act"),
        "baseline_label_only_rate": rate("baseline"),
        "clarification_rate": rate("clarify"),
        "absent_colour_question_rate": rate("refuse"),
        "instructions": totals["act"][1],
        "probes": totals["clarify"][1] + totals["refuse"][1],
        "latency_ms_p50": statistics.median(ms),
        "latency_ms_p95": ms[int(0.95 * (len(ms) - 1))],
        "latency_ms_max": ms[-1],
        "attempts_mean": statistics.fmean(attempts),
        "response_format": backend.client.mode if isinstance(backend, OpenAIBackend) else None,
        "baseline_latency_ms_p50": statistics.median(x * 1e3 for x in base_latencies) if base_latencies else None,
        "per_world": per_world,
        "failures": failures[:50],
    }


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    worlds = list(result["per_world"])
    execution = result.get("execution")
    sets = [k for k in ("tuning_families", "exposed_families", "heldout_families") if k in result]
    panels = 1 + bool(execution) + bool(sets)
    fig, axes = plt.subplots(1, panels, figsize=(6.5 * panels, 3.8), squeeze=False)
    ax = axes[0][0]
    x = range(len(worlds))
    ax.bar([i - 0.2 for i in x], [result["per_world"][w]["act"] for w in worlds], 0.4, label=result["backend"])
    ax.bar([i + 0.2 for i in x], [result["per_world"][w]["baseline"] for w in worlds], 0.4, label="label-only")
    ax.axhline(0.95, color="grey", linestyle="--", linewidth=1, label="target 95 %")
    ax.set_xticks(list(x), worlds)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("valid grounded plans")
    ax.set_title(f"planner ({result['instructions']} instructions, p50 {result['latency_ms_p50']:.1f} ms)")
    ax.legend(loc="lower right")
    if sets:
        fam = axes[0][1]
        kinds = sorted({k for key in sets for k in result[key]["correct_rate"]})
        width = 0.8 / len(sets)
        for n, key in enumerate(sets):
            rates = [result[key]["correct_rate"].get(k, 0.0) for k in kinds]
            label = f"{key.split('_')[0]} (p50 {result[key]['latency_ms_p50']:.1f} ms)"
            fam.bar([i + width * (n - (len(sets) - 1) / 2) for i in range(len(kinds))], rates, width, label=label)
        fam.axhline(0.95, color="grey", linestyle="--", linewidth=1)
        fam.set_xticks(range(len(kinds)), kinds, rotation=35, ha="right")
        fam.set_ylim(0, 1.05)
        fam.set_ylabel("correct")
        subs = ", ".join(f"{key.split('_')[0]} {result[key]['silent_substitutions']}" for key in sets)
        fam.set_title(f"generated instructions; silent substitutions {subs}", fontsize=10)
        fam.legend(loc="lower left", fontsize=8)
    if execution:
        ex = axes[0][panels - 1]
        modes = list(execution)
        for k, (key, label) in enumerate((("seconds_mean", "wall s per task"), ("goals_mean", "goals per task"))):
            ex.bar([i + 0.4 * k - 0.2 for i in range(len(modes))], [execution[m][key] for m in modes], 0.4, label=label)
        ex.set_xticks(range(len(modes)), [m.replace("_", " ") for m in modes])
        n = len(execution[modes[0]]["tasks"])
        ex.set_title(f"{n} deliveries, target moved as the robot sets off")
        ex.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# ------------------------------------------------------------------ execution with the simulator

EXECUTE_OBJECTS = ("purple_book", "red_cup", "blue_mug", "white_bowl", "black_remote", "yellow_banana")
SIM_ENV = {
    "TIMESIGHT_SIM__CAMERA__WIDTH": "160",
    "TIMESIGHT_SIM__CAMERA__HEIGHT": "120",
    "TIMESIGHT_SIM__CAMERA__FX": "131.25",
    "TIMESIGHT_SIM__CAMERA__FY": "131.25",
    "TIMESIGHT_SIM__TRUTH_RATE_HZ": "5",
}


def execute(n_tasks: int, time_scale: float) -> dict[str, Any]:
    """Deliveries in the apartment while someone moves the target as the robot sets off, with the
    map-event controller (abort and replan at once) and without it (moved_tolerance_m = 1 km: the
    robot finds out at the pick). The map is the simulator's ground truth (tests/planner/truth_map.py)."""
    import os
    import subprocess
    import sys
    import tempfile

    import httpx

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    from services.robotsim.bridge import SIM_CONTROL
    from shared.bus import Bus
    from shared.config import CommonSettings, ZenohSettings
    from shared.messages import MapSnapshot
    from tests.conftest import free_port, wait_for_port
    from tests.planner.map_server import GoldenMapServer
    from tests.planner.truth_map import TruthMap

    world = load_world("apartment")
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(tmp)

        def start(args: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
            log = open(logs / f"{args[0]}-{len(list(logs.iterdir()))}.log", "wb")  # noqa: SIM115 - closed with the process
            return subprocess.Popen([sys.executable, "-m", "services", *args], cwd=root, stdout=log,
                                    stderr=subprocess.STDOUT, env={**os.environ, **(env or {})})  # fmt: skip

        router_port = free_port()
        endpoint = f"tcp/127.0.0.1:{router_port}"
        router = start(["router", "--listen", endpoint])
        wait_for_port(router_port, 30)
        try:
            for mode, tolerance in (("controller", "0.10"), ("no_controller", "1000")):
                sim = start(["sim", "--world", "apartment", "--connect", endpoint, "--time-scale", str(time_scale),
                             "--frame-rate", "0.5", "--seed", "7"], SIM_ENV)  # fmt: skip
                empty = MapSnapshot(revision=0, stamp_ns=0, rooms=[], objects=[], relations=[])
                settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[endpoint]))
                with Bus.open(settings) as bus, GoldenMapServer(empty) as maps:
                    truth = TruthMap(bus, world, maps)
                    if not truth.first.wait(60):
                        raise RuntimeError("the simulator published no ground truth")
                    port = free_port()
                    planner = start(["planner", "--connect", endpoint, "--map-url", maps.url, "--port", str(port),
                                     "--world", "apartment", "--database", str(logs / f"{mode}.sqlite3")],
                                    {"TIMESIGHT_PLANNER__MOVED_TOLERANCE_M": tolerance})  # fmt: skip
                    wait_for_port(port, 60)
                    runs = []
                    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=300) as http:
                        for oid in EXECUTE_OBJECTS[:n_tasks]:
                            obj = next(o for o in world.objects if o.id == oid)
                            phrase = object_phrase(world, obj)
                            t0 = time.monotonic()
                            task = http.post("/tasks", json={"instruction": f"bring me {phrase}"}).json()
                            with http.stream("GET", f"/tasks/{task['id']}/events") as r:
                                moved = False
                                for line in r.iter_lines():
                                    if not moved and line == "event: step":
                                        bus.query(SIM_CONTROL, {"op": "move", "id": oid}, timeout_s=10)
                                        moved = True
                            record = http.get(f"/tasks/{task['id']}").json()
                            runs.append({
                                "object": oid,
                                "state": record["state"],
                                "seconds": time.monotonic() - t0,
                                "goals": sum(1 for s in record["steps"] if s["goal"] is not None),
                                "failed_goals": sum(1 for s in record["steps"] if s["status"] == "failed"),
                                "plans": record["plans"],
                                "reasons": [e["reason"] for e in record["explanations"]],
                            })  # fmt: skip
                    planner.terminate()
                    planner.wait(30)
                sim.terminate()
                sim.wait(30)
                done = [r for r in runs if r["state"] == "succeeded"]
                out[mode] = {
                    "success_rate": len(done) / len(runs),
                    "seconds_mean": statistics.fmean(r["seconds"] for r in runs),
                    "goals_mean": statistics.fmean(r["goals"] for r in runs),
                    "failed_goals_mean": statistics.fmean(r["failed_goals"] for r in runs),
                    "tasks": runs,
                }
        finally:
            router.terminate()
            router.wait(30)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--llm-url", help="benchmark an OpenAI-compatible endpoint instead of the rules backend")
    ap.add_argument("--llm-model", default="default")
    ap.add_argument("--llm-key", default="")
    ap.add_argument("--limit", type=int, help="at most this many cases per world")
    ap.add_argument("--out", type=Path, default=RESULTS / "planner.json")
    ap.add_argument(
        "--execute",
        type=int,
        default=0,
        metavar="N",
        help="also run N deliveries with the simulator, with and without the map-event controller",
    )
    ap.add_argument(
        "--families",
        choices=("tuning", "seen", "heldout", "both", "none"),
        default="both",
        help="generated instruction families to run (tests/planner/instructions.py, heldout.py): tuning; seen "
        "(tuning and exposed); heldout (exposed and held-out); both (all three)",
    )
    ap.add_argument("--time-scale", type=float, default=8.0, help="simulated seconds per wall second (--execute)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    backend: Backend = RulesBackend()
    if args.llm_url:
        backend = OpenAIBackend(ChatClient(args.llm_url, args.llm_model, args.llm_key, timeout_s=60.0))
    result = run(backend, args.limit)
    if args.families in ("tuning", "seen", "both"):
        result["tuning_families"] = run_families(backend, grammar.TUNING, "tuning")
    if args.families in ("seen", "heldout", "both"):
        result["exposed_families"] = run_families(backend, EXPOSED, "exposed")
    if args.families in ("heldout", "both"):
        result["heldout_families"] = run_families(backend, HELD_OUT, "held-out")
    if args.execute:
        result["execution"] = execute(args.execute, args.time_scale)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    plot(result, args.out.with_suffix(".png"))
    print(f"backend {result['backend']}: {result['instructions']} instructions over {', '.join(WORLDS)}")
    print(f"  valid grounded plans   {result['valid_grounded_rate']:.1%}  (label-only baseline "
          f"{result['baseline_label_only_rate']:.1%})")  # fmt: skip
    print(f"  clarification probes   {result['clarification_rate']:.1%}, absent-colour probes asked "
          f"{result['absent_colour_question_rate']:.1%}")  # fmt: skip
    print(f"  latency ms p50/p95/max {result['latency_ms_p50']:.2f} / {result['latency_ms_p95']:.2f} / "
          f"{result['latency_ms_max']:.2f}")  # fmt: skip
    for mode, ex in result.get("execution", {}).items():
        print(f"  execution {mode:13s}: success {ex['success_rate']:.0%}, {ex['seconds_mean']:.1f} s per task, "
              f"{ex['goals_mean']:.1f} goals ({ex['failed_goals_mean']:.1f} failed)")  # fmt: skip
    for key in ("tuning_families", "exposed_families", "heldout_families"):
        fam = result.get(key)
        if fam is None:
            continue
        print(f"  {key}: {fam['instructions']} instructions, silent substitutions {fam['silent_substitutions']}, "
              f"p50 {fam['latency_ms_p50']:.2f} ms, p95 {fam['latency_ms_p95']:.2f} ms")  # fmt: skip
        for kind, correct in fam["correct_rate"].items():
            valid = fam["valid_rate"][kind]
            print(f"    {kind:11s} n={fam['count'][kind]:5d}  valid {valid:6.1%}  correct {correct:6.1%}")
    for f in result["failures"][:10]:
        print(f"  FAIL {f['world']}: {f['instruction']!r} -> {f['status']}: {f['error']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
