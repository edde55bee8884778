"""Shipped scenario files load as sim settings; unknown keys are refused with their name."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.robotsim.settings import SimSettings
from shared.config import ConfigError, load_settings

SCENARIOS = sorted((Path(__file__).resolve().parents[2] / "services" / "robotsim" / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_scenarios_load(path: Path) -> None:
    s = load_settings(SimSettings, "sim", path, env={})
    assert s.time_scale > 0 and s.world == "apartment"


def test_scenario_rates_and_env_overrides() -> None:
    path = next(p for p in SCENARIOS if p.stem == "moving_target")
    s = load_settings(SimSettings, "sim", path, env={"TIMESIGHT_SIM__DISTURBER__MOVE_PER_MIN": "5"})
    assert s.disturber.move_per_min == 5.0 and s.disturber.task_target_probability == 0.8
    assert s.robot == "r1" and s.body.arm_reach_m == 0.9


def test_unknown_keys_are_named(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[disturber]\nmoves_per_min = 1.0\n")
    with pytest.raises(ConfigError, match="moves_per_min"):
        load_settings(SimSettings, "sim", bad, env={})
