"""Prometheus export of the bus counters every service keeps (received and dropped samples)."""

from __future__ import annotations

from collections.abc import Iterator

from prometheus_client.core import CounterMetricFamily
from prometheus_client.registry import Collector, CollectorRegistry

from shared.bus import BusMetrics


class BusCollector(Collector):
    """Reads :class:`BusMetrics` at scrape time."""

    def __init__(self, metrics: BusMetrics) -> None:
        self.metrics = metrics

    def collect(self) -> Iterator[CounterMetricFamily]:
        snap = self.metrics.snapshot()
        received = CounterMetricFamily("timesight_bus_received", "samples received", labels=["key"])
        for key, n in snap["received"].items():
            received.add_metric([key], n)
        dropped = CounterMetricFamily("timesight_bus_dropped", "samples dropped", labels=["key", "cause"])
        for name, n in snap["dropped"].items():
            key, cause = name.rsplit(":", 1)
            dropped.add_metric([key, cause], n)
        yield received
        yield dropped


def register_bus(metrics: BusMetrics, registry: CollectorRegistry) -> None:
    registry.register(BusCollector(metrics))
