"""Map store benchmark: HTTP reads under load while Detections stream in, event latency, journal cost.

Run: .venv/bin/python bench/mapstore.py [--seconds 20] [--clients 4]
Writes bench/results/mapstore.json (get_map_p99_ms, detections_to_event_p50_ms, ...) and mapstore.png.

A router and ``timesight mapstore`` run as subprocesses. This process replays pre-rendered Detections
of a room with 100 objects at 10 Hz (fresh stamps), first alone (the idle latency), then while a
separate load process runs concurrent HTTP clients against GET /map, GET /objects?label=... and, as
the baseline in the same run, GET /healthz (the cheapest route: what FastAPI + uvicorn + the network
cost alone). Detections -> MapEvent latency is the arrival time of each MapEvent minus the stamp of
the frame that caused it (both on this host's clock). The HTTP clients run in their own process: in
this one they would hold its interpreter lock while the probe publishes and receives, and the probe
would time its own contention (that had added about 10 ms to the p50). The service at its defaults
(mapping in the mapstore's child process at ``mapping_nice`` -10; needs root or RLIMIT_NICE, else the
service warns and runs at 0: each arm's ``mapping_nice`` in the JSON is the niceness read from /proc) runs
``--runs`` times (3), alternating with the baselines of the same run: the child at nice 0 (``at_nice_0``)
and mapping in the HTTP process (``mapping_process = false``; ``in_process``). This VM's speed drifts over
minutes, and one run's p50 can read several ms off another's, so the headline figures pool the samples of
all the service's runs; ``detections_to_event_p50_ms_by_run`` and ``get_map_p99_ms_by_run`` give each run's.
The journal's cost per revision is measured in-process on a real SQLite file: ``journal_ms_per_revision``
is a batch with the core state (written with structural events and every 200 revisions / 5 s),
``journal_events_only_ms`` a batch of events alone (the steady stream of object updates in between).
``apply_ms_back_to_back`` and ``apply_ms_at_10hz`` are the p50 of MapCore.apply_detections alone, in-process,
on the same frames in a tight loop and at the sensor's pace: the share of the latency that is mapping.
``host`` names the CPU: compare figures of one host only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import msgspec
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.mapstore.settings import MapstoreSettings  # noqa: E402
from services.mapstore.synthetic import Box, Renderer, look_at  # noqa: E402
from services.supervisor import free_port, wait_for_port  # noqa: E402
from shared.bus import Bus, TypedPublisher  # noqa: E402
from shared.config import CommonSettings, ZenohSettings  # noqa: E402
from shared.messages import Detections, MapEvent  # noqa: E402
from shared.topics import DETECTIONS, MAP_EVENTS  # noqa: E402

RESULTS = ROOT / "bench" / "results"
LABELS = ("bottle", "cup", "mug", "bowl", "plate", "apple", "banana", "book", "phone", "remote")


def scene() -> tuple[list[Box], list[np.ndarray]]:
    """100 small objects on 10 tables along the apartment's living room, and camera poses that see them."""
    boxes, poses = [], []
    for t in range(10):
        x = 2.6 + 0.45 * t
        boxes.append(Box(f"table{t}", "table", (x, 1.4, 0.35), (0.4, 0.9, 0.7), "brown"))
        for k in range(10):
            y = 1.05 + 0.075 * k
            boxes.append(Box(f"o{t}-{k}", LABELS[k], (x, y, 0.75), (0.05, 0.05, 0.1), "blue"))
    for t in range(0, 10, 2):
        x = 2.6 + 0.45 * t + 0.2
        poses.append(look_at((x, 3.2, 1.5), (x, 1.4, 0.7)))
    return boxes, poses


def render_frames(n: int) -> list[Detections]:
    boxes, poses = scene()
    renderer = Renderer()
    rng = np.random.default_rng(7)
    frames = []
    for i in range(n):
        frames.append(renderer.render(boxes, poses[i % len(poses)], rng, seq=i))
        if (i + 1) % 5 == 0:
            print(f"rendered {i + 1}/{n} frames", flush=True)
    return frames


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def http_load(url: str, paths: list[str], stop: threading.Event, out: dict[str, list[float]]) -> None:
    with httpx.Client(base_url=url, timeout=10) as http:
        i = 0
        while not stop.is_set():
            path = paths[i % len(paths)]
            t0 = time.perf_counter()
            r = http.get(path)
            dt = (time.perf_counter() - t0) * 1000
            if r.status_code == 200:
                out.setdefault(path.split("?")[0], []).append(dt)
            i += 1


def load_process(url: str, seconds: float, clients: int, out: Path) -> int:
    """``--load``: run the HTTP clients for ``seconds`` and write their latencies to ``out``."""
    stop = threading.Event()
    samples: dict[str, list[float]] = {}
    paths = ["/map", "/objects?label=cup", "/healthz"]
    threads = [
        threading.Thread(target=http_load, args=(url, paths, stop, samples), daemon=True) for _ in range(clients)
    ]
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join(10)
    out.write_text(json.dumps(samples))
    return 0


def stream(pub: TypedPublisher[Detections], frames: list[Detections], first: int, seconds: float, what: str) -> int:
    """Publish ``frames`` round-robin at 10 Hz with fresh stamps for ``seconds``; the next sequence number."""
    t0 = time.monotonic()
    i = first
    while time.monotonic() - t0 < seconds:
        pub.put(msgspec.structs.replace(frames[i % len(frames)], seq=i, stamp_ns=time.time_ns()))
        i += 1
        time.sleep(max(0.0, t0 + (i - first) * 0.1 - time.monotonic()))
        if (i - first) % 50 == 0:
            print(f"streaming at 10 Hz {what}: {time.monotonic() - t0:4.1f}/{seconds:.0f} s", flush=True)
    return i


def journal_cost(frames: list[Detections], n: int = 200) -> dict[str, float]:
    """ms per revision of MapStore.commit with the real core state, against a commit of the events alone."""
    from services.mapstore.core import MapCore
    from services.mapstore.settings import CoreSettings
    from services.mapstore.store import MapStore
    from shared.world import load_world

    core = MapCore(load_world("apartment").rooms(), CoreSettings(), np.random.default_rng(0))
    for f in frames:
        core.apply_detections(f)
    state = core.export_state()
    with tempfile.TemporaryDirectory() as tmp:
        store = MapStore(Path(tmp) / "bench.sqlite", "r1")
        event = core.snapshot().objects[0]
        batch = [MapEvent(revision=0, kind="object_updated", payload=event)]
        timings: dict[str, float] = {}
        for name, blob in (("events_only", b""), ("events_and_state", state)):
            t0 = time.perf_counter()
            for i in range(n):
                rev = (1 if name == "events_only" else 10_000) + i
                store.commit([msgspec.structs.replace(batch[0], revision=rev)], rev, blob)
            timings[name] = (time.perf_counter() - t0) / n * 1000
        t0 = time.perf_counter()
        for _ in range(20):
            core.export_state()
        timings["export_state"] = (time.perf_counter() - t0) / 20 * 1000
        store.close()
    timings["state_bytes"] = len(state)
    timings["objects"] = len(core.snapshot().objects)
    return timings


def apply_cost(frames: list[Detections], reps: int = 6) -> dict[str, float]:
    """p50 ms of MapCore.apply_detections in this process, frames back to back and paced at 10 Hz.

    The service maps at the sensor's pace and idles in between; on this host (a VM) a core that went idle
    comes back with its caches cold, and the same code takes longer than in a tight loop.
    """
    from services.mapstore.core import MapCore
    from services.mapstore.settings import CoreSettings
    from shared.world import load_world

    core = MapCore(load_world("apartment").rooms(), CoreSettings(), np.random.default_rng(0))
    out: dict[str, list[float]] = {"back_to_back": [], "at_10hz": []}
    seq = 0
    for rep in range(reps):
        for paced in (False, True):
            for f in frames:
                seq += 1
                frame = msgspec.structs.replace(f, seq=seq, stamp_ns=10**18 + seq * 100_000_000)
                t0 = time.perf_counter()
                core.apply_detections(frame)
                dt = (time.perf_counter() - t0) * 1000
                if rep > 0:  # the first round maps the objects
                    out["at_10hz" if paced else "back_to_back"].append(dt)
                if paced:
                    time.sleep(max(0.0, 0.1 - dt / 1000))
        print(f"apply cost: round {rep + 1}/{reps}", flush=True)
    return {k: pct(v, 50) for k, v in out.items()}


def host() -> dict[str, object]:
    """The CPU this ran on: the figures of one host are not comparable with another's (sessions have seen
    the same code map 2.7x faster on one VM than on another)."""
    info = Path("/proc/cpuinfo")
    cpu: dict[str, str] = {}
    for line in (info.read_text() if info.exists() else "").splitlines():
        key, _, value = line.partition(":")
        cpu.setdefault(key.strip(), value.strip())  # the first processor's
    flags = set(cpu.get("flags", "").split())
    return {
        "cpu": cpu.get("model name", "unknown"),
        "cpus": os.cpu_count(),
        "avx512": "avx512f" in flags,
        "hypervisor": "hypervisor" in flags,
    }


def child_nice(pid: int) -> int | None:
    """The niceness the mapstore ``pid``'s mapping child really runs at (None: no child), from /proc."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            try:
                if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                    return int(Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[16])
            except OSError:
                continue
    return None


def measure(
    args: argparse.Namespace, frames: list[Detections], mapping_process: bool, nice: int | None = None
) -> dict[str, Any]:
    """One mapstore (mapping in a child process at ``nice``, default: the service's own default, or in the HTTP
    process): latencies idle and under load."""
    tmp = Path(tempfile.mkdtemp(prefix="bench-mapstore-"))
    port, http_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "TIMESIGHT_MAPSTORE__MAPPING_PROCESS": "true" if mapping_process else "false"}
    if nice is not None:
        env["TIMESIGHT_MAPSTORE__MAPPING_NICE"] = str(nice)
    procs = [subprocess.Popen([sys.executable, "-m", "services", "router", "--listen", endpoint], cwd=ROOT)]
    try:
        wait_for_port(port, 30)
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "services", "mapstore", "--connect", endpoint, "--database",
                 str(tmp / "map.sqlite"), "--port", str(http_port)],
                cwd=ROOT, env=env,
            )
        )  # fmt: skip
        url = f"http://127.0.0.1:{http_port}"
        wait_for_port(http_port, 60)
        settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[endpoint]))
        latencies: list[float] = []
        with Bus.open(settings) as bus:

            def on_event(e: MapEvent) -> None:
                latencies.append((time.time_ns() - e.stamp_ns) / 1e6)

            bus.subscribe(MAP_EVENTS, on_event)
            time.sleep(0.5)
            pub = bus.publisher(DETECTIONS)
            where = "the HTTP process" if not mapping_process else "a child process"
            where += f" (nice {nice})" if nice is not None else ""
            print(f"mapping in {where}; warming up: mapping the 100 objects", flush=True)
            for i in range(30):
                pub.put(msgspec.structs.replace(frames[i % len(frames)], seq=i, stamp_ns=time.time_ns()))
                time.sleep(0.1)
            objects = len(httpx.get(url + "/objects", timeout=10).json())
            nice_seen = child_nice(procs[1].pid)
            latencies.clear()
            i = stream(pub, frames, 30, args.idle_seconds, "with no HTTP load")
            time.sleep(0.5)
            idle = list(latencies)
            latencies.clear()
            load_out = tmp / "load.json"
            load = subprocess.Popen(
                [sys.executable, __file__, "--load", url, "--seconds", str(args.seconds), "--clients",
                 str(args.clients), "--out", str(load_out)],
                cwd=ROOT,
            )  # fmt: skip
            procs.append(load)
            time.sleep(0.5)  # the clients are up
            first = i
            i = stream(pub, frames, i, args.seconds - 1.0, f"with {args.clients} HTTP clients")
            load.wait(30)
            samples: dict[str, list[float]] = json.loads(load_out.read_text())
            time.sleep(0.5)
        revision = httpx.get(url + "/healthz", timeout=10).json()["revision"]
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(20)
    return {
        "objects": objects,
        "mapping_nice": nice_seen,  # the child's niceness as read from /proc (None: mapping in the HTTP process)
        "frames_streamed": i - 30,
        "frames_under_load": i - first,
        "final_revision": revision,
        **figures(samples, list(latencies), idle),
    }


def figures(samples: dict[str, list[float]], latencies: list[float], idle: list[float]) -> dict[str, Any]:
    """The raw samples of one arm (HTTP by path, MapEvent latencies under load and idle) and their percentiles."""
    return {
        "requests": {k: len(v) for k, v in samples.items()},
        "samples": samples,
        "latencies": latencies,
        "idle_latencies": idle,
        "get_map_p50_ms": pct(samples.get("/map", []), 50),
        "get_map_p99_ms": pct(samples.get("/map", []), 99),
        "get_objects_p50_ms": pct(samples.get("/objects", []), 50),
        "get_objects_p99_ms": pct(samples.get("/objects", []), 99),
        "baseline_healthz_p50_ms": pct(samples.get("/healthz", []), 50),
        "baseline_healthz_p99_ms": pct(samples.get("/healthz", []), 99),
        "events": len(latencies),
        "detections_to_event_p50_ms": pct(latencies, 50),
        "detections_to_event_p99_ms": pct(latencies, 99),
        "detections_to_event_idle_p50_ms": pct(idle, 50),
        "detections_to_event_idle_p99_ms": pct(idle, 99),
    }


def pooled(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The service at its defaults, measured several times: figures from all runs' samples pooled, and the
    p50 latency of each run (this VM's speed drifts over minutes, so one run can read a few ms off)."""
    samples: dict[str, list[float]] = {}
    for r in runs:
        for path, values in r["samples"].items():
            samples.setdefault(path, []).extend(values)
    out = dict(runs[0])
    out.update(
        frames_streamed=sum(r["frames_streamed"] for r in runs),
        frames_under_load=sum(r["frames_under_load"] for r in runs),
        **figures(samples, [v for r in runs for v in r["latencies"]], [v for r in runs for v in r["idle_latencies"]]),
        runs=len(runs),
        detections_to_event_p50_ms_by_run=[r["detections_to_event_p50_ms"] for r in runs],
        get_map_p99_ms_by_run=[r["get_map_p99_ms"] for r in runs],
    )
    return out


def run(args: argparse.Namespace) -> dict[str, object]:
    frames = render_frames(20)
    # the service's own runs alternate with the baselines', so that a slow spell of the host hits all arms
    runs = [measure(args, frames, mapping_process=True)]
    plain = measure(args, frames, mapping_process=True, nice=0)
    if args.runs > 1:
        runs.append(measure(args, frames, mapping_process=True))
    base = measure(args, frames, mapping_process=False)
    runs += [measure(args, frames, mapping_process=True) for _ in range(args.runs - len(runs))]
    main = pooled(runs)
    samples, latencies = main.pop("samples"), main.pop("latencies")
    plain_latencies, base_latencies = plain.pop("latencies"), base.pop("latencies")
    for arm in (main, plain, base):  # raw samples go to the plot, not the JSON
        arm.pop("samples", None)
        arm.pop("idle_latencies")
    journal = journal_cost(frames)
    apply = apply_cost(frames)
    result: dict[str, object] = {
        "host": host(),
        "clients": args.clients,
        **main,
        "journal_ms_per_revision": journal["events_and_state"],
        "journal_events_only_ms": journal["events_only"],
        "export_state_ms": journal["export_state"],
        "state_bytes": journal["state_bytes"],
        # MapCore.apply_detections alone, in this process: what the mapping child spends of the latency
        "apply_ms_back_to_back": apply["back_to_back"],
        "apply_ms_at_10hz": apply["at_10hz"],
        "get_map_p99_over_healthz_p99": main["get_map_p99_ms"] / main["baseline_healthz_p99_ms"],
        # the same run with mapping in the HTTP process (mapping_process = false), as the baseline
        "in_process": base,
        "detections_to_event_p50_over_in_process": main["detections_to_event_p50_ms"]
        / base["detections_to_event_p50_ms"],
        # the same run with the child process at normal priority (mapping_nice = 0)
        "mapping_nice_setting": MapstoreSettings().mapping_nice,
        "at_nice_0": plain,
        "detections_to_event_p50_over_nice_0": main["detections_to_event_p50_ms"] / plain["detections_to_event_p50_ms"],
    }
    plot(
        samples,
        {"child process": latencies, "child process, nice 0": plain_latencies, "HTTP process": base_latencies},
        RESULTS / "mapstore.png",
    )
    return result


def plot(samples: dict[str, list[float]], latencies: dict[str, list[float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    names = [k for k in ("/map", "/objects", "/healthz") if samples.get(k)]
    axes[0].boxplot([samples[k] for k in names], showfliers=False)
    axes[0].set_xticks(range(1, len(names) + 1), names)
    axes[0].axhline(20, color="r", ls="--", label="target p99 GET /map 20 ms")
    axes[0].set_ylabel("ms")
    axes[0].set_title("HTTP latency, 100 objects, Detections at 10 Hz")
    axes[0].legend()
    for (name, values), colour in zip(latencies.items(), ("#3a7", "#e90", "#aaa"), strict=False):
        axes[1].hist(values, bins=40, color=colour, alpha=0.7, label=f"mapping in the {name}")
    axes[1].axvline(10, color="r", ls="--", label="target p50 10 ms")
    axes[1].set_xlabel("ms")
    axes[1].set_title("Detections -> MapEvent latency under HTTP load")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="duration of the measured phase")
    ap.add_argument("--clients", type=int, default=4, help="concurrent HTTP clients")
    ap.add_argument("--idle-seconds", type=float, default=6.0, help="streaming with no HTTP load first")
    ap.add_argument("--runs", type=int, default=3, help="runs of the service at its defaults (figures pooled)")
    ap.add_argument("--load", metavar="URL", help=argparse.SUPPRESS)  # the HTTP load process
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    if args.load:
        return load_process(args.load, args.seconds, args.clients, args.out)
    RESULTS.mkdir(parents=True, exist_ok=True)
    result = run(args)
    (RESULTS / "mapstore.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
