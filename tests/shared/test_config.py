"""Settings: TOML + environment, unknown keys refused with their name."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from shared.config import CommonSettings, ConfigError, load_settings


class ExampleSettings(CommonSettings, frozen=True, forbid_unknown_fields=True, kw_only=True):
    http_port: int = 8080
    thresholds: list[float] = msgspec.field(default_factory=lambda: [0.5])


def test_defaults_without_file_or_env() -> None:
    s = load_settings(ExampleSettings, "mapstore", env={})
    assert s.robot == "r1" and s.http_port == 8080 and s.zenoh.mode == "peer"


def test_file_then_env_then_overrides(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    f.write_text('robot = "r7"\nhttp_port = 9000\n[zenoh]\nmode = "client"\n')
    env = {"TIMESIGHT_MAPSTORE__HTTP_PORT": "9100", "TIMESIGHT_ZENOH__CONNECT": "tcp/a:1,tcp/b:2"}
    s = load_settings(ExampleSettings, "mapstore", f, env=env, overrides={"robot": "r9"})
    assert s.http_port == 9100
    assert s.robot == "r9"
    assert s.zenoh.mode == "client"  # from the file, kept when env sets another zenoh key
    assert s.zenoh.connect == ["tcp/a:1", "tcp/b:2"]


def test_unknown_file_key_is_named(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    f.write_text("[zenoh]\nmoed = 'peer'\n")
    with pytest.raises(ConfigError, match=r"unknown key 'zenoh.moed'"):
        load_settings(ExampleSettings, "mapstore", f, env={})


def test_unknown_env_variable_is_named() -> None:
    with pytest.raises(ConfigError, match="TIMESIGHT_MAPSTORE__HTTP_PROT"):
        load_settings(ExampleSettings, "mapstore", env={"TIMESIGHT_MAPSTORE__HTTP_PROT": "1"})
    with pytest.raises(ConfigError, match="TIMESIGHT_ROBTO"):
        load_settings(ExampleSettings, "mapstore", env={"TIMESIGHT_ROBTO": "x"})


def test_other_services_variables_are_ignored() -> None:
    s = load_settings(ExampleSettings, "mapstore", env={"TIMESIGHT_PLANNER__LLM_URL": "http://x"})
    assert s.http_port == 8080


def test_bad_value_type_names_the_field() -> None:
    with pytest.raises(ConfigError, match="http_port"):
        load_settings(ExampleSettings, "mapstore", env={"TIMESIGHT_MAPSTORE__HTTP_PORT": "lots"})


def test_env_list_in_toml_syntax() -> None:
    s = load_settings(ExampleSettings, "mapstore", env={"TIMESIGHT_MAPSTORE__THRESHOLDS": "[0.1, 0.2]"})
    assert s.thresholds == [0.1, 0.2]


def test_missing_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_settings(ExampleSettings, "mapstore", tmp_path / "nope.toml", env={})
    bad = tmp_path / "bad.toml"
    bad.write_text("robot = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_settings(ExampleSettings, "mapstore", bad, env={})
