"""Message limits through a real router: over-limit samples counted by cause, logged once, memory bounded."""

from __future__ import annotations

import logging
import threading
import tracemalloc

import pytest
import zenoh

from shared import limits
from shared.bus import Bus, Rejected, TypedPublisher, codec_for
from shared.messages import Detections
from shared.topics import DETECTIONS
from tests.integration.test_bus import client_settings, wait_until
from tests.shared.factories import detections
from tests.shared.oversized import OVER_LIMIT, many_entities, maximal, over_limit, too_large
from tests.shared.test_limits import DECODED_BYTES_PER_PAYLOAD_BYTE

pytestmark = pytest.mark.integration

KEY_NAME = DETECTIONS.suffix


def blocking_publisher(tx: Bus) -> TypedPublisher[Detections]:
    """Congestion BLOCK on every put: the test is about what the receiver counts, so nothing may be lost."""
    codec = codec_for(Detections)
    key = tx.key(DETECTIONS)
    raw = tx.session.declare_publisher(
        key, encoding=zenoh.Encoding(codec.encoding), congestion_control=zenoh.CongestionControl.BLOCK
    )
    publisher = TypedPublisher(raw, codec, key)
    assert publisher.wait_matched(10)
    return publisher


def test_over_limit_samples_are_counted_dropped_and_logged_once_per_cause(
    router: str, caplog: pytest.LogCaptureFixture
) -> None:
    refused = {name: over_limit(name) for name in OVER_LIMIT}
    oversized = [too_large(), many_entities(30_000)]
    with (
        caplog.at_level(logging.WARNING, "timesight.bus"),
        Bus.open(client_settings(router)) as rx,
        Bus.open(client_settings(router)) as tx,
    ):
        box = rx.inbox(DETECTIONS)
        publisher = blocking_publisher(tx)
        tracemalloc.start()
        try:
            for payload in [*refused.values(), *refused.values(), *oversized]:
                publisher._publisher.put(payload)
            n = 2 * len(refused) + len(oversized)
            assert wait_until(lambda: rx.metrics.snapshot()["received"].get(KEY_NAME) == n, 60)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        valid = detections(3, seq=7)
        publisher.put(valid)
        assert box.get(timeout=10) == valid
        assert box.get(timeout=0.2) is None
    dropped = rx.metrics.snapshot()["dropped"]
    assert dropped == {f"{KEY_NAME}:over_limit": 2 * len(refused), f"{KEY_NAME}:too_large": 2}
    sent = sum(map(len, refused.values())) * 2 + sum(map(len, oversized))
    assert sent > 40_000_000
    assert peak < 2 * 1024 * 1024, f"refusing {sent} bytes allocated {peak} bytes in Python"
    lines = [r.getMessage() for r in caplog.records if r.name == "timesight.bus"]
    assert len(lines) == 2, lines  # one per cause, however many samples
    assert any("over_limit" in line for line in lines) and any("too_large" in line for line in lines)


def test_a_few_maximal_messages_stay_within_the_memory_bound(router: str) -> None:
    payloads = [maximal(seq) for seq in range(3)]
    with Bus.open(client_settings(router)) as rx, Bus.open(client_settings(router)) as tx:
        box = rx.inbox(DETECTIONS)
        publisher = blocking_publisher(tx)
        tracemalloc.start()
        try:
            for payload in payloads:
                publisher._publisher.put(payload)
            got = [box.get(timeout=30) for _ in payloads]
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    assert [d.seq for d in got if d is not None] == [0, 1, 2]
    assert rx.metrics.snapshot()["dropped"] == {}
    # the inbox holds all three, each with the payload copy its byte fields are views of
    per_message = (1 + DECODED_BYTES_PER_PAYLOAD_BYTE) * limits.MAX_DETECTIONS_BYTES
    assert sum(map(len, payloads)) < peak <= len(payloads) * per_message, peak


def test_a_consumer_counts_the_messages_it_rejects(router: str, caplog: pytest.LogCaptureFixture) -> None:
    handled = threading.Event()

    def on_message(msg: Detections) -> None:
        if msg.seq < 5:
            raise Rejected("rejected", f"seq {msg.seq}: no room for it")
        handled.set()

    with (
        caplog.at_level(logging.WARNING, "timesight.bus"),
        Bus.open(client_settings(router)) as rx,
        Bus.open(client_settings(router)) as tx,
    ):
        rx.subscribe(DETECTIONS, on_message)
        publisher = blocking_publisher(tx)
        for seq in range(6):
            publisher.put(detections(1, seq=seq))
        assert handled.wait(10)
        rx.reject(DETECTIONS, "rejected", "a message the worker thread refused later")
    assert rx.metrics.snapshot()["dropped"] == {f"{KEY_NAME}:rejected": 6}
    lines = [r for r in caplog.records if r.name == "timesight.bus"]
    assert len(lines) == 1 and "seq 0: no room for it" in lines[0].getMessage()
    assert not lines[0].exc_info  # counted, not a traceback


def test_a_failing_handler_is_counted_with_one_traceback(router: str, caplog: pytest.LogCaptureFixture) -> None:
    handled = threading.Event()

    def on_message(msg: Detections) -> None:
        if msg.seq < 5:
            raise KeyError(msg.seq)  # a bug in the consumer
        handled.set()

    with (
        caplog.at_level(logging.WARNING, "timesight.bus"),
        Bus.open(client_settings(router)) as rx,
        Bus.open(client_settings(router)) as tx,
    ):
        rx.subscribe(DETECTIONS, on_message)
        publisher = blocking_publisher(tx)
        for seq in range(6):
            publisher.put(detections(1, seq=seq))
        assert handled.wait(10)
    assert rx.metrics.snapshot()["dropped"] == {f"{KEY_NAME}:handler_error": 5}
    lines = [r for r in caplog.records if r.name == "timesight.bus"]
    assert len(lines) == 1 and "KeyError(0)" in lines[0].getMessage()
    assert lines[0].exc_info is not None and lines[0].exc_info[0] is KeyError
