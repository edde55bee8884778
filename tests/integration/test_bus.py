"""The bus across real processes: a router, clients, a third-party client, bad samples, restarts."""

from __future__ import annotations

import base64
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from shared.bus import Bus, BusError, TypedPublisher, codec_for, open_session
from shared.config import CommonSettings, ZenohSettings
from shared.messages import ActionGoal, MapSnapshot, Message, RGBDFrame
from shared.topics import ACTION_GOAL, MAP_QUERY, RGBD, TOPICS
from tests.conftest import ROOT, free_port, wait_for_port
from tests.integration.bus_client import digest
from tests.shared.factories import examples, map_snapshot, rgbd_frame

pytestmark = pytest.mark.integration


def client_settings(endpoint: str, mode: str = "client") -> CommonSettings:
    return CommonSettings(zenoh=ZenohSettings(mode=mode, connect=[endpoint]))  # type: ignore[arg-type]


def run_client(role: str, endpoint: str, expect: int = 0) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.integration.bus_client", role, "--connect", endpoint, "--expect", str(expect)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_two_processes_exchange_every_message_type(router: str) -> None:
    sub = run_client("sub", router, expect=len(TOPICS))
    pub = None
    try:
        assert sub.stdout is not None
        assert sub.stdout.readline().strip() == "READY"
        pub = run_client("pub", router)
        pub_out, pub_err = pub.communicate(timeout=120)
        assert pub.returncode == 0, pub_err
        assert f"REVISION {map_snapshot().revision}" in pub_out
        sub_out, sub_err = sub.communicate(timeout=30)
        assert sub.returncode == 0, sub_err
    finally:
        for proc in (sub, pub):
            if proc is None:
                continue
            if proc.poll() is None:
                proc.kill()
            proc.communicate()  # also closes the pipes of a process that has already exited
    received = set(sub_out.split("\n")) - {""}
    by_type = {type(m): m for m in examples()}
    expected = {f"{t.type.__name__} {digest(by_type[t.type])}" for t in TOPICS}
    assert received == expected


def wait_until(predicate: object, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.01)
    return False


@pytest.mark.parametrize("topic", TOPICS, ids=lambda t: t.suffix)
def test_malformed_samples_are_counted_and_dropped(router: str, topic: object) -> None:
    by_type = {type(m): m for m in examples()}
    valid: Message = by_type[topic.type]  # type: ignore[attr-defined]
    with Bus.open(client_settings(router)) as rx, Bus.open(client_settings(router)) as tx:
        box = rx.inbox(topic)  # type: ignore[arg-type]
        key = rx.key(topic)  # type: ignore[arg-type]
        # Congestion BLOCK on every put: the test is about what the receiver counts, so nothing may be lost on
        # the way (the topic's own DROP lost a camera frame on a loaded machine). A publisher declared a moment
        # ago drops what it puts until it knows of the subscriber, so wait for the match first.
        codec = codec_for(type(valid))
        raw = tx.session.declare_publisher(
            key, encoding=zenoh.Encoding(codec.encoding), congestion_control=zenoh.CongestionControl.BLOCK
        )
        publisher = TypedPublisher(raw, codec, key)
        assert publisher.wait_matched(10)
        raw.put(b"\xc1 not msgpack")
        other = ActionGoal(goal_id="g", action="navigate") if not isinstance(valid, ActionGoal) else map_snapshot()
        raw.put(codec_for(type(other)).encode(other), encoding=zenoh.Encoding(type(other).encoding()))
        publisher.put(valid)
        got = box.get(timeout=10)
        assert got == valid
        # The samples come through the bus's threads: wait for the bad ones to be counted too.
        name = topic.suffix  # type: ignore[attr-defined]
        assert wait_until(lambda: rx.metrics.snapshot()["received"].get(name) == 3, 10)
        assert box.get(timeout=0.5) is None
        dropped = rx.metrics.snapshot()["dropped"]
        assert dropped.get(f"{name}:decode") == 1
        assert dropped.get(f"{name}:schema") == 1


def test_latest_inbox_keeps_only_the_newest_frames(router: str) -> None:
    with Bus.open(client_settings(router)) as rx, Bus.open(client_settings(router)) as tx:
        box = rx.inbox(RGBD, capacity=1)
        time.sleep(0.2)
        key = tx.key(RGBD)
        for seq in range(5):  # congestion BLOCK: the test is about the inbox, so no frame may be lost on the way
            frame = codec_for(RGBDFrame).encode(rgbd_frame(seq))
            tx.session.put(key, frame, congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_until(lambda: rx.metrics.snapshot()["received"].get(RGBD.suffix, 0) == 5)
        frame = box.get(timeout=5)
        assert frame is not None and frame.seq == 4
        assert box.pending() == 0
        assert rx.metrics.snapshot()["dropped"][f"{RGBD.suffix}:overwritten"] == 4


def test_third_party_client_puts_and_gets_through_our_router(router: str) -> None:
    cli = [str(Path(sys.executable).parent / "zenoh"), "--mode", "client", "--connect", router]
    cli += ["--cfg", "scouting/multicast/enabled:false"]
    goal = ActionGoal(goal_id="from-cli", action="look_at")
    with Bus.open(client_settings(router)) as bus:
        box = bus.inbox(ACTION_GOAL)
        bus.serve(MAP_QUERY, lambda params: map_snapshot())
        time.sleep(0.2)
        payload = base64.b64encode(codec_for(ActionGoal).encode(goal)).decode()
        put = subprocess.run(
            [*cli, "put", "--encoder", "base64", "-k", bus.key(ACTION_GOAL), "-v", payload],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert put.returncode == 0, put.stderr
        assert box.get(timeout=10) == goal
        get = subprocess.run(
            [*cli, "get", "--decoder", "base64", "-s", bus.key(MAP_QUERY)],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert get.returncode == 0, get.stderr
    encoded = get.stdout.strip().split()[-1]
    assert codec_for(MapSnapshot).decode(base64.b64decode(encoded)) == map_snapshot()


def test_client_without_router_fails_at_once() -> None:
    settings = ZenohSettings(mode="client", connect=[f"tcp/127.0.0.1:{free_port()}"], connect_timeout_ms=500)
    with pytest.raises(BusError, match="cannot open a Zenoh client session"):
        open_session(settings)


def test_peer_starts_first_and_survives_a_router_restart(spawn: object) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with Bus.open(client_settings(endpoint, "peer")) as rx, Bus.open(client_settings(endpoint, "peer")) as tx:
        # Both peers exist before any router; now start one, use it, kill it, start another.
        for seq in range(2):
            router = spawn(["router", "--listen", endpoint])  # type: ignore[operator]
            wait_for_port(port)
            assert wait_until(lambda: rx.routers() and tx.routers(), 15), router.log()
            goal = ActionGoal(goal_id=f"g{seq}", action="navigate")
            got = threading.Event()
            sub = rx.subscribe(ACTION_GOAL, lambda m, g=goal, e=got: e.set() if m == g else None)
            pub = tx.publisher(ACTION_GOAL)

            def delivered(p: object = pub, g: ActionGoal = goal, e: threading.Event = got) -> bool:
                p.put(g)  # type: ignore[attr-defined]
                return e.wait(0.1)

            assert wait_until(delivered, 15)
            sub.undeclare()
            pub.undeclare()
            router.kill()
            assert wait_until(lambda: not rx.routers(), 15)


def test_query_without_queryable_times_out_with_a_clear_error(router: str) -> None:
    with Bus.open(client_settings(router)) as bus, pytest.raises(BusError, match="no valid reply"):
        bus.query(MAP_QUERY, timeout_s=0.5)


def test_queryable_handler_error_reaches_the_caller(router: str) -> None:
    def broken(params: object) -> MapSnapshot:
        raise KeyError("room")

    with Bus.open(client_settings(router)) as a, Bus.open(client_settings(router)) as b:
        a.serve(MAP_QUERY, broken)
        time.sleep(0.2)
        with pytest.raises(BusError, match="KeyError"):
            b.query(MAP_QUERY, {"room": "x"}, timeout_s=3)


def test_service_declares_liveliness_and_stops_within_two_seconds_on_sigterm(
    router: str, spawn: object, tmp_path: Path
) -> None:
    args = ["mapstore", "--connect", router, "--database", str(tmp_path / "m.sqlite"), "--port", str(free_port())]
    proc = spawn(args)  # type: ignore[operator]
    with Bus.open(client_settings(router)) as bus:
        assert bus.wait_for_services({"mapstore"}, timeout_s=20) == set(), proc.log()
        proc.popen.terminate()
        proc.popen.wait(timeout=2)
        assert proc.popen.returncode == 0
        assert wait_until(lambda: "mapstore" not in bus.alive_services(), 5)


def test_a_publisher_can_wait_for_a_matching_subscriber(router: str) -> None:
    with Bus.open(client_settings(router)) as tx, Bus.open(client_settings(router)) as rx:
        publisher = tx.publisher(ACTION_GOAL)
        assert not publisher.wait_matched(0.3)
        rx.subscribe(ACTION_GOAL, lambda goal: None)
        assert publisher.wait_matched(10)
