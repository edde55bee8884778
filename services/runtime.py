"""What every service process does the same way: settings, logging, the bus, liveliness, HTTP, stopping."""

from __future__ import annotations

import argparse
import hmac
import ipaddress
import json
import logging
import os
import re
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from shared.bus import Bus
from shared.config import CommonSettings, ConfigError, load_settings
from shared.lifecycle import setup_logging, stop_on_signals

S = TypeVar("S", bound=CommonSettings)

# Tokens that example files and tutorials ship: a deployment that kept one has no secret at all.
_PLACEHOLDER = re.compile(
    r"(change|replace|set|put|insert)[-_ ]?(me|it|this)\b.*|your[-_ ]?\w*|x+|secret|token|password|passwd|admin|"
    r"changeit|example|default|test|dev|todo|fixme|none|null|<.*>|\$\{.*\}",
    re.IGNORECASE,
)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, help="TOML settings file (env TIMESIGHT_CONFIG)")
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on (repeatable)"
    )
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh session mode")
    parser.add_argument("--robot", help="robot id (key chunk after the prefix)")


def cli_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The common CLI flags as a nested settings override."""
    zenoh: dict[str, Any] = {}
    if args.connect:
        zenoh["connect"] = args.connect
    if args.listen:
        zenoh["listen"] = args.listen
    if args.mode:
        zenoh["mode"] = args.mode
    out: dict[str, Any] = {"zenoh": zenoh} if zenoh else {}
    if args.robot:
        out["robot"] = args.robot
    return out


def settings_from_args(cls: type[S], service: str, args: argparse.Namespace, extra: dict[str, Any] | None = None) -> S:
    """Settings from --config (or TIMESIGHT_CONFIG), the environment, the common flags and ``extra``."""

    path = args.config or (Path(os.environ["TIMESIGHT_CONFIG"]) if os.environ.get("TIMESIGHT_CONFIG") else None)
    overrides = cli_overrides(args)
    for key, value in (extra or {}).items():
        if isinstance(value, dict):
            overrides.setdefault(key, {}).update(value)
        else:
            overrides[key] = value
    return load_settings(cls, service, path, overrides=overrides)


def run_service(
    name: str, settings: CommonSettings, body: Callable[[Bus, Any], None], declare_alive: bool = True
) -> int:
    """Open the bus, declare ``{prefix}/{robot}/alive/{name}``, run ``body(bus, stop)`` until stopped.

    The token means "ready": a service whose set-up takes time (loading a model, declaring its
    subscriptions) passes ``declare_alive=False`` and calls ``bus.declare_alive(name)`` itself once ready.
    """
    setup_logging(settings.log_level)
    log = logging.getLogger(f"timesight.{name}")
    stop = stop_on_signals()
    with Bus.open(settings) as bus:
        if declare_alive:
            bus.declare_alive(name)
        log.info(
            "%s up for robot %s (zenoh %s, connect=%s)",
            name,
            settings.robot,
            settings.zenoh.mode,
            settings.zenoh.connect,
        )
        body(bus, stop)
    log.info("%s stopped", name)
    return 0


def serve_http(app: Any, host: str, port: int, stop: threading.Event) -> None:
    """Serve an ASGI app with uvicorn until ``stop`` is set (blocks).

    uvicorn runs in a thread so that our own SIGINT/SIGTERM handling (``stop_on_signals``) stays in
    charge: in the main thread uvicorn re-raises the signal after shutting down, which would kill the
    process before it releases its Zenoh session and database. Raises RuntimeError if it cannot serve.
    """
    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", timeout_graceful_shutdown=1))
    thread = threading.Thread(target=server.run, name="http", daemon=True)
    thread.start()
    while not stop.is_set() and thread.is_alive():
        stop.wait(0.2)
    server.should_exit = True
    thread.join(timeout=10)
    if not server.started and not stop.is_set():
        raise RuntimeError(f"could not serve HTTP on {host}:{port} (is the port in use?)")


def is_loopback(host: str) -> bool:
    """True when an HTTP bind address only accepts connections from this host."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost may resolve to any interface


def check_http_token(setting: str, token: str, host: str, open_without_token: bool) -> None:
    """Refuse (ConfigError) a placeholder token, and an empty one on a non-loopback ``host`` when the
    endpoints it guards are open without it (``open_without_token``); ``setting`` names the variable."""
    if token and (_PLACEHOLDER.fullmatch(token.strip()) or token != token.strip()):
        raise ConfigError(f"{setting} is a placeholder or has blanks around it: set a random secret")
    if not token and open_without_token and not is_loopback(host):
        raise ConfigError(
            f"HTTP on {host} exposes endpoints that change the robot's work to the network: set {setting}, "
            "or bind http_host to 127.0.0.1"
        )


def token_matches(given: str, expected: str) -> bool:
    """Constant-time comparison of a presented bearer token with the configured one."""
    return hmac.compare_digest(given.encode("utf-8", "surrogateescape"), expected.encode("utf-8", "surrogateescape"))


# The largest request body any of our endpoints takes (an instruction is at most 1000 characters); a larger
# one is answered 413 before it is read (FastAPI's max_body_size counts the chunks as they are read).
MAX_HTTP_BODY_BYTES = 64 * 1024


class DeclaredBodyLimit:
    """ASGI middleware: a request that declares a Content-Length over ``max_bytes`` is answered 413 without
    running its endpoint (FastAPI's limit acts when the body is read, so an endpoint reading none would run)."""

    def __init__(self, app: Any, max_bytes: int = MAX_HTTP_BODY_BYTES) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        declared = dict(scope.get("headers", ())).get(b"content-length", b"")
        if scope["type"] != "http" or not declared.isdigit() or int(declared) <= self.max_bytes:
            await self.app(scope, receive, send)
            return
        body = json.dumps({"detail": f"a body of {int(declared)} bytes is over the limit of {self.max_bytes}"})
        headers = [(b"content-type", b"application/json"), (b"connection", b"close")]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body.encode()})


def harden_http(app: Any) -> None:
    """What every FastAPI app of ours adds (with ``FastAPI(max_body_size=MAX_HTTP_BODY_BYTES)``): the
    declared-length check, and 422s that render any input they echo: a lone surrogate ("\\ud800") in a JSON
    string cannot be encoded as UTF-8, which FastAPI's own handler turns into a 500; here it is escaped."""
    from fastapi.encoders import jsonable_encoder
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import Response

    async def invalid_request(request: Any, exc: RequestValidationError) -> Response:
        detail = jsonable_encoder(exc.errors())
        return Response(json.dumps({"detail": detail}), status_code=422, media_type="application/json")

    app.add_exception_handler(RequestValidationError, invalid_request)
    app.add_middleware(DeclaredBodyLimit)


def idle(bus: Bus, stop: Any) -> None:
    """Body of a service that only holds its liveliness token."""
    stop.wait()
