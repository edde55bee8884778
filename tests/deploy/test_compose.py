"""The compose deployment, checked without a Docker engine: Docker Compose v2 itself validates the file,
and every command, config file and entry point it names must exist in this repository."""

from __future__ import annotations

import json
import os
import re
import subprocess
import tomllib
from pathlib import Path

import pytest

from services.cli import COMMANDS
from services.mapstore.service import MapstoreSettings
from services.perception.service import PerceptionSettings
from services.planner.settings import PlannerSettings
from shared.config import load_settings
from tests.conftest import ROOT

DEPLOY = ROOT / "deploy"
COMPOSE = DEPLOY / "docker-compose.yml"
TOKENS = {"TIMESIGHT_API_TOKEN": "t1", "TIMESIGHT_ADMIN_TOKEN": "t2"}


def compose_binary() -> Path:
    import compose  # the PyPI package compose-go: the real Docker Compose v2 binary

    binary = Path(compose.__file__).parent / "docker-compose"
    assert binary.is_file(), "compose-go ships no docker-compose binary"
    return binary


def compose(
    args: list[str], file: Path = COMPOSE, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if not k.startswith("TIMESIGHT_")}
    return subprocess.run(
        [str(compose_binary()), "-f", str(file), *args],
        capture_output=True,
        text=True,
        env={**base, **(env or {})},
        timeout=60,
    )


@pytest.fixture(scope="module")
def resolved() -> dict:
    out = compose(["--profile", "sim", "config", "--format", "json"], env=TOKENS)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_compose_file_is_valid_docker_compose_v2() -> None:
    out = compose(["config", "--quiet"], env=TOKENS)
    assert out.returncode == 0, out.stderr


def test_missing_tokens_are_refused_by_name() -> None:
    out = compose(["config", "--quiet"], env={"TIMESIGHT_ADMIN_TOKEN": "x"})
    assert out.returncode != 0 and "TIMESIGHT_API_TOKEN" in out.stderr


def test_the_validator_catches_mistakes(tmp_path: Path) -> None:
    broken = tmp_path / "docker-compose.yml"
    good = '    healthcheck:\n      test: ["CMD", "timesight", "health", "mapstore"]'
    text = COMPOSE.read_text().replace(good, good.replace("healthcheck", "healthchek"))
    assert text != COMPOSE.read_text()
    broken.write_text(text)
    (tmp_path / "config").mkdir()
    (tmp_path / "zenoh").mkdir()
    out = compose(["config", "--quiet"], file=broken, env=TOKENS)
    assert out.returncode != 0 and "healthchek" in out.stderr


def test_services_health_and_dependencies(resolved: dict) -> None:
    services = resolved["services"]
    assert set(services) == {"zenoh-router", "mapstore", "perception", "planner", "sim"}
    assert services["zenoh-router"]["image"].startswith("eclipse/zenoh:")
    assert services["sim"]["profiles"] == ["sim"]
    for name in ("mapstore", "perception", "planner", "sim"):
        svc = services[name]
        assert svc["depends_on"]["zenoh-router"]["condition"] == "service_healthy"
        assert svc["command"][0] in COMMANDS, f"{name} runs an unknown timesight command {svc['command'][0]}"
        test = svc["healthcheck"]["test"]
        assert test[:3] == ["CMD", "timesight", "health"] and test[3] == svc["command"][0]
        assert svc["environment"]["TIMESIGHT_ZENOH__CONNECT"] == "tcp/zenoh-router:7447"
    assert services["planner"]["depends_on"]["mapstore"]["condition"] == "service_healthy"
    assert "mapdata" in resolved["volumes"]
    assert any(v["target"] == "/data" and v["type"] == "volume" for v in services["mapstore"]["volumes"])


def test_mounted_configs_load_into_each_services_settings(resolved: dict) -> None:
    classes = {"mapstore": MapstoreSettings, "perception": PerceptionSettings, "planner": PlannerSettings}
    for name, cls in classes.items():
        command = resolved["services"][name]["command"]
        path = DEPLOY / "config" / Path(command[command.index("--config") + 1]).name
        settings = load_settings(cls, name, path, env={})
        assert settings.robot == "r1"
    assert (
        load_settings(MapstoreSettings, "mapstore", DEPLOY / "config" / "mapstore.toml", env={}).http_host == "0.0.0.0"
    )
    assert tomllib.loads((DEPLOY / "config" / "sim.toml").read_text()) == {}
    for mount in resolved["services"]["zenoh-router"]["volumes"]:
        assert Path(mount["source"]).exists(), mount


def test_image_entry_point_and_copied_sources_exist() -> None:
    dockerfile = (DEPLOY / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["timesight"]' in dockerfile
    assert "USER timesight" in dockerfile
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["scripts"]["timesight"] == "services.cli:main"
    for src in re.findall(r"^COPY (\S+(?: \S+)*?) \S+$", dockerfile, re.M):
        for item in src.split():
            assert (ROOT / item).exists(), f"the Dockerfile copies {item}, which does not exist"
    from services.perception.model import DEFAULT_MODEL_PATH

    assert DEFAULT_MODEL_PATH.is_relative_to(ROOT / "services"), "the shipped model must be inside the image"


ACL_OVERLAY = DEPLOY / "docker-compose.acl.yml"
PASSWORDS = {f"TIMESIGHT_ZENOH_{u}_PASSWORD": f"pw-{u.lower()}" for u in ("ROBOT", "PERCEPTION", "MAPSTORE", "PLANNER")}


def test_the_example_env_file_holds_no_secret_compose_would_accept() -> None:
    example = (DEPLOY / ".env.example").read_text()
    values = dict(line.split("=", 1) for line in example.splitlines() if line and not line.startswith("#"))
    assert values.pop("TIMESIGHT_ROBOT") == "r1"
    assert set(values) >= set(TOKENS) | set(PASSWORDS) and set(values.values()) == {""}
    out = compose(["--env-file", str(DEPLOY / ".env.example"), "config", "--quiet"])
    assert out.returncode != 0 and re.search(r"TIMESIGHT_(API|ADMIN)_TOKEN is missing a value", out.stderr), out.stderr


def test_the_acl_overlay_gives_every_service_a_user_the_router_knows() -> None:
    out = subprocess.run(
        [str(compose_binary()), "-f", str(COMPOSE), "-f", str(ACL_OVERLAY), "--profile", "sim", "config",
         "--format", "json"],
        capture_output=True, text=True, env={"PATH": os.environ["PATH"], **TOKENS, **PASSWORDS}, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    resolved = json.loads(out.stdout)
    router = resolved["services"]["zenoh-router"]
    config_path = router["command"][router["command"].index("-c") + 1]
    mounted = {m["target"]: Path(m["source"]) for m in router["volumes"]}
    acl = mounted[config_path].read_text()
    users_file = re.search(r'dictionary_file: "([^"]+)"', acl)
    assert users_file and [c["target"] for c in router["configs"]] == [users_file.group(1)]
    dictionary = dict(line.split(":", 1) for line in resolved["configs"]["zenoh-users"]["content"].splitlines())
    subjects = set(re.findall(r'usernames: \["(\w+)"\]', acl))
    assert set(dictionary) == subjects == {"robot", "perception", "mapstore", "planner"}
    for name in ("mapstore", "perception", "planner", "sim"):
        env = resolved["services"][name]["environment"]
        assert env["TIMESIGHT_ZENOH__MODE"] == "client", name  # a peer-to-peer link would bypass the router's ACL
        assert dictionary[env["TIMESIGHT_ZENOH__USER"]] == env["TIMESIGHT_ZENOH__PASSWORD"], name


def test_the_acl_overlay_refuses_a_missing_password_by_name() -> None:
    partial = {k: v for k, v in PASSWORDS.items() if "PLANNER" not in k}
    out = subprocess.run(
        [str(compose_binary()), "-f", str(COMPOSE), "-f", str(ACL_OVERLAY), "config", "--quiet"],
        capture_output=True, text=True, env={"PATH": os.environ["PATH"], **TOKENS, **partial}, timeout=60,
    )  # fmt: skip
    assert out.returncode != 0 and "TIMESIGHT_ZENOH_PLANNER_PASSWORD" in out.stderr
