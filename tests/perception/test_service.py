"""The perception service in a subprocess, fed over a real router: detections, bad input, load, isolation."""

from __future__ import annotations

import math
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh

from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.images import encode_rgb
from shared.messages import Detections, RGBDFrame
from shared.topics import DETECTIONS, RGBD
from tests.perception.colour_model import write_colour_model
from tests.perception.scenes import camera_pose, render_boxes

pytestmark = pytest.mark.integration

T = camera_pose((0.0, 0.0, 1.2), yaw=0.0, pitch=0.5)
BOTTLE = ((1.5, 0.2, 0.85), (0.08, 0.08, 0.25), (30, 60, 200))
CUP = ((1.4, -0.3, 0.8), (0.1, 0.1, 0.12), (200, 30, 30))


@pytest.fixture(scope="module")
def colour_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_colour_model(tmp_path_factory.mktemp("model") / "colour.onnx")


def start(spawn: object, router: str, model: Path, robot: str = "r1", port: int = 0) -> object:
    env = {"TIMESIGHT_PERCEPTION__METRICS_PORT": str(port)} if port else None
    return spawn(["perception", "--connect", router, "--robot", robot, "--model", str(model)], env)  # type: ignore[operator]


def bus_for(router: str, robot: str = "r1") -> Bus:
    return Bus.open(CommonSettings(robot=robot, zenoh=ZenohSettings(mode="client", connect=[router])))


def wait_alive(bus: Bus, proc: object, robot: str = "r1") -> None:
    assert bus.wait_for_services({"perception"}, 30, robot=robot) == set(), proc.log()  # type: ignore[attr-defined]


def put_blocking(bus: Bus, payload: bytes, robot: str | None = None) -> None:
    """Put raw bytes on the frames key with congestion BLOCK: a test must not lose a sample to congestion."""
    bus.session.put(bus.key(RGBD, robot), payload, congestion_control=zenoh.CongestionControl.BLOCK)


def exchange(bus: Bus, frame: RGBDFrame, box: object, timeout_s: float = 10.0) -> Detections | None:
    put_blocking(bus, msgspec.msgpack.encode(frame), frame.robot)
    return box.get(timeout=timeout_s)  # type: ignore[attr-defined,no-any-return]


def test_frames_become_map_frame_detections(router: str, spawn: object, colour_model: Path) -> None:
    proc = start(spawn, router, colour_model)
    with bus_for(router) as bus:
        box = bus.inbox(DETECTIONS)
        wait_alive(bus, proc)
        det = exchange(bus, render_boxes(T, [BOTTLE, CUP], seq=3), box)
        assert det is not None, proc.log()  # type: ignore[attr-defined]
        assert det.seq == 3 and det.model == "colour-test"
        by_label = {e.label: e for e in det.entities}
        assert set(by_label) == {"bottle", "cup"}
        np.testing.assert_allclose(by_label["bottle"].centroid, BOTTLE[0], atol=0.03)
        np.testing.assert_allclose(by_label["cup"].centroid, CUP[0], atol=0.03)
        assert by_label["bottle"].attributes["colour"] == "blue"
        assert {r.predicate for r in det.relations} == {"next to"}
        assert {"decode", "inference", "postprocess", "nodes", "total"} <= set(det.timings_ms)
        assert (det.depth_coarse.width, det.depth_coarse.height) == (80, 60)
        # An empty view is published too.
        empty = exchange(bus, render_boxes(T, [], seq=4), box)
        assert empty is not None and empty.seq == 4 and empty.entities == []


def raw_frame(frame: RGBDFrame, **changes: object) -> bytes:
    """Encode a frame with fields changed behind the struct's back (what a buggy bridge might send)."""
    data = msgspec.structs.asdict(frame)
    data["camera"] = msgspec.structs.asdict(frame.camera)
    data.update(changes)
    return msgspec.msgpack.encode(data)


def test_a_model_the_contract_refuses_stops_the_service_with_its_reason(
    router: str, spawn: object, tmp_path: Path
) -> None:
    bad = tmp_path / "not_a_model.onnx"
    bad.write_bytes(b"this is not a protobuf")
    proc = start(spawn, router, bad)
    assert proc.popen.wait(60) == 2  # type: ignore[attr-defined]
    log = proc.log()  # type: ignore[attr-defined]
    assert f"model file {bad} is not a loadable ONNX model" in log and "Traceback" not in log, log


def test_bad_frames_are_dropped_with_a_reason_and_the_service_goes_on(
    router: str, spawn: object, colour_model: Path
) -> None:
    import httpx

    from tests.conftest import free_port

    port = free_port()
    proc = start(spawn, router, colour_model, port=port)
    good = render_boxes(T, [BOTTLE], seq=1)
    nan_pose = list(good.T_map_camera)
    nan_pose[3] = math.nan
    sheared = list(good.T_map_camera)
    sheared[1] += 0.5
    jpeg = encode_rgb(np.frombuffer(good.rgb, np.uint8).reshape(480, 640, 3), "jpeg")
    bad = {
        "wrong_size_depth": raw_frame(good, depth=good.depth[:1000]),
        "unknown_encoding": raw_frame(good, rgb_encoding="bgr16"),
        "nan_pose": raw_frame(good, T_map_camera=nan_pose),
        "non_rigid_pose": raw_frame(good, T_map_camera=sheared),
        "all_zero_depth": raw_frame(good, depth=bytes(len(good.depth))),
        "truncated_jpeg": raw_frame(good, rgb_encoding="jpeg", rgb=jpeg[: len(jpeg) // 2]),
    }

    def dropped() -> dict[str, float]:
        out = {}
        for line in httpx.get(f"http://127.0.0.1:{port}/metrics", timeout=5).text.splitlines():
            if line.startswith("timesight_bus_dropped_total{"):
                labels = dict(kv.split("=") for kv in line.split("{")[1].split("}")[0].split(","))
                out[labels["cause"].strip('"')] = float(line.rsplit(" ", 1)[1])
        return out

    with bus_for(router) as bus:
        box = bus.inbox(DETECTIONS)
        wait_alive(bus, proc)
        for i, (name, payload) in enumerate(bad.items()):
            put_blocking(bus, payload)
            deadline = time.monotonic() + 10
            while sum(dropped().values()) < i + 1 and time.monotonic() < deadline:
                time.sleep(0.05)
            # The next valid frame is still processed: the service neither died nor stalled.
            det = exchange(bus, msgspec.structs.replace(good, seq=100 + i), box)
            assert det is not None and det.seq == 100 + i, f"after {name}: {proc.log()}"  # type: ignore[attr-defined]
        counts = dropped()
    assert counts == {"invalid": 4, "empty_depth": 1, "bad_image": 1}  # invalid: size, encoding, NaN, non-rigid
    assert proc.popen.poll() is None  # type: ignore[attr-defined]
    log = proc.log()  # type: ignore[attr-defined]
    # One line per cause (the first of each), so a flood of bad frames cannot flood the log.
    assert "depth buffer has" in log and "could not be decoded" in log and "no valid depth" in log


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


@pytest.mark.slow
def test_ten_hertz_for_a_while_with_bounded_memory_and_no_backlog(
    router: str, spawn: object, colour_model: Path
) -> None:
    proc = start(spawn, router, colour_model)
    frames = [render_boxes(T, [BOTTLE, CUP], seq=i) for i in range(10)]
    with bus_for(router) as bus:
        box = bus.inbox(DETECTIONS)
        wait_alive(bus, proc)
        pub = bus.publisher(RGBD)
        latencies: list[float] = []
        rss: list[int] = []
        t0 = time.monotonic()
        for i in range(120):  # 12 s at 10 Hz
            time.sleep(max(0.0, t0 + i * 0.1 - time.monotonic()))
            pub.put(msgspec.structs.replace(frames[i % 10], seq=i, stamp_ns=time.time_ns()))
            while (det := box.get(timeout=0)) is not None:
                latencies.append((time.time_ns() - det.stamp_ns) / 1e6)
            if i % 20 == 0:
                rss.append(rss_kb(proc.popen.pid))  # type: ignore[attr-defined]
        while (det := box.get(timeout=2)) is not None:
            latencies.append((time.time_ns() - det.stamp_ns) / 1e6)
    assert len(latencies) >= 100, f"only {len(latencies)} of 120 frames came back"
    # No backlog: the last frames are answered as fast as the first ones.
    assert np.median(latencies[-20:]) < 3 * max(np.median(latencies[:20]), 50.0)
    assert rss[-1] - rss[1] < 50_000, f"RSS grew from {rss[1]} to {rss[-1]} kB"


def test_a_second_instance_for_another_robot_does_not_cross_streams(
    router: str, spawn: object, colour_model: Path
) -> None:
    p1 = start(spawn, router, colour_model, robot="r1")
    p2 = start(spawn, router, colour_model, robot="r2")
    with bus_for(router, "r1") as b1, bus_for(router, "r2") as b2:
        box1, box2 = b1.inbox(DETECTIONS), b2.inbox(DETECTIONS)
        wait_alive(b1, p1, "r1")
        wait_alive(b2, p2, "r2")
        det = exchange(b1, render_boxes(T, [BOTTLE], seq=7), box1)
        assert det is not None and det.robot == "r1"
        assert box2.get(timeout=1.0) is None
        det2 = exchange(b2, msgspec.structs.replace(render_boxes(T, [CUP], seq=9), robot="r2"), box2)
        assert det2 is not None and det2.seq == 9 and [e.label for e in det2.entities] == ["cup"]
        assert box1.get(timeout=1.0) is None
