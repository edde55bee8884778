"""The map store in a subprocess: Detections over a real router in, HTTP, SSE and Zenoh out, crashes survived."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from services.mapstore.synthetic import Box, Renderer, look_at
from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.messages import Detections, MapEvent
from shared.topics import DETECTIONS, MAP_EVENTS, MAP_QUERY
from tests.conftest import free_port

pytestmark = pytest.mark.integration

TOKEN = "s3cret"
# Apartment kitchen furniture and a bottle on it (world frame of services/robotsim/worlds/apartment).
TABLE = Box("table", "table", (1.5, 1.5, 0.375), (1.0, 0.7, 0.75), "brown")
BOTTLE = Box("bottle", "bottle", (1.4, 1.4, 0.87), (0.08, 0.08, 0.24), "blue")
EYE = (0.2, 0.2, 1.4)


class MapstoreProc:
    def __init__(
        self, spawn: object, router: str, db: Path, env: dict[str, str] | None = None, world: str = "apartment"
    ) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        args = [
            "mapstore",
            "--connect",
            router,
            "--world",
            world,
            "--database",
            str(db),
            "--port",
            str(self.port),
        ]
        self.proc = spawn(args, {"TIMESIGHT_MAPSTORE__ADMIN_TOKEN": TOKEN, **(env or {})})  # type: ignore[operator]

    def wait_ready(self, timeout_s: float = 30) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            assert self.proc.popen.poll() is None, self.proc.log()
            try:
                if httpx.get(self.url + "/readyz", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise TimeoutError(self.proc.log())

    def get(self, path: str, **kw: object) -> httpx.Response:
        return httpx.get(self.url + path, timeout=5, **kw)  # type: ignore[arg-type]


def frames(n: int, boxes: list[Box], start_seq: int = 0) -> Iterator[Detections]:
    renderer = Renderer()
    rng = np.random.default_rng(1)
    for i in range(n):
        eye = (EYE[0] + 0.02 * (i % 5), EYE[1], EYE[2])
        T = look_at(eye, (1.45, 1.45, 0.7))
        yield renderer.render(boxes, T, rng, seq=start_seq + i, stamp_ns=time.time_ns(),
                              relations=[("bottle", "on", "table", 0.9)])  # fmt: skip


def client(router: str) -> Bus:
    return Bus.open(CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router])))


def wait_for(predicate: object, timeout_s: float = 20) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.05)
    raise TimeoutError("condition not met")


@pytest.fixture
def mapstore(router: str, spawn: object, tmp_path: Path) -> MapstoreProc:
    ms = MapstoreProc(spawn, router, tmp_path / "map.sqlite")
    ms.wait_ready()
    return ms


def feed(router: str, ms: MapstoreProc, n: int = 8) -> list[MapEvent]:
    """Publish n frames of the kitchen table scene; returns the MapEvents seen on Zenoh."""
    seen: list[MapEvent] = []
    with client(router) as bus:
        bus.subscribe(MAP_EVENTS, seen.append)
        time.sleep(0.3)
        pub = bus.publisher(DETECTIONS)
        for det in frames(n, [TABLE, BOTTLE]):
            pub.put(det)
            time.sleep(0.05)
        wait_for(lambda: len(ms.get("/objects").json()) == 2)
        time.sleep(0.3)
    return seen


def test_detections_become_a_map_served_over_http_and_zenoh(router: str, mapstore: MapstoreProc) -> None:
    events = feed(router, mapstore)
    objects = mapstore.get("/objects").json()
    by_label = {o["label"]: o for o in objects}
    assert set(by_label) == {"table", "bottle"}
    np.testing.assert_allclose(by_label["bottle"]["position"], BOTTLE.centre, atol=0.05)
    assert by_label["bottle"]["room"] == "kitchen"
    snap = mapstore.get("/map").json()
    assert snap["revision"] >= len(events) > 0
    assert [e.revision for e in events] == sorted(e.revision for e in events)
    assert {"object_added"} <= {e.kind for e in events}
    bottle_id = by_label["bottle"]["id"]
    assert mapstore.get(f"/objects/{bottle_id}").json()["label"] == "bottle"
    assert [o["label"] for o in mapstore.get("/objects", params={"label": "bottle"}).json()] == ["bottle"]
    assert mapstore.get("/objects", params={"attribute": "colour:blue"}).json()[0]["id"] == bottle_id
    assert mapstore.get("/objects", params={"near": "1.4,1.4,0.2", "label": "bottle"}).json()[0]["id"] == bottle_id
    assert mapstore.get("/objects", params={"room": "bedroom"}).json() == []
    assert bottle_id in mapstore.get("/map", params={"format": "prompt"}).text
    rels = mapstore.get("/relations", params={"subject": bottle_id}).json()
    assert {(r["predicate"], r["object"]) for r in rels} >= {("on", by_label["table"]["id"])}
    assert mapstore.get("/rooms/kitchen/path/bedroom").json() == {"rooms": ["kitchen", "corridor", "bedroom"]}
    with client(router) as bus:
        assert {o.label for o in bus.query(MAP_QUERY, {"label": "bottle"}).objects} == {"bottle"}
    metrics = mapstore.get("/metrics").text
    assert "timesight_map_revision" in metrics and "timesight_bus_received_total" in metrics


def test_a_malformed_detections_sample_is_counted_in_the_services_metrics(router: str, mapstore: MapstoreProc) -> None:
    # the mapping child's Zenoh session drops it; the front's /metrics reports the child's counters
    def dropped() -> float:
        lines = mapstore.get("/metrics").text.splitlines()
        hits = [ln for ln in lines if ln.startswith("timesight_bus_dropped_total{") and "detections" in ln]
        return sum(float(ln.rsplit(" ", 1)[1]) for ln in hits)

    with client(router) as bus:
        publisher = bus.session.declare_publisher(bus.key(DETECTIONS))
        deadline = time.monotonic() + 10
        while not publisher.matching_status.matching and time.monotonic() < deadline:  # type: ignore[attr-defined]
            time.sleep(0.02)
        publisher.put(b"\xc1 not msgpack")
        wait_for(lambda: dropped() >= 1, 10)
    assert mapstore.get("/healthz").json()["frames_applied"] == 0


BAD_PARAMETERS = [
    ("/objects", {"near": "1,2"}, "must be x,y,r"),
    ("/objects", {"near": "1,2,-1"}, "r > 0"),
    ("/objects", {"attribute": "colour"}, "name:value"),
    ("/objects", {"attribute": "colour:chartreuse"}, "unknown colour"),
    ("/objects", {"state": "lost"}, "present"),
    ("/map", {"format": "xml"}, "prompt"),
    ("/events", {"since": "-1"}, "greater than or equal"),
]


def test_bad_parameters_get_a_422_that_says_why_and_unknown_things_a_404(mapstore: MapstoreProc) -> None:
    for path, params, reason in BAD_PARAMETERS:
        r = mapstore.get(path, params=params)
        assert r.status_code == 422, (path, params, r.text)
        assert reason in r.text, (path, params, r.text)
    assert mapstore.get("/objects/nope-7").status_code == 404
    r = mapstore.get("/rooms/kitchen/path/garage")
    assert r.status_code == 404 and "garage" in r.text


def test_admin_needs_the_bearer_token(router: str, mapstore: MapstoreProc) -> None:
    feed(router, mapstore)
    bottle = mapstore.get("/objects", params={"label": "bottle"}).json()[0]["id"]
    url = f"{mapstore.url}/objects/{bottle}"
    assert httpx.delete(url, timeout=5).status_code == 401
    assert httpx.delete(url, headers={"Authorization": "Bearer wrong"}, timeout=5).status_code == 403
    r = httpx.delete(url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=5)
    assert r.status_code == 200 and r.json()[0]["kind"] == "object_removed"
    assert mapstore.get(f"/objects/{bottle}").status_code == 404
    auth = {"Authorization": f"Bearer {TOKEN}"}
    assert httpx.post(f"{mapstore.url}/admin/reset", timeout=5).status_code == 401
    assert httpx.post(f"{mapstore.url}/admin/reset", headers=auth, timeout=5).json()["objects"] == 0
    r = httpx.post(f"{mapstore.url}/admin/world", params={"world": "atlantis"}, headers=auth, timeout=5)
    assert r.status_code == 404 and "atlantis" in r.text
    r = httpx.post(f"{mapstore.url}/admin/world", params={"world": "office"}, headers=auth, timeout=5)
    assert r.status_code == 200
    assert {room["id"] for room in mapstore.get("/rooms").json()} != {"kitchen", "living_room"}


def read_sse(url: str, headers: dict[str, str], want: int, timeout_s: float = 20) -> list[dict]:
    """The first ``want`` events of an SSE stream: dicts with id, event and the decoded data."""
    out: list[dict] = []
    current: dict = {}
    with httpx.stream("GET", url, headers=headers, timeout=timeout_s) as r:
        assert r.status_code == 200
        for line in r.iter_lines():
            if line.startswith("id: "):
                current["id"] = int(line[4:])
            elif line.startswith("event: "):
                current["event"] = line[7:]
            elif line.startswith("data: "):
                current["data"] = json.loads(line[6:])
            elif line == "" and "data" in current:
                out.append(current)
                current = {}
                if len(out) >= want:
                    break
    return out


def test_sse_replays_and_resumes_from_last_event_id(router: str, mapstore: MapstoreProc) -> None:
    feed(router, mapstore)
    revision = mapstore.get("/map").json()["revision"]
    everything = read_sse(mapstore.url + "/events?since=0", {}, want=revision)
    assert [e["id"] for e in everything] == list(range(1, revision + 1))
    assert everything[0]["event"] == "object_added" and everything[0]["data"]["revision"] == 1
    middle = revision // 2
    resumed = read_sse(mapstore.url + "/events", {"Last-Event-ID": str(middle)}, want=revision - middle)
    assert [e["id"] for e in resumed] == list(range(middle + 1, revision + 1))
    # Live: a client connected now sees the next change.
    got: list[dict] = []
    reader = threading.Thread(target=lambda: got.extend(read_sse(mapstore.url + "/events", {}, want=1)))
    reader.start()
    time.sleep(0.5)
    bottle = mapstore.get("/objects", params={"label": "bottle"}).json()[0]["id"]
    httpx.delete(f"{mapstore.url}/objects/{bottle}", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=5)
    reader.join(10)
    assert got and got[0]["event"] == "object_removed" and got[0]["id"] == revision + 1


def test_restart_and_kill_9_lose_nothing_acknowledged(router: str, spawn: object, tmp_path: Path) -> None:
    db = tmp_path / "map.sqlite"
    ms = MapstoreProc(spawn, router, db)
    ms.wait_ready()
    feed(router, ms)
    before = ms.get("/map").json()
    ms.proc.stop()
    ms2 = MapstoreProc(spawn, router, db)
    ms2.wait_ready()
    after = ms2.get("/map").json()
    assert after["revision"] == before["revision"]
    assert after["objects"] == before["objects"]
    # kill -9 while detections stream in: every revision announced on Zenoh must come back.
    acknowledged: list[MapEvent] = []
    with client(router) as bus:
        bus.subscribe(MAP_EVENTS, acknowledged.append)
        time.sleep(0.3)
        pub = bus.publisher(DETECTIONS)
        moved = Box("bottle", "bottle", (1.7, 1.6, 0.87), (0.08, 0.08, 0.24), "blue")
        for i, det in enumerate(frames(40, [TABLE, moved], start_seq=100)):
            pub.put(det)
            time.sleep(0.03)
            if i == 25:
                ms2.proc.kill()
        time.sleep(0.3)
    assert acknowledged, "no event was published before the kill"
    last = max(e.revision for e in acknowledged)
    ms3 = MapstoreProc(spawn, router, db)
    ms3.wait_ready()
    restored = ms3.get("/map").json()
    assert restored["revision"] >= last
    replayed = read_sse(ms3.url + "/events?since=0", {}, want=restored["revision"])
    assert [e["id"] for e in replayed] == list(range(1, restored["revision"] + 1))
    # the restored map is exactly the journal's events applied in order (state + events after it)
    objects: dict[str, dict] = {}
    for e in replayed:
        if e["event"] == "object_removed":
            objects.pop(e["data"]["payload"]["id"], None)
        elif e["event"].startswith("object_"):
            objects[e["data"]["payload"]["id"]] = e["data"]["payload"]
    assert sorted(restored["objects"], key=lambda o: o["id"]) == sorted(objects.values(), key=lambda o: o["id"])


def mapping_process(pid: int) -> int | None:
    """The mapstore's mapping child (multiprocessing's spawn_main), from /proc."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            with contextlib.suppress(OSError):
                if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                    return int(child)
    return None


def gone(pid: int) -> bool:
    try:
        return "\nState:\tZ" in Path(f"/proc/{pid}/status").read_text()  # dead, not yet reaped
    except OSError:
        return True


def test_a_dead_mapping_process_is_restarted_and_it_dies_with_the_service(
    router: str, spawn: object, tmp_path: Path
) -> None:
    ms = MapstoreProc(spawn, router, tmp_path / "map.sqlite")
    ms.wait_ready()
    feed(router, ms)
    before = ms.get("/map").json()
    first = mapping_process(ms.proc.popen.pid)
    assert first is not None, "no mapping child process"
    os.kill(first, signal.SIGKILL)
    wait_for(lambda: mapping_process(ms.proc.popen.pid) not in (None, first), 60)
    wait_for(lambda: ms.get("/healthz").json()["frames_applied"] == 0, 30)  # the new child's counters
    after = ms.get("/map").json()
    assert after["revision"] == before["revision"] and after["objects"] == before["objects"]
    feed(router, ms)  # the new child maps
    assert ms.get("/healthz").json()["frames_applied"] >= 8
    assert "restarting it on the same database" in ms.proc.log()
    second = mapping_process(ms.proc.popen.pid)
    assert second is not None
    ms.proc.popen.kill()  # kill -9 of the service: no second writer is left on the database
    ms.proc.popen.wait(10)
    wait_for(lambda: gone(second), 10)


def nice_of_threads(pid: int) -> set[int]:
    """The niceness of every thread of ``pid`` (field 19 of /proc/PID/task/TID/stat)."""
    out = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            out.add(int(task.joinpath("stat").read_text().rsplit(")", 1)[1].split()[16]))
    return out


def test_the_mapping_process_and_all_its_threads_run_at_mapping_nice(
    router: str, spawn: object, tmp_path: Path
) -> None:
    # 7, not the default -10: a niceness above the front's needs no privilege, so this runs as any user
    ms = MapstoreProc(spawn, router, tmp_path / "map.sqlite", {"TIMESIGHT_MAPSTORE__MAPPING_NICE": "7"})
    ms.wait_ready()
    child = mapping_process(ms.proc.popen.pid)
    assert child is not None
    assert nice_of_threads(child) == {7}  # Zenoh's threads included: they start after the change
    assert 7 not in nice_of_threads(ms.proc.popen.pid)  # the HTTP front keeps its own
    assert feed(router, ms)  # and the map still works


def test_a_refused_priority_leaves_the_mapping_process_as_it_was_with_a_warning(tmp_path: Path) -> None:
    script = """
import logging, os, sys
from services.mapstore.mapper import _raise_priority
if os.geteuid() == 0:
    os.setuid(65534)  # an unprivileged user: lowering the niceness is refused
logging.basicConfig(stream=sys.stdout, level=logging.INFO)
before = os.getpriority(os.PRIO_PROCESS, 0)
_raise_priority(before - 5)
print("nice", before, os.getpriority(os.PRIO_PROCESS, 0))
"""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=Path(__file__).parents[2]
    )
    assert out.returncode == 0, out.stderr
    before, after = out.stdout.split("nice ")[-1].split()
    assert before == after
    assert "raising it to" in out.stdout and "RLIMIT_NICE" in out.stdout


def test_mapping_in_the_http_process_serves_the_same_map(router: str, spawn: object, tmp_path: Path) -> None:
    ms = MapstoreProc(spawn, router, tmp_path / "map.sqlite", {"TIMESIGHT_MAPSTORE__MAPPING_PROCESS": "false"})
    ms.wait_ready()
    assert mapping_process(ms.proc.popen.pid) is None
    events = feed(router, ms)
    assert events and {o["label"] for o in ms.get("/objects").json()} == {"table", "bottle"}
    assert ms.get("/healthz").json()["frames_applied"] >= 8
    assert "mapping in this process" in ms.proc.log()


def test_an_unknown_world_is_refused_before_anything_starts(router: str, spawn: object, tmp_path: Path) -> None:
    ms = MapstoreProc(spawn, router, tmp_path / "map.sqlite", world="atlantis")
    assert ms.proc.popen.wait(30) == 2
    assert "no world file 'atlantis'" in ms.proc.log()
    assert not (tmp_path / "map.sqlite").exists()


def test_a_foreign_database_file_is_refused_and_left_alone(router: str, spawn: object, tmp_path: Path) -> None:
    db = tmp_path / "thesis.sqlite"
    db.write_bytes(b"chapter one\n" * 1000)
    ms = MapstoreProc(spawn, router, db)
    assert ms.proc.popen.wait(30) == 2
    assert "not an SQLite database" in ms.proc.log()
    assert db.read_bytes() == b"chapter one\n" * 1000


@pytest.mark.slow
def test_schemathesis_finds_no_server_error(mapstore: MapstoreProc, router: str) -> None:
    import schemathesis

    feed(router, mapstore, n=4)
    schema = schemathesis.openapi.from_url(mapstore.url + "/openapi.json")
    failures: list[str] = []
    for operation in schema.get_all_operations():
        op = operation.ok()
        if op.path == "/events":
            continue  # an endless stream; covered above
        strategy = op.as_strategy()
        from hypothesis import HealthCheck, given, settings

        @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
        @given(case=strategy)
        def check(case: object) -> None:
            response = case.call(base_url=mapstore.url, timeout=5)  # type: ignore[attr-defined]
            if response.status_code >= 500:
                where = f"{case.method} {case.path}"  # type: ignore[attr-defined]
                failures.append(f"{where}: {response.status_code} {response.text[:200]}")

        check()
    assert failures == []
