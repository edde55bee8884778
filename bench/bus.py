"""Bus benchmark: RGBDFrame and Detections between two processes through a router, typed vs raw put.

Run: .venv/bin/python bench/bus.py [--frames 300] [--detections 400]
Writes bench/results/bus.json (rgbd_fps, rgbd_overhead_ratio, detections_p99_ms, ...) and bus.png.

Three processes: a router, this sender, and a receiver subprocess. For each payload the sender
runs the same schedule on two paths: a raw ``put`` of the already-encoded bytes (baseline: what Zenoh
alone costs) and the typed path (msgspec encode -> publisher -> subscriber -> msgspec decode with
validation). Latency = receive time (after decode) minus send time, on this host's clock. Each
measurement runs in blocks ordered raw, typed, typed, raw (``--rounds`` times), so a host that slows
down or speeds up during the run weighs on both paths alike; every path's figure pools its blocks.
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import NamedTuple

import msgspec
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.supervisor import free_port, wait_for_port  # noqa: E402
from shared.bus import Bus, codec_for  # noqa: E402
from shared.config import CommonSettings, ZenohSettings  # noqa: E402
from shared.messages import Detections, RGBDFrame  # noqa: E402
from shared.topics import DETECTIONS, RGBD  # noqa: E402
from tests.shared.factories import detections, rgbd_frame  # noqa: E402

RESULTS = ROOT / "bench" / "results"
RAW_KEYS = {"rgbd": "bench/raw/rgbd", "detections": "bench/raw/detections", "burst": "bench/raw/burst"}
ABBA = ("raw", "typed", "typed", "raw")


def settings(endpoint: str) -> CommonSettings:
    return CommonSettings(robot="bench", zenoh=ZenohSettings(mode="client", connect=[endpoint]))


def receiver(endpoint: str) -> None:
    """Subprocess: record (path:kind, sent_ns, received_ns) until told to stop, then print JSON."""
    times: dict[str, list[tuple[int, int]]] = {f"{p}:{k}": [] for p in ("raw", "typed") for k in RAW_KEYS}
    lock = threading.Lock()
    done = threading.Event()

    def record(name: str, sent_ns: int) -> None:
        now = time.time_ns()
        with lock:
            times[name].append((sent_ns, now))

    with Bus.open(settings(endpoint)) as bus:
        for kind, key in RAW_KEYS.items():

            def on_raw(sample: object, kind: str = kind) -> None:
                sample.payload.to_bytes()  # type: ignore[attr-defined]
                (sent,) = struct.unpack("<q", sample.attachment.to_bytes())  # type: ignore[attr-defined]
                record(f"raw:{kind}", sent)

            bus._owned.append(bus.session.declare_subscriber(key, on_raw))
        bus.subscribe(RGBD, lambda m: record("typed:rgbd", m.stamp_ns))
        bus.subscribe(DETECTIONS, lambda m: record("typed:detections", m.stamp_ns))
        bus.subscribe(RGBD, lambda m: record("typed:burst", m.stamp_ns), robot="burst")
        bus._owned.append(bus.session.declare_subscriber("bench/stop", lambda s: done.set()))
        bus.declare_alive("bench-receiver")
        done.wait(600)
    with lock:
        print(json.dumps(times), flush=True)


def pct(values: list[int], q: float) -> float:
    return float(np.percentile(np.asarray(values) / 1e6, q)) if values else float("nan")


def run(args: argparse.Namespace) -> dict[str, object]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "services", "router", "--listen", endpoint], cwd=ROOT)
    recv = None
    try:
        if not wait_for_port(port, 60):
            raise RuntimeError("the router did not start")
        recv = subprocess.Popen(
            [sys.executable, __file__, "--receiver", endpoint], cwd=ROOT, stdout=subprocess.PIPE, text=True
        )
        with Bus.open(settings(endpoint)) as bus:
            if bus.wait_for_services({"bench-receiver"}, 20):
                raise RuntimeError("receiver did not come up")
            time.sleep(0.3)
            frame_pub, det_pub = bus.publisher(RGBD), bus.publisher(DETECTIONS)
            raw_rgbd = bus.session.declare_publisher(RAW_KEYS["rgbd"], **_qos(RGBD))
            raw_det = bus.session.declare_publisher(RAW_KEYS["detections"], **_qos(DETECTIONS))
            raw_burst = bus.session.declare_publisher(RAW_KEYS["burst"], **_qos(RGBD))
            burst_pub = bus.publisher(RGBD, robot="burst")
            frame, det = rgbd_frame(), detections(30)
            frame_bytes = codec_for(RGBDFrame).encode(frame)
            det_bytes = codec_for(Detections).encode(det)
            codec_us = _codec_costs(frame, det)

            order = ABBA * args.rounds
            blocks = len(order) // 2  # blocks per path
            print(f"rgbd: {len(frame_bytes) / 1e6:.2f} MB per frame, {args.frames} frames per path at {args.fps} Hz")
            period = 1.0 / args.fps
            for b, path in enumerate(order):
                t0 = time.perf_counter()
                for i in range(args.frames // blocks):
                    _pace(t0, i, period)
                    if path == "raw":
                        raw_rgbd.put(frame_bytes, attachment=struct.pack("<q", time.time_ns()))
                    else:
                        frame_pub.put(msgspec.structs.replace(frame, seq=i, stamp_ns=time.time_ns()))
                _progress(f"  rgbd block {b + 1}/{len(order)} ({path}) sent")
            print(f"detections: {len(det_bytes)} B, {args.detections} messages per path, paced at 200 Hz")
            for b, path in enumerate(order):
                t0 = time.perf_counter()
                for i in range(args.detections // blocks):
                    _pace(t0, i, 1 / 200)
                    if path == "raw":
                        raw_det.put(det_bytes, attachment=struct.pack("<q", time.time_ns()))
                    else:
                        det_pub.put(msgspec.structs.replace(det, seq=i, stamp_ns=time.time_ns()))
                _progress(f"  detections block {b + 1}/{len(order)} ({path}) sent")
            bursts = [_burst(path, frame, frame_bytes, raw_burst, burst_pub, args.burst) for path in order]
            time.sleep(0.5)
            bus.session.put("bench/stop", b"")
        out, _ = recv.communicate(timeout=60)
    finally:
        if recv and recv.poll() is None:
            recv.kill()
        router.terminate()
        router.wait(10)
    times: dict[str, list[tuple[int, int]]] = json.loads(out)
    lat = {name: [received - sent for sent, received in pairs] for name, pairs in times.items()}
    result: dict[str, object] = {
        "rgbd_bytes": len(frame_bytes),
        "detections_bytes": len(det_bytes),
        "rgbd_paced_hz": args.fps,
        "rgbd_received": {p: len(lat[f"{p}:rgbd"]) for p in ("raw", "typed")},
        "rgbd_p50_ms": {p: pct(lat[f"{p}:rgbd"], 50) for p in ("raw", "typed")},
        "rgbd_p99_ms": {p: pct(lat[f"{p}:rgbd"], 99) for p in ("raw", "typed")},
        "detections_p50_ms": pct(lat["typed:detections"], 50),
        "detections_p99_ms": pct(lat["typed:detections"], 99),
        "detections_raw_p99_ms": pct(lat["raw:detections"], 99),
        "codec_us": codec_us,
        "burst_frames": args.burst,
        "burst_order": list(order),
        "burst_sent_fps": {p: _mean([b.sent_fps for b in bursts if b.path == p]) for p in ("raw", "typed")},
    }
    # Received rate of each back-to-back burst: frames that arrived / (last arrival - first send); a path's
    # rate pools its bursts (all frames received over all their spans).
    per_burst: dict[str, list[float]] = {"raw": [], "typed": []}
    received = dict.fromkeys(("raw", "typed"), 0)
    span = dict.fromkeys(("raw", "typed"), 0.0)
    for b in bursts:
        got = [(s, r) for s, r in times[f"{b.path}:burst"] if b.first_sent_ns <= s <= b.last_sent_ns]
        span_s = (max(r for _, r in got) - b.first_sent_ns) / 1e9 if got else 0.0
        per_burst[b.path].append(len(got) / span_s if span_s > 0 else 0.0)
        received[b.path] += len(got)
        span[b.path] += span_s
    burst_fps = {p: received[p] / span[p] if span[p] > 0 else 0.0 for p in ("raw", "typed")}
    result["burst_fps"] = burst_fps
    result["burst_fps_per_burst"] = per_burst
    result["burst_received"] = received
    result["rgbd_fps"] = burst_fps["typed"]
    result["rgbd_overhead_ratio"] = burst_fps["raw"] / burst_fps["typed"] if burst_fps["typed"] else float("inf")
    result["rgbd_codec_share_of_raw_latency"] = (
        (codec_us["rgbd_encode"] + codec_us["rgbd_decode"])
        / 1000
        / max(
            result["rgbd_p50_ms"]["raw"],
            1e-9,  # type: ignore[index]
        )
    )
    return result


class Burst(NamedTuple):
    path: str
    first_sent_ns: int
    last_sent_ns: int
    sent_fps: float


def _burst(path: str, frame: RGBDFrame, frame_bytes: bytes, raw_pub: object, typed_pub: object, n: int) -> Burst:
    """Send n frames back to back on one path; returns the window of send stamps and the sender's put rate."""
    first = time.time_ns()
    t0 = time.perf_counter()
    for i in range(n):
        if path == "raw":
            raw_pub.put(frame_bytes, attachment=struct.pack("<q", time.time_ns()))  # type: ignore[attr-defined]
        else:
            typed_pub.put(msgspec.structs.replace(frame, seq=i, stamp_ns=time.time_ns()))  # type: ignore[attr-defined]
    fps = n / (time.perf_counter() - t0)
    last = time.time_ns()
    _progress(f"  {path} burst of {n} sent at {fps:.0f} frames/s")
    time.sleep(0.5)
    return Burst(path, first, last, fps)


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else float("nan")


def _codec_costs(frame: RGBDFrame, det: Detections) -> dict[str, float]:
    out = {}
    for name, msg in (("rgbd", frame), ("detections", det)):
        codec = codec_for(type(msg))
        data = codec.encode(msg)
        for op, fn in (("encode", lambda c=codec, m=msg: c.encode(m)), ("decode", lambda c=codec, d=data: c.decode(d))):
            n = 200
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            out[f"{name}_{op}"] = (time.perf_counter() - t0) / n * 1e6
    return out


def _qos(topic: object) -> dict:
    from shared.bus import QoS

    return dict(QoS[topic.delivery])  # type: ignore[attr-defined]


def _pace(t0: float, i: int, period: float) -> None:
    delay = t0 + i * period - time.perf_counter()
    if delay > 0:
        time.sleep(delay)


def _progress(text: str) -> None:
    print(text, flush=True)


def plot(result: dict, latencies_png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    paths = ["raw", "typed"]
    axes[0].bar(paths, [result["burst_fps"][p] for p in paths], color=["#999", "#3a7"])
    axes[0].axhline(30, color="r", ls="--", label="target 30 fps")
    axes[0].set_title("RGB-D 640x480 frames/s (burst, through router)")
    axes[0].legend()
    x = np.arange(2)
    axes[1].bar(x - 0.2, [result["rgbd_p50_ms"][p] for p in paths], 0.4, label="p50")
    axes[1].bar(x + 0.2, [result["rgbd_p99_ms"][p] for p in paths], 0.4, label="p99")
    axes[1].set_xticks(x, paths)
    axes[1].set_title(f"RGB-D latency ms (paced {result['rgbd_paced_hz']} Hz)")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(latencies_png, dpi=100)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=300, help="paced RGB-D frames per path")
    ap.add_argument("--fps", type=float, default=30.0, help="pacing of the latency run")
    ap.add_argument("--detections", type=int, default=400, help="Detections messages per path")
    ap.add_argument("--burst", type=int, default=300, help="back-to-back frames per burst for throughput")
    ap.add_argument("--rounds", type=int, default=1, help="raw, typed, typed, raw block cycles per measurement")
    ap.add_argument("--receiver", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.receiver:
        receiver(args.receiver)
        return 0
    result = run(args)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "bus.json").write_text(json.dumps(result, indent=2))
    plot(result, RESULTS / "bus.png")
    print(json.dumps({k: result[k] for k in ("rgbd_fps", "rgbd_overhead_ratio", "detections_p99_ms")}, indent=2))
    print(f"rgbd latency p50 raw/typed: {result['rgbd_p50_ms']}, received {result['rgbd_received']}")
    print(f"codec cost (us): {result['codec_us']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
