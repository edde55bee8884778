"""Map-quality benchmark: the robot's map scored against the simulator's truth, with the model and perfect perception.

For each world (apartment, office, hospital) and perception mode the real stack runs as separate
processes over one Zenoh router: the simulator (the e2e benchmark's 320x240 camera, ``--time-scale``
10), perception with the shipped model (mode ``model``) and the mapstore. In mode ``perfect`` no
perception runs: the bench renders the simulator's true instance masks from each camera frame's pose
and publishes them, lifted by perception's own node code (``services.robotsim.truth_detections``),
as the Detections a perfect model would give. So a figure that is bad in both modes is the map's
doing; one that is bad only with the model is the model's.

1. Survey: the robot's normal survey (``services.demo.viewpoints``: navigate, look at the furniture,
   ``--dwell`` wall seconds each). Then GET /map is matched one to one against the truth (objects and
   furniture; same class, centroid within 0.5 m, Hungarian): ``precision`` (matched / map objects
   that are not ``missing``), ``recall`` (of the things at least 3 of the frames the map received showed
   with 40 pixels or more at 320x240 within 4 m: ``seen_objects``), ``duplicates`` (an extra node of a matched
   class within 0.5 m of a thing's box), ``spurious``, ``missed``, ``position_error_p50_m``, per class
   and for furniture and small objects apart.
2. Scripted changes, planned from the truth (the same in both modes), each followed by the look a
   person would expect: the object nearest the user that the user's figure covers from a free spot
   behind them is looked at from there (hidden), then from its own viewpoint (revealed);
   ``--moves`` objects go to a free spot on other surveyed furniture (the robot looks at the old place,
   then at the new one): ``moves_mapped`` / ``moves_total``, with the observations (frames showing the
   object at its new place) until the map held an object of its class within 0.5 m there and whether
   it kept its id; ``--removals`` objects are taken away (the robot looks at the place):
   ``removals_detected``; ``false_removals``: survey-matched objects nobody touched that the map
   dropped or marked missing (the hidden one included).
3. ``idf1``: IDF1 of object identities over the whole run (motmetrics): per frame the map received, the
   true things it showed against the map's objects (replayed from its events) whose centroid lies in
   that view, not behind a true surface, or within 0.5 m of a thing of their class the frame showed.

A run whose detections never reach the bench or the map (say, a message version the bench does not
speak) stops with the drops counted rather than score an empty map.

Every figure comes from one run per world and mode; the scripted changes are seeded (``--seed``).
Writes bench/results/mapquality.json (``worlds`` -> world -> figures, ``perfect_perception`` -> the same)
and bench/results/mapquality.png (each map over its floor plan: matched, duplicate, off centre, spurious, missed).

    .venv/bin/python bench/mapquality.py                      # default: 3 worlds x 2 modes, 5.1-5.5 min (shared host)
    .venv/bin/python bench/mapquality.py --quick              # apartment, 6 viewpoints, 1 move: about 1 min
    .venv/bin/python bench/mapquality.py --worlds office --modes perfect --viewpoints 4
    .venv/bin/python bench/mapquality.py --worlds apartment --camera demo --time-scale 2 --dwell 1.5  # the demo's

``--jobs`` (2) stacks run at once, each with its own robot id on the one router; ``--jobs 1`` runs
them one after another.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.mapquality_changes import do_changes, plan_changes  # noqa: E402
from bench.mapquality_plot import plot  # noqa: E402
from bench.mapquality_run import CAMERAS, Run, Setup, in_view, sim_env, stack, survey  # noqa: E402
from bench.mapquality_score import MATCH_M, MIN_SEEN, IdFrame, Mapped, Thing, idf1, score_map  # noqa: E402
from bench.stack_errors import StackError, run_guarded  # noqa: E402
from services.demo import viewpoints  # noqa: E402
from services.robotsim.truth_detections import Seen, TruthCamera  # noqa: E402
from services.supervisor import Supervisor, free_port, wait_for_port  # noqa: E402
from shared.bus import EXPECTED_DROPS  # noqa: E402
from shared.messages import GroundTruth, MapObject  # noqa: E402
from shared.world import World, load_world  # noqa: E402

RESULTS = ROOT / "bench" / "results"
WORLDS = ("apartment", "office", "hospital")
MODES = ("model", "perfect")
PRINT_LOCK = threading.Lock()
STOP = threading.Event()  # set on Ctrl-C or when a stack fails: every job ends at its next look


def say(text: str) -> None:
    with PRINT_LOCK:
        print(text, flush=True)


@dataclass(frozen=True)
class Job:
    world: str
    mode: str
    robot: str


def things(world: World, truth: GroundTruth, seen: dict[str, int]) -> list[Thing]:
    """Every true object and piece of furniture, with its box (map frame) and how many frames showed it."""
    camera = TruthCamera(world, CAMERAS["e2e"].info())  # only its scene's boxes are read
    camera.set_truth(truth)
    out = []
    for s in camera.things():
        assert s.label is not None and s.object_id is not None
        centre = tuple(float(a + b) / 2 for a, b in zip(s.aabb_min, s.aabb_max, strict=True))
        out.append(
            Thing(
                s.object_id,
                s.label,
                (centre[0], centre[1], centre[2]),
                s.aabb_min,
                s.aabb_max,
                seen.get(s.object_id, 0),
            )
        )
    return out


def mapped(objects: list[MapObject]) -> list[Mapped]:
    """The map's objects a user would take for things in the world: all but those marked missing."""
    return [
        Mapped(o.id, o.label, (o.position[0], o.position[1], o.position[2])) for o in objects if o.state != "missing"
    ]


def snapshot(run: Run, world: World) -> tuple[list[Thing], list[Mapped], dict[str, Any]]:
    truth = run.control(op="truth")
    ts, ms = things(world, truth, run.observer.record.seen_counts()), mapped(run.map_objects())
    return ts, ms, score_map(ts, ms)


def id_frames(run: Run) -> list[IdFrame]:
    """Each frame the map received: the things it showed, and the map's objects then in its view."""
    record = run.observer.record
    with record.lock:
        frames = sorted(record.frames, key=lambda f: f.stamp_ns)
        events = sorted(record.events, key=lambda e: e.revision)
    state: dict[str, MapObject] = {}
    k = 0
    out = []
    for f in frames:
        while k < len(events) and events[k].stamp_ns <= f.stamp_ns:
            ev = events[k]
            k += 1
            if not isinstance(ev.payload, MapObject):
                continue
            if ev.kind == "object_removed":
                state.pop(ev.payload.id, None)
            else:
                state[ev.payload.id] = ev.payload
        hyp = [
            (o.id, o.label, (o.position[0], o.position[1], o.position[2]))
            for o in state.values()
            if o.state != "missing" and (in_view(f, o.position) or near_shown(o, f.seen))
        ]
        out.append(IdFrame([(s.id, s.label, s.position) for s in f.seen], hyp))
    return out


def near_shown(o: MapObject, seen: list[Seen]) -> bool:
    """A map object within MATCH_M of a thing of its class the frame shows (a large thing's centroid may lie
    outside a view that shows part of it: the thing is still in view)."""
    return any(s.label == o.label and math.dist(s.position, o.position) <= MATCH_M for s in seen)


def check_flow(run: Run, surveyed: dict[str, Any], logs: Path) -> None:
    """Refuse to score a run whose detections never reached the bench or the map (a version mismatch, say)."""
    drops = {f"{k[0]} ({k[1]})": n for k, n in run.bus.metrics.dropped.items() if k[1] not in EXPECTED_DROPS}
    if not run.observer.record.frames:
        raise StackError(f"no detections reached the bench during the survey (its drops: {drops}); logs in {logs}")
    if not surveyed["map_objects"]:
        raise StackError(f"the map is empty after the survey (the bench's drops: {drops}); see {logs / 'mapstore.log'}")


def run_job(job: Job, endpoint: str, log_dir: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Start one stack, survey, score, run the scripted changes, score again; the world's figures."""
    world = load_world(job.world)
    views = viewpoints(world)[: args.viewpoints or None]
    tag = f"[{job.world}/{job.mode}]"

    def progress(text: str) -> None:
        say(f"  {tag:<22} {text}")

    t0 = time.monotonic()
    setup = Setup(CAMERAS[args.camera], args.seed, args.time_scale, args.start_timeout)
    with stack(
        world, job.mode == "perfect", setup, endpoint, log_dir / f"{job.world}-{job.mode}", job.robot, STOP
    ) as run:
        progress(f"stack up in {time.monotonic() - t0:.0f} s; surveying {len(views)} viewpoints")
        t_survey = time.monotonic()
        survey(run, views, args.dwell, progress)
        run.settle()
        truth = run.control(op="truth")
        ts, ms, surveyed = snapshot(run, world)
        check_flow(run, surveyed, log_dir / f"{job.world}-{job.mode}")
        matched = surveyed["roles"]["matched"]
        progress(
            f"surveyed in {time.monotonic() - t_survey:.0f} s: {surveyed['map_objects']} map objects for "
            f"{surveyed['true_objects']} real ({surveyed['seen_objects']} seen >= {MIN_SEEN} times), "
            f"precision {surveyed['precision']}, recall {surveyed['recall']}, "
            f"duplicates {surveyed['duplicates']}"
        )
        t_changes = time.monotonic()
        rng = np.random.default_rng([args.seed, WORLDS.index(job.world) if job.world in WORLDS else 99])
        plan = plan_changes(world, run.grid, setup.camera, views, truth, args.moves, args.removals, rng)
        changes = do_changes(run, views, plan, matched, args.dwell, progress)
        _, _, final = snapshot(run, world)
        identities = idf1(id_frames(run))
        progress(
            f"changes in {time.monotonic() - t_changes:.0f} s; IDF1 {identities['idf1']} over "
            f"{identities['frames']} frames"
        )
        moves = changes["moves"]
        removals = changes["removals"]
        return {
            **{k: v for k, v in surveyed.items() if k != "roles"},
            "idf1": identities["idf1"],
            "moves_mapped": sum(m["mapped"] for m in moves),
            "moves_total": len(moves),
            "moves_mapped_within_3": sum(m["mapped"] and m["observations"] <= 3 for m in moves),
            "moves_kept_id": sum(m["kept_id"] for m in moves),
            "removals_detected": sum(r["detected"] for r in removals),
            "removals_total": sum(r["map_id"] is not None for r in removals),  # those the survey mapped
            "false_removals": len(changes["false_removed"]),
            "hidden_kept": None if changes["hidden"] is None else changes["hidden"]["kept"],
            "identities": identities,
            "changes": changes,
            "after_changes": {k: v for k, v in final.items() if k not in ("roles", "per_class")},
            "frames": len(run.observer.record.frames),
            "viewpoints": len(views),
            "wall_s": round(time.monotonic() - t0, 1),
            "map": {
                "truth": [
                    {"id": t.id, "label": t.label, "position": t.position, "lo": t.lo, "hi": t.hi, "seen": t.seen}
                    for t in ts
                ],
                "objects": [{"id": m.id, "label": m.label, "position": m.position} for m in ms],
                "roles": surveyed["roles"],
            },
        }


def run(args: argparse.Namespace, log_dir: Path) -> dict[str, Any]:
    jobs = [Job(w, m, f"mq{i}") for i, (w, m) in enumerate(((w, m) for w in args.worlds for m in args.modes), 1)]
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    results: dict[Job, dict[str, Any]] = {}
    t0 = time.monotonic()
    with Supervisor(log_dir) as outer:
        router = outer.start("router", ["router", "--listen", endpoint])
        if not wait_for_port(port, 30):
            raise StackError(f"the router did not start:\n{router.tail()}")
        pool = ThreadPoolExecutor(max_workers=args.jobs, thread_name_prefix="mapquality")
        try:
            futures = {job: pool.submit(run_job, job, endpoint, log_dir, args) for job in jobs}
            for job, fut in futures.items():
                results[job] = fut.result()  # a StackError ends the run
        finally:
            STOP.set()
            pool.shutdown(wait=True, cancel_futures=True)
    by_mode = {m: {j.world: results[j] for j in jobs if j.mode == m} for m in args.modes}
    return {
        "worlds": by_mode.get("model", {}),
        "perfect_perception": by_mode.get("perfect", {}),
        "wall_s": round(time.monotonic() - t0, 1),
        "settings": {
            "worlds": args.worlds,
            "modes": args.modes,
            "viewpoints": args.viewpoints,
            "dwell_s": args.dwell,
            "moves": args.moves,
            "removals": args.removals,
            "seed": args.seed,
            "time_scale": args.time_scale,
            "jobs": args.jobs,
            "camera": args.camera,
            "sim_env": sim_env(CAMERAS[args.camera]),
            "logs": str(log_dir),
        },
    }


TABLE = (
    "true_objects",
    "seen_objects",
    "map_objects",
    "precision",
    "recall",
    "duplicates",
    "idf1",
    "moves_mapped",
    "moves_total",
    "removals_detected",
    "false_removals",
    "position_error_p50_m",
)
SHORT = ("true", "seen", "map", "prec", "recall", "dup", "idf1", "moved", "of", "removed", "false_rm", "err_p50")


def table(result: dict[str, Any]) -> list[str]:
    lines = [f"{'mode':<8} {'world':<10} " + " ".join(f"{s:>8}" for s in SHORT)]
    for mode, key in (("model", "worlds"), ("perfect", "perfect_perception")):
        for world, x in result[key].items():
            cells = ["-" if x[k] is None else f"{x[k]:.3f}" if isinstance(x[k], float) else str(x[k]) for k in TABLE]
            lines.append(f"{mode:<8} {world:<10} " + " ".join(f"{c:>8}" for c in cells))
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", nargs="+", choices=WORLDS, default=list(WORLDS))
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    ap.add_argument("--viewpoints", type=int, default=0, help="survey only the first N viewpoints (0: all)")
    ap.add_argument("--dwell", type=float, default=1.0, help="wall seconds at each viewpoint")
    ap.add_argument("--moves", type=int, default=3, help="objects moved after the survey")
    ap.add_argument("--removals", type=int, default=2, help="objects removed after the survey")
    ap.add_argument(
        "--camera",
        choices=list(CAMERAS),
        default="e2e",
        help="the simulator's camera: e2e (320x240, the e2e benchmark's) or demo (640x480, the default)",
    )
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--time-scale", type=float, default=10.0, help="simulated seconds per wall second")
    ap.add_argument("--start-timeout", type=float, default=120.0, help="wall seconds for the services to come up")
    ap.add_argument("--jobs", type=int, choices=range(1, 7), default=2, metavar="1-6", help="stacks at once")
    ap.add_argument("--quick", action="store_true", help="apartment only, 6 viewpoints, 1 move, 1 removal")
    ap.add_argument("--logs", type=Path, help="folder for the services' logs and databases (default: temporary)")
    ap.add_argument("--out", type=Path, default=RESULTS / "mapquality.json")
    args = ap.parse_args()
    if args.quick:
        args.worlds, args.viewpoints, args.moves, args.removals = ["apartment"], 6, 1, 1
    log_dir = args.logs or Path(tempfile.mkdtemp(prefix="timesight-mapquality-"))
    say(f"map-quality benchmark: {', '.join(args.worlds)} x {', '.join(args.modes)}; logs in {log_dir}")

    result = run_guarded(run, args, log_dir, plot, say)
    if isinstance(result, int):
        return result
    say("")
    for line in table(result):
        say(line)
    say(f"wall {result['wall_s'] / 60:.1f} min; wrote {args.out} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
