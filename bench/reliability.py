"""Reliability benchmark: the stack probed from outside as a third party would, on loopback (issue #35).

Run: .venv/bin/python bench/reliability.py [--soak-minutes 10] [--flood-s 60] [--only malformed,http_fuzz,...]
Writes bench/results/reliability.json and bench/results/reliability.png (RSS over the flood and the soak;
``--out`` names the JSON, the plot goes beside it). ``--only flood`` runs the flood part alone.

Every part starts real services (``python -m services ...``) over a real router on 127.0.0.1 and talks to
them only through raw Zenoh sessions and HTTP, never through their code:

- ``malformed``: a client puts hostile samples (empty, random bytes, msgpack of the wrong shape, a
  2^31-element array header, a truncated or NaN-posed message, one byte over the key's size limit) on
  8 keys. ``crashes`` counts services that died; ``uncounted`` is, per consumer that exports /metrics
  (perception, mapstore, planner), the samples sent on a key it subscribes to minus the growth of its
  ``timesight_bus_dropped_total`` there; ``map_intact`` compares the map before and after.
- ``http_fuzz``: schemathesis generates cases from each HTTP service's OpenAPI (the mapstore with its
  admin token, the planner in dev mode). ``server_errors`` counts 5xx answers; a streaming endpoint is
  read for up to a second and ``broken_streams`` counts 200 streams cut by the server.
- ``flood``: a fresh map store receives maximal valid Detections (shared/limits.py: 512 entities with
  256 points each and camera-size masks) as fast as one publisher sends them, for ``--flood-s``.
  ``max_rss_mb`` is the map store's RSS (HTTP process + mapping process), against ``idle_rss_mb`` measured
  just before (``rss_ratio``); ``mapping_stall_s`` the longest time its frames_applied stood still while
  frames were sent; ``admin_reset_s`` the time POST /admin/reset took in the middle of the flood.
- ``kill9``: SIGKILL of the map store while Detections stream in at 20 Hz; ``acknowledged_revision`` is
  the last MapEvent seen on Zenoh (published after it was journalled), ``restored_revision`` the
  revision after restart, ``lost_objects`` acknowledged objects missing from the restored map.
- ``router_restart_reconnect_s``: the router is killed and started again on its port; seconds from the
  new router's port opening until the map store is ready again and a fresh Detections reaches its map.
- ``soak``: the whole stack (simulator at its 10 Hz camera, perception, mapstore, planner) for
  ``--soak-minutes``, with a task posted whenever the last one ended. ``rss_growth_mb`` per service is
  the mean RSS of the last fifth of the run minus that of the first fifth after a minute's warm-up;
  ``queue_max`` the most Detections the map store had received but neither applied nor dropped.
- ``auth``: every mutating endpoint of a planner with a token and of the map store, called without a
  token, with a wrong one and with malformed Authorization headers; ``unauthenticated_mutations_accepted``
  counts answers below 400; ``open_bind_started`` is 1 if a planner bound to 0.0.0.0 without a token
  started at all.

Targets (issue #35): 0 crashes, uncounted, server errors, broken streams, accepted unauthenticated
mutations and lost objects; flood max RSS <= 600 MB and stall <= 1 s; reconnect <= 5 s; soak growth
<= 20 MB per service. Service logs go to a temporary folder (printed).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import httpx
import msgspec
import numpy as np
import psutil
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.mapstore.synthetic import Box, Renderer, look_at  # noqa: E402
from services.supervisor import Child, Supervisor, free_port, wait_for_port  # noqa: E402
from shared.bus import Bus  # noqa: E402
from shared.config import CommonSettings, ZenohSettings  # noqa: E402
from shared.limits import MAX_ENTITIES, MAX_POINTS  # noqa: E402
from shared.messages import Detections, MapEvent, RobotState  # noqa: E402
from shared.topics import (  # noqa: E402
    ACTION_CANCEL,
    ACTION_FEEDBACK,
    ACTION_GOAL,
    ACTION_RESULT,
    DETECTIONS,
    MAP_EVENTS,
    RGBD,
    STATE,
    Topic,
)

RESULTS = ROOT / "bench" / "results"
ROBOT = "r1"
ADMIN_TOKEN = "bench-admin-5c1e9a"
API_TOKEN = "bench-api-77b20d"
MB = 1024 * 1024
TABLE = Box("table", "table", (1.5, 1.5, 0.375), (1.0, 0.7, 0.75), "brown")
OBJECTS = [Box(f"o{i}", label, (1.1 + 0.2 * i, 1.4, 0.8), (0.07, 0.07, 0.1), "blue")
           for i, label in enumerate(("bottle", "cup", "bowl", "book", "apple"))]  # fmt: skip
# key -> the services whose /metrics count what they drop on it
CONSUMERS: dict[str, list[str]] = {
    RGBD.suffix: ["perception"],
    STATE.suffix: ["mapstore", "planner"],
    DETECTIONS.suffix: ["mapstore", "planner"],
    MAP_EVENTS.suffix: ["planner"],
    ACTION_RESULT.suffix: ["planner"],
    ACTION_FEEDBACK.suffix: ["planner"],
    ACTION_GOAL.suffix: [],  # the simulator: alive is what is checked
    ACTION_CANCEL.suffix: [],
}
HOSTILE_TOPICS: list[Topic[Any]] = [RGBD, STATE, DETECTIONS, MAP_EVENTS, ACTION_RESULT, ACTION_FEEDBACK,
                                    ACTION_GOAL, ACTION_CANCEL]  # fmt: skip


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)


# ------------------------------------------------------------------------------------------- processes


def rss_mb(child: Child) -> float:
    """Resident memory of a service: its process and every process it started (the mapping process)."""
    try:
        proc = psutil.Process(child.popen.pid)
        procs = [proc, *proc.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0.0
    total = 0
    for p in procs:
        with suppress(psutil.NoSuchProcess):
            total += p.memory_info().rss
    return total / MB


def wait_http(url: str, timeout_s: float, child: Child) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not child.alive():
            raise RuntimeError(f"{child.name} exited:\n{child.tail()}")
        try:
            if httpx.get(url, timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"{url} not ready after {timeout_s} s:\n{child.tail()}")


class Stack:
    """Services under one Supervisor on one router; ``start_*`` return their base URL."""

    def __init__(self, sup: Supervisor, log_dir: Path) -> None:
        self.sup = sup
        self.log_dir = log_dir
        self.router_port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.router_port}"
        self.children: dict[str, Child] = {}
        self.urls: dict[str, str] = {}
        self.start_router()

    def start_router(self) -> None:
        self.children["router"] = self.sup.start("router", ["router", "--listen", self.endpoint])
        if not wait_for_port(self.router_port, 60):
            raise RuntimeError(f"router did not start:\n{self.children['router'].tail()}")

    def start(self, name: str, args: list[str], ready: str | None) -> str:
        port = free_port()
        self.children[name] = self.sup.start(name, [*args, "--connect", self.endpoint, "--port", str(port)])
        url = f"http://127.0.0.1:{port}"
        self.urls[name] = url
        if ready:
            wait_http(url + ready, 120, self.children[name])
        return url

    def mapstore(self, name: str = "mapstore", db: str = "map.sqlite") -> str:
        self.sup.env["TIMESIGHT_MAPSTORE__ADMIN_TOKEN"] = ADMIN_TOKEN
        return self.start(name, ["mapstore", "--database", str(self.log_dir / db)], "/readyz")

    def planner(self, name: str = "planner", token: str = "") -> str:
        self.sup.env["TIMESIGHT_PLANNER__TOKEN"] = token
        url = self.start(name, ["planner", "--map-url", self.urls["mapstore"], "--world", "apartment",
                                "--database", str(self.log_dir / f"{name}.sqlite3")], "/healthz")  # fmt: skip
        self.sup.env["TIMESIGHT_PLANNER__TOKEN"] = ""
        return url

    def perception(self) -> str:
        port = free_port()
        self.sup.env.update({"TIMESIGHT_PERCEPTION__METRICS_PORT": str(port)})
        self.children["perception"] = self.sup.start("perception", ["perception", "--connect", self.endpoint])
        url = f"http://127.0.0.1:{port}"
        self.urls["perception"] = url
        wait_http(url + "/metrics", 120, self.children["perception"])
        return url

    def client(self) -> Bus:
        return Bus.open(CommonSettings(robot=ROBOT, zenoh=ZenohSettings(mode="client", connect=[self.endpoint])))

    def dead(self) -> list[str]:
        return [name for name, c in self.children.items() if not c.alive()]


@contextmanager
def stack(log_dir: Path, name: str) -> Iterator[Stack]:
    folder = log_dir / name
    with Supervisor(folder, env={"TIMESIGHT_ROBOT": ROBOT}) as sup:
        yield Stack(sup, folder)


def dropped(url: str) -> dict[str, float]:
    """``timesight_bus_dropped_total`` of one service by key suffix, every cause but ``overwritten`` (a valid
    sample a newer one replaced: malformed ones are counted as such before they are queued)."""
    out: dict[str, float] = {}
    text = httpx.get(url + "/metrics", timeout=10, follow_redirects=True).text
    for line in text.splitlines():
        if line.startswith("timesight_bus_dropped_total{") and 'cause="overwritten"' not in line:
            labels, value = line.rsplit(" ", 1)
            key = labels.split('key="', 1)[1].split('"', 1)[0]
            out[key] = out.get(key, 0.0) + float(value)
    return out


def health(url: str) -> dict[str, Any]:
    result: dict[str, Any] = httpx.get(url + "/healthz", timeout=10).json()
    return result


# ------------------------------------------------------------------------------------------- messages


def scene_frames(n: int, seed: int = 1) -> list[Detections]:
    """Detections of a table with five objects seen from a camera that sways a little."""
    renderer = Renderer()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        T = look_at((0.3 + 0.03 * (i % 7), 0.3, 1.4), (1.45, 1.45, 0.7))
        out.append(renderer.render([TABLE, *OBJECTS], T, rng, seq=i, stamp_ns=time.time_ns()))
    return out


def maximal(frame: Detections) -> Detections:
    """``frame`` grown to the limits: MAX_ENTITIES entities, each with MAX_POINTS points (still valid)."""
    entities = []
    for i in range(MAX_ENTITIES):
        e = frame.entities[i % len(frame.entities)]
        points = np.frombuffer(e.points, dtype=np.float32).reshape(-1, 3) if e.points else np.zeros((1, 3))
        grown = np.resize(points, (MAX_POINTS, 3)).astype(np.float32)
        entities.append(msgspec.structs.replace(e, index=i, points=grown.tobytes()))
    return msgspec.structs.replace(frame, entities=entities, relations=[])


def hostile_payloads(topic: Topic[Any], rng: np.random.Generator) -> list[bytes]:
    """Samples no consumer of ``topic`` can use, each of another kind of wrongness."""
    state = RobotState(robot=ROBOT, stamp_ns=1, T_map_base=[1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])
    good = msgspec.msgpack.encode(state)
    nan_pose = good.replace(msgspec.msgpack.encode(1.0), msgspec.msgpack.encode(float("nan")), 1)
    wrong_type = good if topic is not STATE else msgspec.msgpack.encode({"robot": ROBOT, "stamp_ns": "soon"})
    return [
        b"",
        rng.bytes(64),
        msgspec.msgpack.encode("a string, not a message"),
        msgspec.msgpack.encode({"robot": ROBOT}),  # fields missing
        wrong_type,  # another message type, or a field of the wrong type
        b"\xdd\x7f\xff\xff\xff",  # an array header announcing 2^31 items, and no items
        b"\xdf\x7f\xff\xff\xff",  # the same for a map
        good[: len(good) // 2],  # truncated
        nan_pose if topic is STATE else good[:-3],
        bytes(topic.max_bytes + 1),  # one byte over the key's size limit
    ]


# ------------------------------------------------------------------------------------------- parts


def run_malformed(s: Stack, rounds: int) -> dict[str, Any]:
    """Hostile samples on 8 keys; every consumer must count each one and stay up with its map intact."""
    metrics_urls = {name: s.urls[name] for name in ("perception", "mapstore", "planner")}
    before = {name: dropped(url) for name, url in metrics_urls.items()}
    map_before = httpx.get(s.urls["mapstore"] + "/map", timeout=10).json()
    rng = np.random.default_rng(35)
    sent: dict[str, int] = {}
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([s.endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg) as raw:
        for r in range(rounds):
            for topic in HOSTILE_TOPICS:
                key = topic.key(ROBOT)
                for payload in hostile_payloads(topic, rng):
                    # the right encoding, so that every consumer tries to decode it
                    raw.put(key, payload, encoding=zenoh.Encoding(topic.type.encoding()),
                            congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
                    sent[topic.suffix] = sent.get(topic.suffix, 0) + 1
                    time.sleep(0.005)  # a steady stream, not a burst the consumers' queues would shed
            say(f"malformed: round {r + 1}/{rounds}, {sum(sent.values())} samples sent")
    uncounted: dict[str, int] = {}
    deadline = time.monotonic() + 30
    while True:  # until every consumer has counted what it was sent, or 30 s
        after = {name: dropped(url) for name, url in metrics_urls.items()}
        uncounted = {}
        for key, consumers in CONSUMERS.items():
            for name in consumers:
                seen = after[name].get(key, 0.0) - before[name].get(key, 0.0)
                missing = int(sent.get(key, 0) - seen)
                if missing > 0:
                    uncounted[f"{name}:{key}"] = missing
        if not uncounted or time.monotonic() > deadline:
            break
        time.sleep(1.0)
    map_after = httpx.get(s.urls["mapstore"] + "/map", timeout=10).json()
    return {
        "samples": sum(sent.values()),
        "keys": len(sent),
        "crashes": len(s.dead()),
        "dead": s.dead(),
        "uncounted": sum(uncounted.values()),
        "uncounted_by_consumer": uncounted,
        "map_intact": map_after["revision"] == map_before["revision"]
        and len(map_after["objects"]) == len(map_before["objects"]),
    }


def run_http_fuzz(s: Stack, examples: int) -> dict[str, Any]:
    """schemathesis cases from each service's OpenAPI; SSE answers are read for up to a second."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings

    counts = {"requests": 0, "server_errors": 0, "broken_streams": 0}
    failures: list[str] = []

    def fuzz(op: Any, url: str, auth: dict[str, str]) -> None:
        streaming = op.path.endswith("events")

        @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck),
                  derandomize=True, database=None)  # fmt: skip
        @given(case=op.as_strategy())
        def check(case: Any) -> None:
            counts["requests"] += 1
            headers = {**(case.headers or {}), **auth}
            if streaming:
                status, broken = read_stream(url + case.formatted_path, case.query or {}, headers)
                counts["broken_streams"] += broken
                if broken:
                    failures.append(f"{case.method} {case.formatted_path}: stream cut after 200")
            else:
                status = case.call(base_url=url, headers=headers, timeout=10).status_code
            if status >= 500:
                counts["server_errors"] += 1
                failures.append(f"{case.method} {case.formatted_path}: {status}")

        check()

    targets = {"mapstore": {"Authorization": f"Bearer {ADMIN_TOKEN}"}, "planner": {}}
    for name, auth in targets.items():
        url = s.urls[name]
        for result in schemathesis.openapi.from_url(url + "/openapi.json").get_all_operations():
            op = result.ok()
            fuzz(op, url, auth)
            say(f"http_fuzz: {name} {op.method.upper()} {op.path}: {counts['requests']} requests so far")
    # What a generator misses (issue #35): resume points that pass isdigit() or overflow, on a real task too.
    task = httpx.post(s.urls["planner"] + "/tasks", json={"instruction": "bring me the bottle"}, timeout=30)
    streams = [s.urls["mapstore"] + "/events", f"{s.urls['planner']}/tasks/{task.json().get('id', 'none')}/events"]
    for url in streams:
        for params, headers in HOSTILE_RESUMES:
            status, broken = read_stream(url, params, {k: v.encode("latin-1") for k, v in headers.items()})
            counts["requests"] += 1
            counts["broken_streams"] += broken
            counts["server_errors"] += status >= 500
            if broken or status >= 500 or status < 400:
                failures.append(f"GET {url} {params} {headers}: {status}{' (cut)' if broken else ''}")
    return {**counts, "failures": failures[:20], "crashes": len(s.dead())}


HOSTILE_RESUMES: list[tuple[dict[str, Any], dict[str, str]]] = [
    ({}, {"Last-Event-ID": "abc"}),
    ({}, {"Last-Event-ID": "\u00b2"}),  # "²": isdigit() is true, int() fails
    ({"since": 10**30, "after": 10**30}, {}),  # past SQLite's integers
    ({}, {"Last-Event-ID": "9" * 40}),
]


def read_stream(url: str, params: dict[str, Any], headers: dict[str, Any]) -> tuple[int, int]:
    """(status, 1 if a 200 event stream was cut by the server within its first second, else 0)."""
    try:
        with httpx.stream("GET", url, params=params, headers=headers, timeout=httpx.Timeout(10, read=1.0)) as r:
            if r.status_code != 200:
                r.read()
                return r.status_code, 0
            try:
                for _ in r.iter_raw():
                    pass
            except httpx.ReadTimeout:
                return 200, 0  # still streaming: fine
            except (httpx.RemoteProtocolError, httpx.ReadError):
                return 200, 1
            return 200, 0
    except (httpx.InvalidURL, UnicodeEncodeError, httpx.LocalProtocolError):
        return 400, 0  # a case the client itself cannot send


def run_flood(s: Stack, seconds: float, samples: list[tuple[float, float]]) -> dict[str, Any]:
    """Maximal valid Detections as fast as one publisher sends them; RSS, stalls, an admin reset."""
    ms = s.children["mapstore"]
    url = s.urls["mapstore"]
    frames = [maximal(f) for f in scene_frames(8, seed=2)]
    payload_mb = len(msgspec.msgpack.encode(frames[0])) / MB
    idle = rss_mb(ms)
    stop = threading.Event()
    sent = [0]

    def publish() -> None:
        with s.client() as bus:
            pub = bus.publisher(DETECTIONS)
            i = 0
            while not stop.is_set():
                pub.put(msgspec.structs.replace(frames[i % len(frames)], seq=i, stamp_ns=time.time_ns()))
                i += 1
                sent[0] = i

    publisher = threading.Thread(target=publish, name="flood", daemon=True)
    t0 = time.monotonic()
    publisher.start()
    max_rss, stall, last_applied, last_change = idle, 0.0, health(url)["frames_applied"], time.monotonic()
    reset_s: float | None = None
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        if reset_s is None and now - t0 > seconds / 2:
            r = httpx.post(url + "/admin/reset", headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}, timeout=30)
            reset_s = time.monotonic() - now
            assert r.status_code == 200, r.text
        applied = health(url)["frames_applied"]
        now = time.monotonic()
        if applied != last_applied:
            last_applied, last_change = applied, now
        elif sent[0] > 0:
            stall = max(stall, now - last_change)
        rss = rss_mb(ms)
        max_rss = max(max_rss, rss)
        samples.append((now - t0, rss))
        time.sleep(0.25)
    stop.set()
    publisher.join(30)
    applied_total = health(url)["frames_applied"]
    counts = mapping_counts(url)
    say(f"flood: {sent[0]} Detections of {payload_mb:.1f} MB sent, {applied_total} applied, "
        f"{counts['overwritten']:.0f} overwritten in the queue, max RSS {max_rss:.0f} MB")  # fmt: skip
    return {
        "seconds": seconds,
        "payload_mb": round(payload_mb, 2),
        "entities_per_message": MAX_ENTITIES,
        "points_per_entity": MAX_POINTS,
        "sent": sent[0],
        "frames_applied": applied_total,
        "overwritten": int(counts["overwritten"]),
        "entities_over_frame_cap": int(counts["over_frame_cap"]),
        "idle_rss_mb": round(idle, 1),
        "max_rss_mb": round(max_rss, 1),
        "rss_ratio": round(max_rss / idle, 2),
        "mapping_stall_s": round(stall, 2),
        "admin_reset_s": None if reset_s is None else round(reset_s, 3),
        "crashes": len(s.dead()),
    }


def mapping_counts(url: str) -> dict[str, float]:
    """Detections a newer one pushed out of the map store's queue, and entities beyond its per-frame cap."""
    out = {"overwritten": 0.0, "over_frame_cap": 0.0}
    for line in httpx.get(url + "/metrics", timeout=10, follow_redirects=True).text.splitlines():
        overwritten = 'cause="overwritten"' in line and DETECTIONS.suffix in line
        if line.startswith("timesight_bus_dropped_total{") and overwritten:
            out["overwritten"] += float(line.rsplit(" ", 1)[1])
        elif line.startswith("timesight_map_entities_over_frame_cap "):
            out["over_frame_cap"] = float(line.rsplit(" ", 1)[1])
    return out


def run_kill9(s: Stack) -> dict[str, Any]:
    """SIGKILL of the mapping map store; the acknowledged revision and objects must come back."""
    objects: dict[str, bool] = {}
    acknowledged = [0]
    lock = threading.Lock()

    def on_event(e: MapEvent) -> None:
        with lock:
            acknowledged[0] = max(acknowledged[0], e.revision)
            if isinstance(e.payload, msgspec.Struct) and e.kind.startswith("object_"):
                oid = e.payload.id  # type: ignore[attr-defined]
                objects[oid] = e.kind != "object_removed"

    frames = scene_frames(20, seed=3)
    with s.client() as bus:
        bus.subscribe(MAP_EVENTS, on_event)
        pub = bus.publisher(DETECTIONS)
        pub.wait_matched(10)
        for i in range(121):  # 6 s at 20 Hz, then the kill: objects confirmed and still updating
            pub.put(msgspec.structs.replace(frames[i % len(frames)], seq=i, stamp_ns=time.time_ns()))
            time.sleep(0.05)
        s.sup.stop(s.children["mapstore"], kill=True)
        time.sleep(0.5)
        with lock:
            acked_revision = acknowledged[0]
            acked_objects = {oid for oid, alive in objects.items() if alive}
    snapshot = httpx.get(s.mapstore() + "/map", timeout=10).json()  # the same database, a new process
    present = {o["id"] for o in snapshot["objects"]}
    lost = sorted(acked_objects - present)
    say(f"kill9: acknowledged revision {acked_revision}, restored {snapshot['revision']}, lost {len(lost)}")
    return {
        "acknowledged_revision": acked_revision,
        "restored_revision": snapshot["revision"],
        "acknowledged_objects": len(acked_objects),
        "lost_objects": len(lost),
    }


def run_router_restart(s: Stack) -> float:
    """Seconds from a restarted router's port opening until the map store is ready and maps again."""
    url = s.urls["mapstore"]
    frames = scene_frames(20, seed=4)  # rendered before the clock starts (a frame takes a fraction of a second)
    s.sup.stop(s.children["router"], kill=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and httpx.get(url + "/readyz", timeout=5).status_code == 200:
        time.sleep(0.1)  # until the map store notices the router is gone
    say("router restart: the map store saw the router go; starting it again")
    s.start_router()
    t0 = time.monotonic()
    while httpx.get(url + "/readyz", timeout=5).status_code != 200:
        if time.monotonic() - t0 > 60:
            raise RuntimeError("the map store did not reconnect within 60 s")
        time.sleep(0.05)
    say(f"router restart: the map store is ready again after {time.monotonic() - t0:.2f} s")
    before = health(url)["frames_applied"]
    with s.client() as bus:
        pub = bus.publisher(DETECTIONS)
        for i in range(300):
            pub.put(msgspec.structs.replace(frames[i % len(frames)], seq=i, stamp_ns=time.time_ns()))
            if health(url)["frames_applied"] > before:
                break
            time.sleep(0.1)
    reconnect = time.monotonic() - t0
    if health(url)["frames_applied"] <= before:
        raise RuntimeError("no Detections reached the map after the router restart")
    say(f"router restart: ready and mapping again {reconnect:.2f} s after the router's port opened")
    return round(reconnect, 2)


def run_soak(s: Stack, minutes: float, samples: dict[str, list[tuple[float, float]]]) -> dict[str, Any]:
    """The whole stack for ``minutes``: RSS per service, the map store's queue, a task at a time."""
    map_url, planner_url = s.urls["mapstore"], s.urls["planner"]
    names = ["sim", "perception", "mapstore", "planner", "router"]
    t0 = time.monotonic()
    queue_max, tasks, task_id = 0.0, 0, None
    http = httpx.Client(timeout=30)
    next_report = 60.0
    while (elapsed := time.monotonic() - t0) < minutes * 60:
        for n in names:
            samples.setdefault(n, []).append((elapsed, rss_mb(s.children[n])))
        queue_max = max(queue_max, pending(http, map_url))
        if task_id is None or http.get(f"{planner_url}/tasks/{task_id}").json()["state"] in TERMINAL_STATES:
            r = http.post(f"{planner_url}/tasks", json={"instruction": "bring me the blue bottle from the kitchen"})
            task_id = r.json()["id"] if r.status_code == 202 else None
            tasks += r.status_code == 202
        if s.dead():
            break
        if elapsed >= next_report:
            say(
                f"soak: {elapsed / 60:.1f}/{minutes} min, "
                + ", ".join(f"{n} {samples[n][-1][1]:.0f} MB" for n in names)
            )
            next_report += 60.0
        time.sleep(2.0)
    http.close()
    growth = {}
    for n in names:
        warm = [(t, v) for t, v in samples[n] if t >= min(60.0, minutes * 60 / 5)]
        fifth = max(1, len(warm) // 5)
        growth[n] = round(float(np.mean([v for _, v in warm[-fifth:]]) - np.mean([v for _, v in warm[:fifth]])), 1)
    frames = health(map_url)["frames_applied"]
    say(f"soak: RSS growth {growth}, queue max {queue_max:.0f}, {tasks} tasks, {frames} frames mapped")
    return {"minutes": round((time.monotonic() - t0) / 60, 2), "rss_growth_mb": growth, "queue_max": int(queue_max),
            "tasks_posted": tasks, "frames_applied": frames, "crashes": len(s.dead()), "dead": s.dead()}  # fmt: skip


TERMINAL_STATES = {"succeeded", "failed", "cancelled", "needs_clarification"}


def pending(http: httpx.Client, map_url: str) -> float:
    """Detections the map store has received and neither applied nor dropped (its mapping queue)."""
    text = http.get(map_url + "/metrics").text
    received = dropped_n = 0.0
    for line in text.splitlines():
        if f'key="{DETECTIONS.suffix}"' in line:
            value = float(line.rsplit(" ", 1)[1])
            if line.startswith("timesight_bus_received_total"):
                received += value
            elif line.startswith("timesight_bus_dropped_total"):
                dropped_n += value
    return max(0.0, received - dropped_n - health(map_url)["frames_applied"])


def run_auth(s: Stack) -> dict[str, Any]:
    """Mutations without a valid token, in every shape a client might send; none may be accepted."""
    planner, ms = s.urls["guarded"], s.urls["mapstore"]
    variants: list[dict[str, str]] = [
        {},
        {"Authorization": "Bearer wrong"},
        {"Authorization": "Bearer"},
        {"Authorization": f"Basic {API_TOKEN}"},
        {"Authorization": API_TOKEN},
        {"Authorization": f"Bearer {API_TOKEN[:-1]}"},
        {"Authorization": f"Bearer {API_TOKEN}x"},
        {"Authorization": f"Bearer {ADMIN_TOKEN}"},  # the other service's token
        {"X-Api-Token": API_TOKEN},
    ]
    calls: list[tuple[str, str, dict[str, Any] | None]] = [
        ("POST", f"{planner}/tasks", {"instruction": "bring me the blue bottle"}),
        ("POST", f"{planner}/tasks/any/cancel", None),
        ("POST", f"{planner}/tasks/any/answer", {"answer": "the red one"}),
        ("POST", f"{ms}/admin/reset", None),
        ("POST", f"{ms}/admin/world?world=office", None),
        ("DELETE", f"{ms}/objects/any", None),
    ]
    accepted, tried = 0, 0
    for method, url, body in calls:
        for headers in variants:
            if url.startswith(ms) and headers.get("Authorization") == f"Bearer {ADMIN_TOKEN}":
                continue  # that one is the map store's real token
            r = httpx.request(method, url, json=body, headers=headers, timeout=30)
            tried += 1
            accepted += r.status_code < 400
    tasks = httpx.get(f"{planner}/tasks", timeout=10).json()["tasks"]
    out = subprocess.run(
        [sys.executable, "-m", "services", "planner", "--host", "0.0.0.0", "--port", str(free_port())],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
        env={k: v for k, v in os.environ.items() if not k.startswith("TIMESIGHT_")},
    )  # fmt: skip
    say(f"auth: {accepted} of {tried} unauthenticated mutations accepted; open bind exit {out.returncode}")
    return {"requests": tried, "unauthenticated_mutations_accepted": accepted + len(tasks),
            "open_bind_started": int(out.returncode != 2), "open_bind_message": out.stderr.strip()[-200:]}  # fmt: skip


# ------------------------------------------------------------------------------------------- run


def run(args: argparse.Namespace, log_dir: Path) -> dict[str, Any]:
    result: dict[str, Any] = {"host": os.uname().nodename, "cpus": os.cpu_count()}
    parts = set(args.only.split(",")) if args.only else set(PARTS)
    flood_rss: list[tuple[float, float]] = []
    soak_rss: dict[str, list[tuple[float, float]]] = {}
    t_start = time.monotonic()
    if parts & {"malformed", "http_fuzz", "auth"}:
        with stack(log_dir, "probe") as s:
            s.mapstore()
            s.planner()
            s.planner("guarded", token=API_TOKEN)
            s.perception()
            # the goal and cancel keys' consumer; one frame a second keeps perception nearly idle
            s.children["sim"] = s.sup.start("sim", ["sim", "--connect", s.endpoint, "--world", "apartment",
                                                    "--frame-rate", "1"])  # fmt: skip
            if "malformed" in parts:
                result["malformed"] = run_malformed(s, args.malformed_rounds)
            if "auth" in parts:
                result["auth"] = run_auth(s)
            if "http_fuzz" in parts:
                result["http_fuzz"] = run_http_fuzz(s, args.fuzz_examples)
    if "flood" in parts:
        with stack(log_dir, "flood") as s:
            s.mapstore()
            result["flood"] = run_flood(s, args.flood_s, flood_rss)
    if "kill9" in parts or "router_restart" in parts:
        with stack(log_dir, "restarts") as s:
            s.mapstore()
            if "kill9" in parts:
                result["kill9"] = run_kill9(s)
            if "router_restart" in parts:
                result["router_restart_reconnect_s"] = run_router_restart(s)
    if "soak" in parts:
        with stack(log_dir, "soak") as s:
            s.sup.env.update({"TIMESIGHT_SIM__CAMERA__WIDTH": "320", "TIMESIGHT_SIM__CAMERA__HEIGHT": "240",
                              "TIMESIGHT_SIM__CAMERA__FX": "262.5", "TIMESIGHT_SIM__CAMERA__FY": "262.5"})  # fmt: skip
            s.children["sim"] = s.sup.start("sim", ["sim", "--connect", s.endpoint, "--world", "apartment"])
            s.perception()
            s.mapstore()
            s.planner()
            result["soak"] = run_soak(s, args.soak_minutes, soak_rss)
    result["wall_s"] = round(time.monotonic() - t_start, 1)
    result["targets"] = verdict(result)
    plot(flood_rss, soak_rss, args.out.with_suffix(".png"))
    return result


PARTS = ("malformed", "http_fuzz", "flood", "kill9", "router_restart", "soak", "auth")
TARGETS: dict[str, tuple[Callable[[dict[str, Any]], Any], str]] = {
    "malformed.crashes": (lambda r: r["malformed"]["crashes"], "== 0"),
    "malformed.uncounted": (lambda r: r["malformed"]["uncounted"], "== 0"),
    "http_fuzz.requests": (lambda r: r["http_fuzz"]["requests"], ">= 500"),
    "http_fuzz.server_errors": (lambda r: r["http_fuzz"]["server_errors"], "== 0"),
    "http_fuzz.broken_streams": (lambda r: r["http_fuzz"]["broken_streams"], "== 0"),
    "auth.unauthenticated_mutations_accepted": (lambda r: r["auth"]["unauthenticated_mutations_accepted"], "== 0"),
    "kill9.lost_objects": (lambda r: r["kill9"]["lost_objects"], "== 0"),
    "flood.max_rss_mb": (lambda r: r["flood"]["max_rss_mb"], "<= 600"),
    "flood.mapping_stall_s": (lambda r: r["flood"]["mapping_stall_s"], "<= 1"),
    "router_restart_reconnect_s": (lambda r: r["router_restart_reconnect_s"], "<= 5"),
    "soak.rss_growth_mb": (lambda r: max(r["soak"]["rss_growth_mb"].values()), "<= 20"),
}


def verdict(result: dict[str, Any]) -> dict[str, Any]:
    """Each issue #35 target: the measured figure and whether it is met (parts not run are left out)."""
    out: dict[str, Any] = {}
    for name, (get, bound) in TARGETS.items():
        try:
            value = get(result)
        except KeyError:
            continue
        op, limit = bound.split()
        met = {"==": value == float(limit), "<=": value <= float(limit), ">=": value >= float(limit)}[op]
        out[name] = {"value": value, "target": bound, "met": bool(met)}
    return out


def plot(flood: list[tuple[float, float]], soak: dict[str, list[tuple[float, float]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    if flood:
        a.plot([t for t, _ in flood], [v for _, v in flood], color="tab:red")
        a.axhline(600, color="grey", linestyle="--", label="target 600 MB")
        a.legend()
    a.set(title="flood of maximal Detections: map store RSS", xlabel="s", ylabel="MB")
    for name, values in soak.items():
        b.plot([t / 60 for t, _ in values], [v for _, v in values], label=name)
    b.set(title="soak: RSS per service", xlabel="min", ylabel="MB")
    if soak:
        b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(result: dict[str, Any]) -> None:
    print("\ntarget                                     measured   target   met")
    for name, t in result["targets"].items():
        print(f"{name:42s} {t['value']!s:>9s}   {t['target']:7s}  {'yes' if t['met'] else 'NO'}")
    print(f"whole run: {result['wall_s']:.0f} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--soak-minutes", type=float, default=10.0)
    parser.add_argument("--flood-s", type=float, default=60.0)
    parser.add_argument("--malformed-rounds", type=int, default=10, help="each round: 10 kinds on 8 keys")
    parser.add_argument("--fuzz-examples", type=int, default=50, help="schemathesis cases per operation")
    parser.add_argument("--only", help=f"comma-separated parts of {', '.join(PARTS)}")
    parser.add_argument("--out", type=Path, default=RESULTS / "reliability.json")
    args = parser.parse_args()
    log_dir = Path(tempfile.mkdtemp(prefix="timesight-reliability-"))
    say(f"service logs in {log_dir}")
    previous = signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        result = run(args, log_dir)
    finally:
        signal.signal(signal.SIGTERM, previous)
    result["settings"] = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    report(result)
    say(f"wrote {args.out} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
