"""Drop counters: every drop counted by key and cause, at most one warning per key and cause a minute."""

from __future__ import annotations

import logging

import pytest

from shared.bus import DROP_LOG_INTERVAL_S, BusMetrics


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


def test_a_flood_of_bad_samples_gives_one_warning_per_cause_and_interval(caplog: pytest.LogCaptureFixture) -> None:
    clock = Clock()
    metrics = BusMetrics(clock)
    with caplog.at_level(logging.DEBUG, "timesight.bus"):
        for i in range(1000):
            metrics.count_dropped("perception/detections", "over_limit", f"sample {i}")
            metrics.count_dropped("perception/detections", "invalid", f"sample {i}")
            clock.now += 0.01  # 1000 samples over 10 s
        assert len(warnings(caplog)) == 2
        assert "over_limit" in warnings(caplog)[0] and "sample 0" in warnings(caplog)[0]
        clock.now += DROP_LOG_INTERVAL_S
        metrics.count_dropped("perception/detections", "over_limit", "sample 1000")
    assert len(warnings(caplog)) == 3
    assert "dropped 1000 samples on perception/detections (over_limit)" in warnings(caplog)[-1]
    assert "(1001 in all), the latest: sample 1000" in warnings(caplog)[-1]
    assert metrics.snapshot()["dropped"] == {
        "perception/detections:over_limit": 1001,
        "perception/detections:invalid": 1000,
    }


def test_overwritten_frames_are_counted_but_not_warned(caplog: pytest.LogCaptureFixture) -> None:
    metrics = BusMetrics(Clock())
    with caplog.at_level(logging.DEBUG, "timesight.bus"):
        metrics.count_dropped("sensors/rgbd", "overwritten", "a newer sample replaced it")
    assert warnings(caplog) == []
    assert metrics.snapshot()["dropped"] == {"sensors/rgbd:overwritten": 1}
