"""Perception benchmark: frame -> Detections latency and sustained throughput, pipelined vs sequential.

Run: .venv/bin/python bench/perception.py [--model PATH] [--seconds 15] [--rate 60]
Writes bench/results/perception.json (throughput_fps, latency_p50_ms, latency_p99_ms, per stage, and the
same for the sequential baseline) and perception.png.

For each mode a router and ``timesight perception`` (``--no-pipeline`` for the baseline) run as
subprocesses; this process publishes 640x480 rgb8 + 16UC1 frames rendered by the simulator (apartment)
over Zenoh. Throughput: frames published at ``--rate`` Hz, faster than the service can keep up, for
``--seconds``; the newest frame wins, so the rate of Detections coming back is what the service
sustains. The default rate is 60 Hz because at 30 Hz both modes keep up on an AVX-512 host, which then
measures the publisher, not the service's capacity. The JSON records the rate
(``rate_hz``): a throughput at or near it means the service kept up. Latency: frames paced at 5 Hz,
below capacity; receive time minus the frame's capture stamp.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.supervisor import free_port, wait_for_port  # noqa: E402
from shared.bus import Bus, Inbox, TypedPublisher  # noqa: E402
from shared.config import CommonSettings, ZenohSettings  # noqa: E402
from shared.geometry import encode_depth_16uc1, pose_to_list  # noqa: E402
from shared.messages import Detections, RGBDFrame  # noqa: E402
from shared.topics import DETECTIONS, RGBD  # noqa: E402

RESULTS = ROOT / "bench" / "results"
STAGES = ("decode", "inference", "postprocess", "nodes")


def sim_frames(n: int) -> list[RGBDFrame]:
    """Frames of the apartment's kitchen and living room as the robot's head camera sees them."""
    from services.robotsim.export import camera_for, look_at
    from services.robotsim.render import Renderer
    from services.robotsim.scene import SceneBuilder, objects_from_world
    from shared.world import load_world

    world = load_world("apartment")
    scene = SceneBuilder(world).build(objects_from_world(world))
    camera = camera_for(480, 640)
    renderer = Renderer(camera)
    rng = np.random.default_rng(0)
    views = [
        ([1.0, 2.6, 1.4], [1.2, 1.5, 0.75]),
        ([2.8, 2.2, 1.4], [3.3, 1.0, 0.9]),
        ([5.8, 2.5, 1.4], [5.5, 1.4, 0.45]),
    ]
    frames = []
    for i in range(n):
        eye, target = views[i % len(views)]
        T = look_at(eye, target)
        r = renderer.render(scene, T, noise=True, rng=rng)
        frames.append(
            RGBDFrame(
                robot="r1", seq=i, stamp_ns=0, camera=camera, T_map_camera=pose_to_list(T), rgb_encoding="rgb8",
                rgb=r.rgb.tobytes(), depth_encoding="16UC1", depth=encode_depth_16uc1(r.depth_m),
            )
        )  # fmt: skip
    return frames


def paced_stream(
    pub: TypedPublisher[RGBDFrame],
    box: Inbox[Detections],
    frames: list[RGBDFrame],
    seconds: float,
    rate_hz: float,
    first_seq: int,
) -> tuple[list[Detections], int, float]:
    """Publish ``frames`` round-robin at ``rate_hz`` for ``seconds`` (blocks), collecting what ``box`` receives
    meanwhile; returns the Detections, the frames sent and the wall seconds."""
    received: list[Detections] = []
    t0 = time.monotonic()
    i = 0
    while time.monotonic() - t0 < seconds:
        pub.put(msgspec.structs.replace(frames[i % len(frames)], seq=first_seq + i, stamp_ns=time.time_ns()))
        i += 1
        while (d := box.get(timeout=0)) is not None:
            received.append(d)
        time.sleep(max(0.0, t0 + i / rate_hz - time.monotonic()))
    return received, i, time.monotonic() - t0


def measure(
    model: str | None, pipelined: bool, frames: list[RGBDFrame], seconds: float, rate_hz: float
) -> dict[str, object]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "services", "perception", "--connect", endpoint]
    if model:
        cmd += ["--model", model]
    if not pipelined:
        cmd.append("--no-pipeline")
    procs = [subprocess.Popen([sys.executable, "-m", "services", "router", "--listen", endpoint], cwd=ROOT)]
    try:
        wait_for_port(port, 30)
        procs.append(subprocess.Popen(cmd, cwd=ROOT))
        settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[endpoint]))
        with Bus.open(settings) as bus:
            if bus.wait_for_services({"perception"}, 90):
                raise RuntimeError("perception did not come up")
            box = bus.inbox(DETECTIONS)
            pub = bus.publisher(RGBD)
            time.sleep(0.3)
            mode = "pipelined" if pipelined else "sequential"
            # warm-up
            for i in range(5):
                pub.put(msgspec.structs.replace(frames[i % len(frames)], seq=i, stamp_ns=time.time_ns()))
                box.get(timeout=30)
            # throughput: rate_hz in, count what comes back
            received, i, elapsed = paced_stream(pub, box, frames, seconds, rate_hz, first_seq=1000)
            while (d := box.get(timeout=2)) is not None:
                received.append(d)
            throughput = len(received) / elapsed
            print(f"{mode}: {len(received)} Detections for {i} frames in {elapsed:.1f} s = {throughput:.1f} frames/s")
            # latency: 5 Hz, below capacity
            latencies: list[float] = []
            stages: dict[str, list[float]] = {s: [] for s in STAGES}
            for k in range(int(seconds * 5)):
                pub.put(msgspec.structs.replace(frames[k % len(frames)], seq=5000 + k, stamp_ns=time.time_ns()))
                d = box.get(timeout=5)
                if d is not None:
                    latencies.append((time.time_ns() - d.stamp_ns) / 1e6)
                    for s in STAGES:
                        stages[s].append(d.timings_ms.get(s, float("nan")))
                time.sleep(0.2)
            entities = float(np.mean([len(d.entities) for d in received])) if received else 0.0
            print(
                f"{mode}: latency p50 {np.percentile(latencies, 50):.1f} ms, p99 {np.percentile(latencies, 99):.1f} ms"
            )
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(20)
    return {
        "throughput_fps": throughput,
        "latency_p50_ms": float(np.percentile(latencies, 50)),
        "latency_p99_ms": float(np.percentile(latencies, 99)),
        "stage_p50_ms": {s: float(np.nanpercentile(v, 50)) for s, v in stages.items()},
        "frames_in": i,
        "mean_entities": entities,
    }


def plot(result: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    modes = ["sequential", "pipelined"]
    axes[0].bar(modes, [result[m]["throughput_fps"] for m in modes], color=["#999", "#3a7"])
    axes[0].axhline(10, color="r", ls="--", label="target 10 frames/s")
    axes[0].set_title("sustained throughput, 640x480 frames")
    axes[0].legend()
    bottom = np.zeros(2)
    for s in STAGES:
        vals = np.array([result[m]["stage_p50_ms"][s] for m in modes])
        axes[1].bar(modes, vals, bottom=bottom, label=s)
        bottom += vals
    axes[1].set_title("p50 time per stage, ms (pipelined stages overlap)")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", help="ONNX model (default: the shipped one)")
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--rate", type=float, default=60.0, help="frames/s published in the throughput run")
    args = ap.parse_args()
    print("rendering frames with the simulator")
    frames = sim_frames(6)
    result = {
        "sequential": measure(args.model, False, frames, args.seconds, args.rate),
        "pipelined": measure(args.model, True, frames, args.seconds, args.rate),
    }
    out: dict[str, object] = {**result["pipelined"], "sequential": result["sequential"]}
    out["pipelining_speedup"] = result["pipelined"]["throughput_fps"] / max(
        result["sequential"]["throughput_fps"], 1e-9
    )  # type: ignore[operator]
    out["model"] = args.model or "shipped"
    out["rate_hz"] = args.rate
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "perception.json").write_text(json.dumps(out, indent=2))
    plot(result, RESULTS / "perception.png")
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
