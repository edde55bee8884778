"""Detector benchmark: YOLO-seg and Mask R-CNN exports against their frameworks and in the perception service.

Run: .venv/bin/python bench/detectors.py [--seconds 15] [--runs 30]   (needs the test extra: torch, ultralytics)
Writes bench/results/detectors.json and detectors.png.

Exports are built here from random weights (tests/perception/exports.py: no download), so the figures are
the cost of each kind, not its accuracy. For each kind:

- ``parity_mask_iou_min`` / ``parity_instances``: the adapter against the framework's own post-processing
  (Ultralytics' predictor with retina masks; torchvision in eval mode) on simulator frames, instances
  matched by mask IoU (Hungarian); the smallest IoU over all matched instances, and how many there were.
- ``p50_ms`` / ``p99_ms``: preprocessing + onnxruntime (2 threads) + post-processing of one 640x480 frame,
  ``--runs`` times in this process: yolo-seg at 640 and 480 input, Mask R-CNN at 480x640.
- ``perception_hz``: Detections per second from ``timesight perception --model FILE`` (router and service
  as subprocesses) while this process publishes the robotsim camera stream faster than it keeps up.

Our own scene-graph model (``own``) is measured in the same run as the baseline; ratios are to it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from perception import paced_stream, sim_frames  # noqa: E402  (bench/perception.py: robotsim apartment frames)

from services.perception.detector import Detector, load_detector  # noqa: E402
from services.perception.model import DEFAULT_MODEL_PATH  # noqa: E402
from services.perception.postprocess import Thresholds  # noqa: E402
from services.supervisor import free_port, wait_for_port  # noqa: E402
from shared.bus import Bus  # noqa: E402
from shared.config import CommonSettings, ZenohSettings  # noqa: E402
from shared.messages import RGBDFrame  # noqa: E402
from shared.topics import DETECTIONS, RGBD  # noqa: E402
from tests.perception.exports import (  # noqa: E402
    build_maskrcnn,
    export_maskrcnn,
    export_yolo_seg,
    match,
    score_gap_threshold,
    ultralytics_predict,
)

RESULTS = ROOT / "bench" / "results"
YOLO_THRESHOLDS = Thresholds(entity_score=0.25, nms_iou=0.7, max_detections=300, min_area_px=1)
# Random weights find hundreds of instances in a frame, a trained model in a room a handful; the timed runs
# keep the best MAX_INSTANCES, so they cost what a deployment would, not what noise does.
MAX_INSTANCES = 20


def rgb_of(frame: RGBDFrame) -> np.ndarray:
    return np.frombuffer(frame.rgb, np.uint8).reshape(frame.camera.height, frame.camera.width, 3)


def yolo_parity(path: Path, imgsz: int, frames: list[RGBDFrame]) -> dict[str, float | int]:
    detector = load_detector(path)
    ious, counts = [], []
    for frame in frames:
        rgb = rgb_of(frame)
        ours = detector.detect(detector.infer(rgb), YOLO_THRESHOLDS)  # type: ignore[attr-defined]
        theirs = ultralytics_predict(path, rgb, imgsz, YOLO_THRESHOLDS.entity_score, YOLO_THRESHOLDS.nms_iou)
        masks = theirs.masks.data.numpy().astype(bool) if theirs.masks is not None else np.zeros((0, *rgb.shape[:2]))
        if len(ours.scores) != len(masks):
            raise RuntimeError(f"yolo-seg parity: {len(ours.scores)} instances against Ultralytics' {len(masks)}")
        _, _, iou = match(ours, masks)
        ious.extend(iou.tolist())
        counts.append(len(masks))
    return {"parity_mask_iou_min": float(min(ious)) if ious else float("nan"), "parity_instances": int(sum(counts))}


def maskrcnn_parity(model: Any, path: Path, frames: list[RGBDFrame]) -> dict[str, float | int]:
    import torch

    detector = load_detector(path)
    ious, total = [], 0
    for frame in frames:
        rgb = rgb_of(frame)
        with torch.no_grad():
            ref = model([torch.from_numpy(rgb.copy()).permute(2, 0, 1).float() / 255])[0]
        scores = ref["scores"].numpy()
        threshold = score_gap_threshold(scores, below=len(scores) - 1)
        keep = scores > threshold
        ours = detector.detect(detector.infer(rgb), Thresholds(entity_score=threshold))  # type: ignore[attr-defined]
        ref_masks = ref["masks"].numpy()[keep, 0] > 0.5
        if len(ours.scores) != len(ref_masks):
            raise RuntimeError(f"maskrcnn parity: {len(ours.scores)} instances against torchvision's {len(ref_masks)}")
        _, _, iou = match(ours, ref_masks)
        ious.extend(iou.tolist())
        total += len(ref_masks)
    return {"parity_mask_iou_min": float(min(ious)) if ious else float("nan"), "parity_instances": total}


def latency(detector: Detector, frames: list[RGBDFrame], runs: int, label: str) -> dict[str, float]:
    """Preprocessing + inference + post-processing of whole frames, ``runs`` times (after one warm-up)."""
    thresholds = detector.default_thresholds
    if detector.kind != "scene-graph":
        thresholds = msgspec.structs.replace(thresholds, max_detections=MAX_INSTANCES)
    detector.postprocess(detector.infer(rgb_of(frames[0])), thresholds)
    times, instances = [], []
    for i in range(runs):
        rgb = rgb_of(frames[i % len(frames)])
        t0 = time.perf_counter()
        graph = detector.postprocess(detector.infer(rgb), thresholds)
        times.append((time.perf_counter() - t0) * 1000)
        instances.append(len(graph.entities))
        print(f"\r  {label}: {i + 1}/{runs} frames, last {times[-1]:.0f} ms", end="", flush=True)
    print()
    return {
        "p50_ms": float(np.percentile(times, 50)),
        "p99_ms": float(np.percentile(times, 99)),
        "instances_per_frame": float(np.mean(instances)),
    }


def perception_hz(model: Path, frames: list[RGBDFrame], seconds: float, rate_hz: float, env: dict[str, str]) -> float:
    """Detections per second the service sustains on the camera stream published at ``rate_hz``."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    full_env = {**os.environ, **env}
    procs = [subprocess.Popen([sys.executable, "-m", "services", "router", "--listen", endpoint], cwd=ROOT)]
    try:
        wait_for_port(port, 30)
        cmd = [sys.executable, "-m", "services", "perception", "--connect", endpoint, "--model", str(model)]
        procs.append(subprocess.Popen(cmd, cwd=ROOT, env=full_env))
        with Bus.open(CommonSettings(zenoh=ZenohSettings(mode="client", connect=[endpoint]))) as bus:
            if bus.wait_for_services({"perception"}, 120):
                raise RuntimeError(f"perception did not come up with {model}")
            box = bus.inbox(DETECTIONS, capacity=1000)
            pub = bus.publisher(RGBD)
            for i in range(2):  # warm-up
                pub.put(msgspec.structs.replace(frames[i], seq=i, stamp_ns=time.time_ns()))
                box.get(timeout=60)
            received, i, elapsed = paced_stream(pub, box, frames, seconds, rate_hz, first_seq=100)
            hz = len(received) / elapsed
            print(f"  service: {len(received)} Detections for {i} frames in {elapsed:.1f} s = {hz:.2f} Hz")
            return hz
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(30)


def plot(out: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in ("own", "yolo-seg-480", "yolo-seg", "maskrcnn") if k in out]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    axes[0].bar(kinds, [out[k]["p50_ms"] for k in kinds], color="#3a7")
    axes[0].errorbar(kinds, [out[k]["p50_ms"] for k in kinds],
                     yerr=[[0] * len(kinds), [out[k]["p99_ms"] - out[k]["p50_ms"] for k in kinds]], fmt="none",
                     ecolor="k", capsize=4)  # fmt: skip
    axes[0].set_yscale("log")
    axes[0].set_title("pre + inference + post per frame, ms (p50, bar to p99)")
    axes[1].bar(kinds, [out[k]["perception_hz"] for k in kinds], color="#37a")
    axes[1].axhline(10, color="r", ls="--", label="target 10 Hz (yolo-seg)")
    axes[1].set_yscale("log")
    axes[1].set_title("perception service on the robotsim stream, Detections/s")
    axes[1].legend()
    fig.suptitle(f"detectors on {os.cpu_count()} cores (shared host), random weights")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="seconds of camera stream per service run")
    ap.add_argument("--runs", type=int, default=30, help="frames timed per detector in this process")
    ap.add_argument("--rate", type=float, default=30.0, help="frames/s published to the service")
    args = ap.parse_args()
    load_before = os.getloadavg()[0]
    print("rendering robotsim frames")
    frames = sim_frames(6)
    folder = Path(tempfile.mkdtemp(prefix="timesight-detectors-"))
    print(f"building exports from random weights in {folder}")
    views = [rgb_of(f) for f in frames[:3]]  # batch norms set on the frames compared, so scores do not saturate
    yolo = export_yolo_seg(folder, "yolo11n-seg.yaml", 640, images=views)
    yolo480 = export_yolo_seg(folder, "yolo11n-seg.yaml", 480, images=views)
    mrcnn_model = build_maskrcnn(480, 640, detections=MAX_INSTANCES)
    mrcnn = export_maskrcnn(mrcnn_model, folder / "maskrcnn.onnx", 480, 640)
    files = {"own": DEFAULT_MODEL_PATH, "yolo-seg": yolo, "yolo-seg-480": yolo480, "maskrcnn": mrcnn}
    out: dict[str, Any] = {}
    print("parity against the frameworks")
    out["yolo-seg"] = yolo_parity(yolo, 640, frames[:3])
    out["yolo-seg-480"] = yolo_parity(yolo480, 480, frames[:3])
    out["maskrcnn"] = maskrcnn_parity(mrcnn_model, mrcnn, frames[:2])
    out["own"] = {}
    for kind, entry in out.items():
        if kind != "own":
            iou, n = entry["parity_mask_iou_min"], entry["parity_instances"]
            print(f"  {kind}: mask IoU min {iou:.4f} over {n} instances")
    print("latency in this process")
    for kind, path in files.items():
        runs = max(3, args.runs // 5) if kind == "maskrcnn" else args.runs
        out[kind].update(latency(load_detector(path), frames, runs, kind))
    print("perception service on the robotsim stream")
    for kind, path in files.items():
        env = {}
        if kind != "own":  # random weights name random COCO classes: keep them, so the map-bound work is done
            env = {
                "TIMESIGHT_PERCEPTION__UNMAPPED_LABELS": "keep",
                "TIMESIGHT_PERCEPTION__THRESHOLDS": f"{{max_detections = {MAX_INSTANCES}}}",
            }
        seconds = args.seconds * 2 if kind == "maskrcnn" else args.seconds
        print(f" {kind}")
        out[kind]["perception_hz"] = perception_hz(path, frames, seconds, args.rate, env)
    for kind in files:
        out[kind]["p50_vs_own"] = out[kind]["p50_ms"] / out["own"]["p50_ms"]
        out[kind]["hz_vs_own"] = out[kind]["perception_hz"] / out["own"]["perception_hz"]
    out["settings"] = {
        "cores": os.cpu_count(),
        "load_average_1min": {"start": load_before, "end": os.getloadavg()[0]},  # other work on the shared host
        "weights": "random (tests/perception/exports.py)",
        "input": {"own": "shipped model's own", "yolo-seg": "640x640 letterbox", "yolo-seg-480": "480x480 letterbox",
                  "maskrcnn": f"480x640, box_detections_per_img={MAX_INSTANCES}"},
        "max_instances_timed": MAX_INSTANCES,
        "yolo_thresholds": {"entity_score": 0.25, "nms_iou": 0.7},
        "maskrcnn_thresholds": {"entity_score": 0.5, "mask_threshold": 0.5},
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "runs": args.runs,
        "precision": "fp32 for yolo-seg and maskrcnn; the shipped model is INT8",
    }  # fmt: skip
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "detectors.json").write_text(json.dumps(out, indent=2))
    plot(out, RESULTS / "detectors.png")
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
