"""End-to-end benchmark: how often the whole stack does what it was asked while someone moves the target.

Four arms, each the real stack (router, simulator, perception with the shipped model, mapstore,
planner: separate processes over one Zenoh router) differing only in settings:

| arm | mapstore filter | planner |
| --- | --- | --- |
| robust_replan | robust (default) | replanning (max_replans 3, default) |
| paper_replan | ``TIMESIGHT_MAPSTORE__CORE__FILTER_MODE=paper`` | replanning |
| none_replan | ``TIMESIGHT_MAPSTORE__CORE__FILTER_MODE=none`` | replanning |
| robust_noreplan | robust | ``TIMESIGHT_PLANNER__MAX_REPLANS=0`` |

The parts: bench/e2e_stack.py starts and surveys one stack, bench/e2e_episodes.py chooses the targets
and runs an episode, bench/e2e_score.py scores and plots. For each world (apartment, office, hospital)
and arm the stack is started once and the robot surveys the world (``services.demo.viewpoints``:
navigate, look at, ``--dwell`` s for frames to reach the map); then the world's episodes run in
sequence. ``--jobs`` (2) stacks run at once, each with its own robot id on the one router. One stack
keeps about 0.8 of the host's 2 cores busy (perception 0.39 core, the simulator 0.32, planner 0.05,
mapstore 0.03 in ``ps`` CPU times during a survey), so two fit.

Targets come from the world's ground truth (``targets_from`` = "ground_truth"): graspable objects that
"bring me the <colour> <label> from the <room>" names alone, in an order seeded by ``--seed`` and the
world, whether or not the map holds them; every arm gets the same episodes (target and seed). A target
the map missed must be found by the robot: it searches the room's likely supports, then asks.

Each episode resets the simulator (``op=reset``, the episode's seed: the world as written, the robot
at its start; the map is *not* reset and has to adapt), posts the instruction and, as soon as the
task's first step is active, moves the target to a random reachable support of another piece of
furniture (the episode's seed fixes where). ``--disturbed`` runs the simulator under the disturbance
regime of services/robotsim/scenarios/disturbed.toml (noisier depth at edges, people standing in front
of furniture, moves and removals while out of view). An episode ends when the task does (succeeded /
failed / cancelled / needs_clarification) or after ``--episode-timeout`` s (then it is cancelled:
``timeout``). Success is checked against the simulator: a task the planner calls succeeded whose
handed-over object is not the target counts as ``wrong_object``. Time to success is wall seconds from
POST /tasks to the end of the task.

Per arm: ``success_rate`` with its 95 % Wilson interval (``ci95``), ``wrong_object``, and
``failure_causes`` (wrong_place, ghost, object_not_found, wrong_object, timeout, other:
bench/e2e_score.py ``cause``); ``paired`` compares every two arms on the same episodes (difference,
interval, exact McNemar p); ``explainer_cause_accuracy`` is the share of failed episodes whose first
explanation names the injected move (the object, that it is not where it was, and the place).
``--targets-from E2E_JSON`` replays an earlier result's episodes (each world's targets and seeds, in
order); ``--model M.onnx`` gives perception another model than the shipped one.

The simulator runs ``--time-scale`` times faster than real time with a 320x240 camera (fx = fy = 262.5,
the default 640x480/525 camera scaled; perception resizes to the model's input). Logs of every service
go to a temporary folder (printed); every child is stopped at the end, on an exception and on Ctrl-C.

    .venv/bin/python bench/e2e.py                     # the default: 60 episodes, 20 per world, every arm
    .venv/bin/python bench/e2e.py --episodes 6 --arms robust_replan none_replan
    .venv/bin/python bench/e2e.py --arms robust_replan --worlds office --episodes 2

Writes bench/results/e2e.json and bench/results/e2e.png (success with intervals, outcomes per arm).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.e2e_episodes import candidates, episode, mapped, replayed_episodes, sample_targets  # noqa: E402
from bench.e2e_score import explainer_cause_accuracy, paired_all, plot, summarise  # noqa: E402
from bench.e2e_stack import ARMS, MODEL, SIM_ENV, STOP, sha256, stack, survey  # noqa: E402
from bench.stack_errors import StackError, run_guarded  # noqa: E402
from services.supervisor import Supervisor, free_port, wait_for_port  # noqa: E402
from shared.bus import BusError  # noqa: E402
from shared.world import load_world  # noqa: E402

RESULTS = Path(__file__).parent / "results"
WORLDS = ("apartment", "office", "hospital")


def say(text: str) -> None:
    print(text, flush=True)


def split(n: int, worlds: list[str]) -> dict[str, int]:
    """``n`` episodes over the worlds as evenly as possible, the first worlds taking the remainder."""
    return {w: n // len(worlds) + (i < n % len(worlds)) for i, w in enumerate(worlds)}


@dataclass(frozen=True)
class Job:
    """One stack: an arm in a world, with its own robot id (a fresh key space: nothing lingers)."""

    arm: str
    world: str
    world_index: int
    robot: str


class Progress:
    """Episodes done of all, printed with each episode's line."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.done = 0
        self.t0 = time.monotonic()

    def tick(self) -> str:
        self.done += 1
        left = (time.monotonic() - self.t0) / self.done * (self.total - self.done)
        return f"[{self.done}/{self.total}, ~{left / 60:.0f} min left]"


def run_job(job: Job, endpoint: str, log_dir: Path, args: argparse.Namespace, n: int,
            replay: dict[str, list[tuple[str, int]]] | None, progress: Progress,
            ) -> tuple[dict[str, Any], list[dict[str, Any]]]:  # fmt: skip
    """Start the stack, survey, run the world's episodes: (survey figures, episode records)."""
    world = load_world(job.world)
    t0 = time.monotonic()
    with stack(job.arm, job.world, endpoint, log_dir / f"{job.arm}-{job.world}", args, job.robot) as s:
        started = time.monotonic() - t0
        truth = s.control(op="truth")  # the world as written: the same for every arm
        nameable = candidates(world, truth)
        if replay is not None:
            named = {c.id: c for c in nameable}
            if missing := [i for i, _ in replay[job.world] if i not in named]:
                raise StackError(f"{job.world}: no instruction names {missing} (from --targets-from) alone")
            episodes = [(named[i], seed) for i, seed in replay[job.world]]
        else:
            episodes = sample_targets(world, truth, n, args.seed * 10 + job.world_index)
        n_objects = survey(s, world, args.dwell)
        objects = s.objects()
        by_id = {o.id: o for o in truth.objects}
        held = sum(mapped(objects, by_id[c.id]) for c in nameable)
        info = {"arm": job.arm, "world": job.world, "start_s": round(started, 1),
                "survey_s": round(time.monotonic() - t0 - started, 1), "objects_mapped": n_objects,
                "candidates": len(nameable), "candidates_mapped": held}  # fmt: skip
        say(f"{job.arm} in {job.world}: stack up in {started:.0f} s, survey {info['survey_s']:.0f} s, "
            f"{n_objects} objects mapped ({held}/{info['candidates']} nameable targets)")  # fmt: skip
        records: list[dict[str, Any]] = []
        for k, (target, seed) in enumerate(episodes):
            try:
                rec = episode(s, world, target, seed, args.episode_timeout, args.time_scale)
            except (StackError, BusError, httpx.HTTPError) as e:
                rec = {"target": target.id, "label": target.label, "instruction": target.instruction, "seed": seed,
                       "state": "error", "seconds": 0.0, "plans": 0, "goals": 0, "failed_goals": 0,
                       "error": str(e)[-2000:], "explanations": [], "moved": None, "mapped": False}  # fmt: skip
            rec = {"arm": job.arm, "world": job.world, "index": k, **rec}
            records.append(rec)
            why = ""
            if rec["state"] != "succeeded":
                last = rec["explanations"][-1]["reason"] if rec["explanations"] else ""
                why = f"  [{(rec.get('error') or rec.get('question') or last or '')[:110]}]"
            say(f"  {progress.tick()} {job.arm:<16} {job.world:<10} {target.id:<22} {rec['state']:<20} "
                f"{rec['seconds']:6.1f} s  plans {rec['plans']}{why}")  # fmt: skip
            if rec["state"] == "error":
                say(f"    {rec['error']}")
                break
        return info, records


def place_names() -> dict[str, str]:
    """Furniture ids -> labels and room ids -> names over the shipped worlds (what explanations say)."""
    out: dict[str, str] = {}
    for w in WORLDS:
        world = load_world(w)
        out |= {f.id: f.label for f in world.furniture} | {r.id: r.name for r in world.room_specs}
    return out


def run(args: argparse.Namespace, log_dir: Path) -> dict[str, Any]:
    arms = args.arms
    replay = replayed_episodes(args.targets_from, args.worlds) if args.targets_from else None
    per_world = {w: len(replay[w]) for w in args.worlds} if replay else split(args.episodes, args.worlds)
    worlds = [w for w in args.worlds if per_world[w] > 0]
    jobs = [Job(arm, w, args.worlds.index(w), f"e2e{n}")
            for n, (arm, w) in enumerate(((a, w) for w in worlds for a in arms), 1)]  # fmt: skip
    progress = Progress(sum(per_world[w] for w in worlds) * len(arms))
    model_before = sha256(args.model)
    t_start = time.monotonic()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    done: dict[Job, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    with Supervisor(log_dir) as outer:
        router = outer.start("router", ["router", "--listen", endpoint])
        if not wait_for_port(port, 30):
            raise StackError(f"the router did not start:\n{router.tail()}")
        pool = ThreadPoolExecutor(max_workers=args.jobs, thread_name_prefix="e2e-stack")
        try:
            futures = {pool.submit(run_job, job, endpoint, log_dir, args, per_world[job.world], replay, progress): job
                       for job in jobs}  # fmt: skip
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for f in finished:
                    done[futures[f]] = f.result()  # a StackError ends the run
        finally:
            STOP.set()  # on an error or Ctrl-C: every running job stops at its next check
            pool.shutdown(wait=True, cancel_futures=True)
    surveys = [done[j][0] for j in jobs if j in done]
    records: dict[str, list[dict[str, Any]]] = {a: [] for a in arms}
    for j in jobs:
        if j in done:
            records[j.arm] += done[j][1]
    wall = time.monotonic() - t_start
    names = place_names()
    summaries = {a: summarise(records[a], names) for a in arms}
    return {
        "targets_from": "ground_truth",
        "episodes": sum(per_world[w] for w in worlds),
        "episodes_per_world": per_world,
        "wall_s": wall,
        "seconds_per_episode": wall / max(1, sum(len(r) for r in records.values())),
        "arms": {a: summaries[a] | {"records": records[a]} for a in arms},
        "paired": paired_all(records),
        "explainer_cause_accuracy": explainer_cause_accuracy(summaries),
        "surveys": surveys,
        "settings": {
            "worlds": worlds,
            "arms": {a: ARMS[a] for a in arms},
            "disturbed": args.disturbed,
            "time_scale": args.time_scale,
            "sim_env": SIM_ENV,
            "dwell_s": args.dwell,
            "episode_timeout_s": args.episode_timeout,
            "seed": None if args.targets_from else args.seed,  # a replay takes its seeds from the file
            "replayed_from": str(args.targets_from) if args.targets_from else None,
            "model": str(args.model.relative_to(ROOT) if args.model.is_relative_to(ROOT) else args.model),
            "model_sha256_16": model_before,
            "model_changed_during_run": sha256(args.model) != model_before,
            "logs": str(log_dir),
        },
    }


def report(result: dict[str, Any]) -> None:
    """The table a reader wants: success with its interval, wrong objects, failure causes; then the pairs."""
    say(f"\n{'arm':<16} {'success':>9} {'ci95':>13} {'wrong':>5} {'t_succ med':>10} {'plans':>6}  failure causes")
    for arm, x in result["arms"].items():
        lo, hi = x["ci95"]
        med = x["time_to_success_s"]["median"]
        causes = {k: v for k, v in x["failure_causes"].items() if v}
        say(f"{arm:<16} {x['succeeded']:>3}/{x['episodes']:<3} {x['success_rate']:>4.0%} [{lo:.2f}, {hi:.2f}] "
            f"{x['wrong_object']:>5} {'-' if med is None else f'{med:.1f}':>10} {x['plans_mean'] or 0:>6.2f}  "
            f"{causes}")  # fmt: skip
    for pair, p in result["paired"].items():
        lo, hi = p["ci95"]
        say(f"  {pair}: {p['difference']:+.2f} [{lo:+.2f}, {hi:+.2f}] on {p['episodes']} episodes "
            f"({p['a_only']} vs {p['b_only']} discordant, McNemar p {p['p_mcnemar']:.3f})")  # fmt: skip
    acc = result["explainer_cause_accuracy"]
    say(f"explainer_cause_accuracy: {'-' if acc is None else f'{acc:.2f}'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--episodes", type=int, default=60, help="episodes in all, split over the worlds; each runs under every arm"
    )
    ap.add_argument("--arms", nargs="+", choices=list(ARMS), default=list(ARMS))
    ap.add_argument("--model", type=Path, default=MODEL, help="perception's ONNX model (default: the shipped one)")
    ap.add_argument("--worlds", nargs="+", choices=list(WORLDS), default=list(WORLDS))
    ap.add_argument("--disturbed", action="store_true",
                    help="run the simulator under services/robotsim/scenarios/disturbed.toml")  # fmt: skip
    ap.add_argument("--time-scale", type=float, default=10.0, help="simulated seconds per wall second")
    ap.add_argument("--dwell", type=float, default=1.0, help="wall seconds at each survey viewpoint")
    ap.add_argument("--episode-timeout", type=float, default=60.0, help="wall seconds before a task is cancelled")
    ap.add_argument("--start-timeout", type=float, default=90.0, help="wall seconds for the services to come up")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--targets-from", type=Path, metavar="E2E_JSON",
                    help="replay an earlier result's episodes (targets and seeds, per world); --episodes and "
                         "--seed are then ignored")  # fmt: skip
    ap.add_argument("--jobs", type=int, choices=range(1, 9), default=2, metavar="1-8",
                    help="stacks run at once (each uses about one core)")  # fmt: skip
    ap.add_argument("--logs", type=Path, help="folder for the services' logs and databases (default: temporary)")
    ap.add_argument("--out", type=Path, default=RESULTS / "e2e.json")
    args = ap.parse_args()
    args.model = args.model.resolve()  # the services run in their own working directory
    if not args.model.is_file():
        ap.error(f"--model {args.model}: no such file")
    log_dir = args.logs or Path(tempfile.mkdtemp(prefix="timesight-e2e-"))
    episodes = f"the episodes of {args.targets_from}" if args.targets_from else f"{args.episodes} episodes"
    say(f"e2e benchmark: {episodes} x {len(args.arms)} arms over {', '.join(args.worlds)}; logs in {log_dir}")

    result = run_guarded(run, args, log_dir, plot, say)
    if isinstance(result, int):
        return result
    report(result)
    say(f"wall {result['wall_s'] / 60:.1f} min ({result['seconds_per_episode']:.1f} s per arm-episode); "
        f"wrote {args.out} and {args.out.with_suffix('.png')}; logs in {log_dir}")  # fmt: skip
    if result["settings"]["model_changed_during_run"]:
        say("WARNING: the shipped model changed during the run (the training job shipped a new one)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
