"""A burst of maximal valid Detections through a real router: the map store's queue and memory stay bounded."""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
import numpy as np
import psutil
import pytest
import zenoh

from services.mapstore.synthetic import Renderer, look_at
from shared.bus import codec_for
from shared.limits import MAX_ENTITIES, MAX_POINTS
from shared.messages import Detections
from shared.topics import DETECTIONS
from tests.mapstore.test_service import BOTTLE, EYE, TABLE, MapstoreProc, client, wait_for

pytestmark = pytest.mark.integration

BURST = 150  # 1.8 MB each: 270 MB of Detections, sent faster than a map store maps them
CAP = 64  # CoreSettings.max_entities_per_frame's default


def maximal(seq: int) -> Detections:
    """The table scene grown to the message limits: MAX_ENTITIES entities of MAX_POINTS points each."""
    frame = Renderer().render([TABLE, BOTTLE], look_at(EYE, (1.45, 1.45, 0.7)), np.random.default_rng(seq), seq=seq,
                              stamp_ns=time.time_ns())  # fmt: skip
    entities = []
    for i in range(MAX_ENTITIES):
        e = frame.entities[i % len(frame.entities)]
        points = np.resize(np.frombuffer(e.points, dtype=np.float32).reshape(-1, 3), (MAX_POINTS, 3))
        entities.append(msgspec.structs.replace(e, index=i, score=0.5 + 0.4 * (i % 7) / 7, points=points.tobytes()))
    return msgspec.structs.replace(frame, entities=entities, relations=[])


def rss_mb(pid: int) -> float:
    """The map store's resident memory: its HTTP process and its mapping process."""
    proc = psutil.Process(pid)
    return sum(p.memory_info().rss for p in [proc, *proc.children(recursive=True)]) / 2**20


def detections_metrics(ms: MapstoreProc) -> dict[str, float]:
    """received, dropped by cause, queued and entities over the frame cap, from the map store's /metrics."""
    out: dict[str, float] = {}
    for line in ms.get("/metrics/", follow_redirects=True).text.splitlines():
        if line.startswith("#") or " " not in line:
            continue
        name, value = line.rsplit(" ", 1)
        if DETECTIONS.suffix in name and name.startswith("timesight_bus_received_total"):
            out["received"] = float(value)
        elif DETECTIONS.suffix in name and name.startswith("timesight_bus_dropped_total"):
            out[name.split('cause="', 1)[1].split('"', 1)[0]] = float(value)
        elif name in ("timesight_map_queued", "timesight_map_entities_over_frame_cap"):
            out[name] = float(value)
    return out


def test_a_burst_of_maximal_detections_is_mapped_latest_first_in_bounded_memory(
    router: str, spawn: object, tmp_path: Path
) -> None:
    ms = MapstoreProc(spawn, router, tmp_path / "map.sqlite")
    ms.wait_ready()
    codec = codec_for(Detections)
    payloads = [codec.encode(maximal(seq)) for seq in range(8)]
    idle_mb = peak_mb = rss_mb(ms.proc.popen.pid)
    queued_max = 0.0
    with client(router) as bus:
        # BLOCK: every sample reaches the map store, so what it did with each one can be counted
        pub = bus.session.declare_publisher(
            bus.key(DETECTIONS), encoding=zenoh.Encoding(codec.encoding),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )  # fmt: skip
        wait_for(lambda: pub.matching_status.matching, 10)  # type: ignore[attr-defined]
        for i in range(BURST):
            pub.put(payloads[i % len(payloads)])
            if i % 10 == 0:
                peak_mb = max(peak_mb, rss_mb(ms.proc.popen.pid))
                queued_max = max(queued_max, detections_metrics(ms).get("timesight_map_queued", 0.0))
        pub.undeclare()  # type: ignore[no-untyped-call]

    def settled() -> bool:
        m = detections_metrics(ms)
        done = m.get("received", 0) == BURST and m["timesight_map_queued"] == 0
        return done and m.get("overwritten", 0) + ms.get("/healthz").json()["frames_applied"] == BURST

    wait_for(settled, 120)
    peak_mb = max(peak_mb, rss_mb(ms.proc.popen.pid))
    m = detections_metrics(ms)
    applied = ms.get("/healthz").json()["frames_applied"]
    # the map store mapped the newest frames and counted each one a newer frame pushed out of its queue
    assert m["overwritten"] > 0, "the burst never outran mapping: the test did not exercise the bound"
    assert applied >= 1 and set(m) == {"received", "overwritten", "timesight_map_queued",
                                       "timesight_map_entities_over_frame_cap"}  # fmt: skip
    assert queued_max <= 2
    # each mapped frame took its CAP best-scored entities and counted the rest
    assert m["timesight_map_entities_over_frame_cap"] == applied * (MAX_ENTITIES - CAP)
    # 270 MB went through; a queue holding them would have kept them
    assert peak_mb - idle_mb < 150, f"RSS {idle_mb:.0f} -> {peak_mb:.0f} MB"
    assert {o["label"] for o in ms.get("/objects").json()} <= {"table", "bottle"}
