"""The ros-bridge settings: the example config, environment overrides, unknown keys refused."""

from __future__ import annotations

import pytest

from services.rosbridge.settings import RosBridgeSettings
from shared.config import ConfigError, load_settings
from tests.conftest import ROOT

EXAMPLE = ROOT / "deploy" / "config" / "rosbridge.toml"


def test_example_config_holds_the_defaults() -> None:
    assert load_settings(RosBridgeSettings, "rosbridge", EXAMPLE, env={}) == RosBridgeSettings()


def test_environment_overrides_and_refusals() -> None:
    env = {"TIMESIGHT_ROSBRIDGE__MODE": "ros2dds", "TIMESIGHT_ROSBRIDGE__NAMESPACE": "bot1", "TIMESIGHT_ROBOT": "r2"}
    s = load_settings(RosBridgeSettings, "rosbridge", env=env)
    assert (s.mode, s.namespace, s.robot) == ("ros2dds", "bot1", "r2")
    with pytest.raises(ConfigError, match="mode"):
        load_settings(RosBridgeSettings, "rosbridge", env={"TIMESIGHT_ROSBRIDGE__MODE": "dds"})
    with pytest.raises(ConfigError, match="camera_frames"):
        load_settings(RosBridgeSettings, "rosbridge", env={"TIMESIGHT_ROSBRIDGE__CAMERA_FRAMES": "x"})
