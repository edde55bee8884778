"""Prometheus export of what every service counts: bus samples received and dropped, HTTP rejections."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client import Counter
from prometheus_client.core import CounterMetricFamily
from prometheus_client.registry import Collector, CollectorRegistry

from shared.bus import BusMetrics

Counts = dict[str, dict[str, int]]  # BusMetrics.snapshot()
log = logging.getLogger("timesight.http")


class BusCollector(Collector):
    """Reads :class:`BusMetrics` at scrape time, plus ``extra()`` counts (another process's session)."""

    def __init__(self, metrics: BusMetrics, extra: Callable[[], Counts] | None = None) -> None:
        self.metrics = metrics
        self.extra = extra

    def collect(self) -> Iterator[CounterMetricFamily]:
        snap: dict[str, Any] = self.metrics.snapshot()
        if self.extra is not None:
            for kind, counts in self.extra().items():
                for name, n in counts.items():
                    snap[kind][name] = snap[kind].get(name, 0) + n
        received = CounterMetricFamily("timesight_bus_received", "samples received", labels=["key"])
        for key, n in snap["received"].items():
            received.add_metric([key], n)
        dropped = CounterMetricFamily("timesight_bus_dropped", "samples dropped", labels=["key", "cause"])
        for name, n in snap["dropped"].items():
            key, cause = name.rsplit(":", 1)
            dropped.add_metric([key, cause], n)
        yield received
        yield dropped


def register_bus(metrics: BusMetrics, registry: CollectorRegistry, extra: Callable[[], Counts] | None = None) -> None:
    registry.register(BusCollector(metrics, extra))


class HttpRejections:
    """ASGI middleware: every 4xx and 5xx answer is counted by route and status in
    ``timesight_http_rejected_total``, and the first of each (route, status) in ``log_every_s`` is logged
    with its reason and the count since the last such line (a hostile client cannot flood the log)."""

    def __init__(self, app: Any, registry: CollectorRegistry, log_every_s: float = 60.0) -> None:
        self.app = app
        self.counter = Counter(
            "timesight_http_rejected", "HTTP answers >= 400 by route and status", ["route", "status"],
            registry=registry,
        )  # fmt: skip
        self.log_every_s = log_every_s
        self._last_logged: dict[tuple[str, int], float] = {}
        self._unlogged: dict[tuple[str, int], int] = {}

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 0
        reason = b""

        async def watch(message: dict[str, Any]) -> None:
            nonlocal status, reason
            if message["type"] == "http.response.start":
                status = message["status"]
            elif message["type"] == "http.response.body" and status >= 400 and len(reason) < 200:
                reason += message.get("body", b"")[: 200 - len(reason)]
            await send(message)

        try:
            await self.app(scope, receive, watch)
        except Exception as e:  # answered outside: the body limit's 413, or ServerErrorMiddleware's 500
            why = reason.decode("utf-8", "replace") or repr(e)
            self._count(scope, status if status >= 400 else getattr(e, "status_code", 500), why)
            raise
        if status >= 400:
            self._count(scope, status, reason.decode("utf-8", "replace"))

    def _count(self, scope: dict[str, Any], status: int, reason: str) -> None:
        route = getattr(scope.get("route"), "path", "unmatched")
        self.counter.labels(route, str(status)).inc()
        key = (route, status)
        now = time.monotonic()
        if now - self._last_logged.get(key, -self.log_every_s) < self.log_every_s:
            self._unlogged[key] = self._unlogged.get(key, 0) + 1
            return
        self._last_logged[key] = now
        more = self._unlogged.pop(key, 0)
        level = logging.ERROR if status == 500 else logging.INFO  # a 503 (not ready) is the design working
        log.log(level, "HTTP %d on %s %s: %s%s", status, scope.get("method"), route, reason,
                f" ({more} more since the last line)" if more else "")  # fmt: skip
