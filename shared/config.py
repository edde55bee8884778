"""Typed service settings from a TOML file plus ``TIMESIGHT_*`` environment overrides.

Each service declares one settings Struct (``forbid_unknown_fields``); :func:`load_settings`
decodes the file, applies the environment and refuses any key it does not know, naming it.

Environment: ``TIMESIGHT_<FIELD>[__<SUBFIELD>]`` overrides a field shared by every service
(``TIMESIGHT_ROBOT``, ``TIMESIGHT_ZENOH__CONNECT``); ``TIMESIGHT_<SERVICE>__<FIELD>`` overrides a
field of that service only. Values are read as TOML values (``8080``, ``true``, ``["a","b"]``),
or as a plain string; a list field also takes a comma-separated string.
"""

from __future__ import annotations

import os
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar

import msgspec
from msgspec import Struct

ENV_PREFIX = "TIMESIGHT_"


class ConfigError(ValueError):
    """A settings file or environment variable that cannot be used; the message names it."""


class ZenohSettings(Struct, frozen=True, forbid_unknown_fields=True):
    """How a service joins the Zenoh network.

    A peer links directly to the peers it learns of through the router (the router does not relay
    between peers), so a peer must listen: with ``listen`` empty it listens on an ephemeral loopback
    port. Across hosts or containers set ``listen = ["tcp/0.0.0.0:0"]`` (the compose file does).
    """

    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = msgspec.field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = []
    multicast_scouting: bool = False
    shared_memory: bool = True
    connect_timeout_ms: int = 2000
    user: str = ""
    password: str = ""

    def __post_init__(self) -> None:
        if bool(self.user) != bool(self.password):
            raise ValueError("zenoh.user and zenoh.password are set together or not at all")


class CommonSettings(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Fields every service has (the base of each service's settings Struct)."""

    robot: str = "r1"
    key_prefix: str = "timesight"
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    zenoh: ZenohSettings = ZenohSettings()


S = TypeVar("S", bound=CommonSettings)

_COMMON_FIELDS = {f.name for f in msgspec.structs.fields(CommonSettings)}
SERVICE_SECTIONS = ("ROUTER", "PERCEPTION", "MAPSTORE", "PLANNER", "SIM", "DEMO", "HEALTH", "ROSBRIDGE")
# Variables of the tooling, not of a service: the config file path and the opt-in real-LLM test (make test-llm).
NON_SETTINGS_ENV = {"TIMESIGHT_CONFIG", "TIMESIGHT_LLM_URL", "TIMESIGHT_LLM_MODEL"}


def load_settings(
    cls: type[S],
    service: str,
    path: Path | None = None,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> S:
    """Build ``cls`` from defaults < TOML file < environment < ``overrides`` (CLI flags).

    ``overrides`` is a nested dict such as ``{"zenoh": {"connect": [...]}}``.
    Raises ConfigError naming the file, variable or key that is wrong.
    """
    data: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError as e:
            raise ConfigError(f"config file {path} does not exist") from e
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config file {path} is not valid TOML: {e}") from e
        _check_keys(cls, data, f"{path}")
    env = os.environ if env is None else env
    for name, raw in sorted(env.items()):
        if not name.startswith(ENV_PREFIX) or name in NON_SETTINGS_ENV:
            continue
        parts = name[len(ENV_PREFIX) :].split("__")
        section = parts[0].upper()
        if section == service.upper() and len(parts) > 1:
            field_path = [p.lower() for p in parts[1:]]
        elif section in SERVICE_SECTIONS and len(parts) > 1:
            continue  # another service's variable in a shared environment
        elif parts[0].lower() in _COMMON_FIELDS:
            field_path = [p.lower() for p in parts]
        else:
            raise ConfigError(
                f"environment variable {name} names no setting (common fields: "
                f"{', '.join(sorted(_COMMON_FIELDS))}; service fields: TIMESIGHT_{service.upper()}__<FIELD>)"
            )
        leaf_type = _field_type(cls, field_path, name)
        _set_path(data, field_path, _parse_env_value(raw, leaf_type))
    if overrides:
        _merge(data, overrides)
    # Merge onto the fully built defaults, so a partial section keeps the defaults that the
    # enclosing Struct gives it (e.g. the router's listen endpoints) rather than the section's own.
    merged: dict[str, Any] = msgspec.to_builtins(cls())
    _merge(merged, data)
    try:
        return msgspec.convert(merged, cls, strict=False)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{service} settings: {e}") from e


def _check_keys(cls: type[Struct], data: Mapping[str, Any], where: str, prefix: str = "") -> None:
    fields = {f.name: f.type for f in msgspec.structs.fields(cls)}
    for key, value in data.items():
        if key not in fields:
            raise ConfigError(f"{where}: unknown key '{prefix}{key}' (known: {', '.join(sorted(fields))})")
        sub = _struct_type(fields[key])
        if sub is not None and isinstance(value, Mapping):
            _check_keys(sub, value, where, f"{prefix}{key}.")


def _struct_type(tp: Any) -> type[Struct] | None:
    if isinstance(tp, type) and issubclass(tp, Struct):
        return tp
    for arg in typing.get_args(tp):
        if isinstance(arg, type) and issubclass(arg, Struct):
            return arg
    return None


def _field_type(cls: type[Struct], path: list[str], env_name: str) -> Any:
    tp: Any = cls
    for i, part in enumerate(path):
        struct = _struct_type(tp)
        fields = {f.name: f.type for f in msgspec.structs.fields(struct)} if struct else {}
        if part not in fields:
            where = ".".join(path[:i]) or "settings"
            raise ConfigError(
                f"environment variable {env_name}: {where} has no field {part!r} (known: {', '.join(sorted(fields))})"
            )
        tp = fields[part]
    return tp


def _parse_env_value(raw: str, tp: Any) -> Any:
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    origin = typing.get_origin(tp)
    if origin is list and isinstance(value, str):
        return [v.strip() for v in value.split(",") if v.strip()]
    if tp is str and not isinstance(value, str):
        return raw
    return value


def _set_path(data: dict[str, Any], path: list[str], value: Any) -> None:
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {})
    node[path[-1]] = value


def _merge(data: dict[str, Any], overrides: Mapping[str, Any]) -> None:
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(data.get(key), dict):
            _merge(data[key], value)
        else:
            data[key] = dict(value) if isinstance(value, Mapping) else value
