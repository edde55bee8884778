"""Prometheus export of the bus counters every service keeps (received and dropped samples)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client.core import CounterMetricFamily
from prometheus_client.registry import Collector, CollectorRegistry

from shared.bus import BusMetrics

Counts = dict[str, dict[str, int]]  # BusMetrics.snapshot()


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
