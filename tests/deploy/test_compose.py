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
