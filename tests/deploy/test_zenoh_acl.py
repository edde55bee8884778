"""The shipped Zenoh access control (deploy/zenoh/router-acl.json5) on a real ``timesight router``: a session
without valid credentials is refused, and each service's user may put and receive only its own keys."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from services.mapstore.settings import MapstoreSettings
from shared.bus import zenoh_config
from shared.config import ConfigError, ZenohSettings, load_settings
from tests.conftest import ROOT, Proc, free_port, wait_for_port

pytestmark = pytest.mark.integration
SHIPPED = ROOT / "deploy" / "zenoh" / "router-acl.json5"
# A key each receiver may be sent, and a user that may put it: the marker that ends a delivery probe.
MARKERS = {"mapstore": ("timesight/r1/state", "robot"), "planner": ("timesight/r1/state", "robot"),
           "robot": ("timesight/r1/actions/cancel", "planner")}  # fmt: skip
PASSWORDS = {"robot": "pw-robot-61c2", "perception": "pw-perception-0b7e", "mapstore": "pw-map-93d1",
             "planner": "pw-planner-44fa"}  # fmt: skip


@pytest.fixture(scope="module")
def acl_router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """``timesight router`` with the shipped ACL config; only the dictionary file's path is this test's."""
    tmp: Path = tmp_path_factory.mktemp("acl")
    users = tmp / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    text = SHIPPED.read_text()
    assert '"/etc/zenoh/users.txt"' in text
    config = tmp / "router.json5"
    config.write_text(text.replace('"/etc/zenoh/users.txt"', json.dumps(str(users))))
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = Proc(["router", "--zenoh-config", str(config), "--listen", endpoint], tmp / "router.log")
    try:
        wait_for_port(port, 60)
        yield endpoint
    finally:
        proc.stop()
    assert "access control on" in proc.log_path.read_text()


def client_config(endpoint: str, user: str = "", password: str = "") -> zenoh.Config:
    """The Zenoh config a service builds from its settings (TIMESIGHT_ZENOH__USER / __PASSWORD)."""
    return zenoh_config(ZenohSettings(mode="client", connect=[endpoint], user=user, password=password))


@contextmanager
def session_of(endpoint: str, user: str) -> Iterator[zenoh.Session]:
    with zenoh.open(client_config(endpoint, user, PASSWORDS[user])) as session:
        yield session


@pytest.mark.parametrize("credentials", [None, ("mapstore", "wrong"), ("intruder", "pw-map-93d1")])
def test_a_client_without_valid_credentials_is_refused(acl_router: str, credentials: tuple[str, str] | None) -> None:
    cfg = client_config(acl_router, *(credentials or ("", "")))
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(cfg)


def delivered(endpoint: str, sender: str, receiver: str, key: str) -> bool:
    """Whether a put by ``sender`` on ``key`` reaches a subscriber of ``receiver``. Probes are put every
    0.1 s, each followed by a marker the receiver may be sent; three markers received bound the wait."""
    got: list[str] = []
    markers = threading.Semaphore(0)

    def on_sample(sample: zenoh.Sample) -> None:
        got.append(str(sample.key_expr))
        if sample.payload.to_bytes() == b"end":
            markers.release()

    with session_of(endpoint, receiver) as rx, session_of(endpoint, sender) as tx:
        subscribers = [rx.declare_subscriber(key, on_sample)]
        marker, marker_sender = MARKERS[receiver]
        subscribers.append(rx.declare_subscriber(marker, on_sample))
        with session_of(endpoint, marker_sender) as other:
            seen = 0
            for _ in range(50):  # the first rounds may go before the subscriptions reach the router
                tx.put(key, b"probe")
                other.put(marker, b"end")
                seen += markers.acquire(timeout=0.1)
                if seen == 3:
                    break
        for s in subscribers:
            s.undeclare()
    assert seen == 3, "the markers never arrived: the receiver's subscription did not work"
    return key in got


@pytest.mark.parametrize(
    ("sender", "receiver", "key", "allowed"),
    [
        ("perception", "mapstore", "timesight/r1/perception/detections", True),
        ("planner", "mapstore", "timesight/r1/perception/detections", False),  # only perception detects
        ("planner", "robot", "timesight/r1/actions/goal", True),
        ("perception", "robot", "timesight/r1/actions/goal", False),  # only the planner steers the robot
        ("mapstore", "planner", "timesight/r1/map/events", True),
        ("robot", "planner", "timesight/r1/map/events", False),
    ],
)
def test_each_user_puts_only_its_own_keys(acl_router: str, sender: str, receiver: str, key: str, allowed: bool) -> None:
    assert delivered(acl_router, sender, receiver, key) is allowed


def test_liveliness_tokens_are_seen_by_the_healthcheck(acl_router: str) -> None:
    with session_of(acl_router, "mapstore") as ms, session_of(acl_router, "planner") as planner:
        token = ms.liveliness().declare_token("timesight/r1/alive/mapstore")
        seen: set[str] = set()
        for _ in range(50):
            seen = {str(r.ok.key_expr) for r in planner.liveliness().get("timesight/r1/alive/*", timeout=1) if r.ok}
            if seen:
                break
        token.undeclare()
    assert seen == {"timesight/r1/alive/mapstore"}


def test_the_services_read_their_zenoh_login_from_the_environment() -> None:
    env = {"TIMESIGHT_ZENOH__USER": "mapstore", "TIMESIGHT_ZENOH__PASSWORD": PASSWORDS["mapstore"]}
    settings = load_settings(MapstoreSettings, "mapstore", env=env)
    assert (settings.zenoh.user, settings.zenoh.password) == ("mapstore", PASSWORDS["mapstore"])
    with pytest.raises(ConfigError, match="set together"):
        load_settings(MapstoreSettings, "mapstore", env={"TIMESIGHT_ZENOH__USER": "mapstore"})


def test_a_service_process_logs_in_with_its_settings(acl_router: str) -> None:
    """``timesight health`` (a service process reading TIMESIGHT_ZENOH__USER / __PASSWORD, as under the ACL
    overlay) logs in and sees the map store's token; with no credentials the router refuses it."""

    def health(env: dict[str, str]) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "services", "health", "mapstore", "--mode", "client", "--connect", acl_router]
        return subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True, timeout=60, cwd=ROOT)

    with session_of(acl_router, "mapstore") as ms:
        token = ms.liveliness().declare_token("timesight/r1/alive/mapstore")
        logged_in = health({"TIMESIGHT_ZENOH__USER": "planner", "TIMESIGHT_ZENOH__PASSWORD": PASSWORDS["planner"]})
        anonymous = health({})
        token.undeclare()
    assert logged_in.returncode == 0, logged_in.stdout + logged_in.stderr
    assert "mapstore is alive" in logged_in.stdout
    assert anonymous.returncode != 0
    assert "cannot open a Zenoh client session" in anonymous.stdout + anonymous.stderr
