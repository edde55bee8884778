"""``timesight perception``: RGB-D frames in, 3D scene-graph Detections out, pipelined.

Three stages run in their own threads, joined by one-slot hand-offs, so throughput is bounded by the
slowest stage rather than the sum: decode (+ validation) -> inference (onnxruntime releases the GIL)
-> post-processing + node construction + publish. Frames arrive through a drop-oldest inbox, so a
slow model never builds a backlog: it always works on the newest frame. Every processed frame yields a
Detections message, also when nothing survives.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgspec
import numpy as np

from services.perception.labels import LabelMap, UnmappedLabels
from services.perception.nodes import Frame, NodeSettings, build_nodes, depth_coarse
from services.perception.postprocess import Thresholds
from services.perception.relations import GeometrySettings, geometric_relations, merge_relations
from services.runtime import add_common_arguments, run_service, settings_from_args
from shared.bus import Bus, Inbox
from shared.config import CommonSettings, ConfigError
from shared.geometry import decode_depth, pose_from_list
from shared.images import decode_rgb
from shared.messages import Detections, RGBDFrame
from shared.topics import DETECTIONS, RGBD

log = logging.getLogger("timesight.perception")


class PerceptionSettings(CommonSettings, frozen=True, forbid_unknown_fields=True, kw_only=True):
    model_path: str = ""  # empty: the shipped model
    detector: Literal["auto", "scene-graph", "yolo-seg", "maskrcnn"] = "auto"  # auto: recognised from the file
    input_size: list[int] = msgspec.field(
        default_factory=list
    )  # [height, width] for free-size exports; empty: the file's
    label_map: str = ""  # TOML [labels] "detector name" = "label"; empty: the shipped COCO map
    unmapped_labels: UnmappedLabels = UnmappedLabels.DROP  # a class neither mapped nor in the vocabulary
    geometry: GeometrySettings = GeometrySettings()  # on / inside / next to from the entities' 3D boxes
    providers: list[str] = msgspec.field(
        default_factory=list
    )  # empty: the best available (TensorRT, CUDA, then CPU); e.g. ["CPUExecutionProvider"]
    intra_op_threads: int = 2
    intra_op_spinning: bool = False  # onnxruntime's threads busy-wait for work (~1 core at 10 Hz; 0.3 without)
    thresholds: dict[str, float] = msgspec.field(
        default_factory=dict
    )  # post-processing overrides, e.g. {"entity_score": 0.6}
    nodes: NodeSettings = NodeSettings()
    pipelined: bool = True
    metrics_port: int = 0  # Prometheus exporter on <metrics_host>:<port>/metrics; 0 = off
    metrics_host: str = "127.0.0.1"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument(
        "--model", help="ONNX detector: scene-graph, YOLO-seg or Mask R-CNN export (default: the shipped model)"
    )
    parser.add_argument("--no-pipeline", action="store_true", help="run the stages one after another")


def main(args: argparse.Namespace) -> int:
    extra: dict[str, Any] = {}
    if args.model:
        extra["model_path"] = args.model
    if args.no_pipeline:
        extra["pipelined"] = False
    settings = settings_from_args(PerceptionSettings, "perception", args, extra)

    def body(bus: Bus, stop: threading.Event) -> None:
        service = Perception(bus, settings)
        bus.declare_alive("perception")  # only now: subscriptions are declared and the model is loaded
        service.run(stop)

    return run_service("perception", settings, body, declare_alive=False)


@dataclass
class Work:
    """A frame moving through the pipeline, with its timings (ms)."""

    msg: RGBDFrame
    received_ns: int
    frame: Frame | None = None
    raw: Any = None
    timings_ms: dict[str, float] = field(default_factory=dict)


class StageMetrics:
    """Per-stage timing histograms and frame counters, exported to Prometheus when enabled."""

    def __init__(self, enabled_port: int, host: str, bus: Bus) -> None:
        self.enabled = enabled_port > 0
        if self.enabled:
            from prometheus_client import REGISTRY, Counter, Histogram, start_http_server

            from services.metrics import register_bus

            register_bus(bus.metrics, REGISTRY)
            start_http_server(enabled_port, addr=host)
            self.stage = Histogram(
                "timesight_perception_stage_seconds", "time per pipeline stage", ["stage"],
                buckets=(0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0),
            )  # fmt: skip
            self.frames = Counter("timesight_perception_frames_total", "frames by outcome", ["outcome"])
            self.entities = Counter(
                "timesight_perception_entities_dropped_total", "detected entities dropped, by cause", ["cause"]
            )

    def observe(self, timings_ms: dict[str, float]) -> None:
        if self.enabled:
            for stage, ms in timings_ms.items():
                self.stage.labels(stage).observe(ms / 1000)
            self.frames.labels("published").inc()

    def dropped(self, cause: str) -> None:
        if self.enabled:
            self.frames.labels(cause).inc()

    def dropped_entities(self, cause: str, count: int) -> None:
        if self.enabled:
            self.entities.labels(cause).inc(count)


class Perception:
    """The service loop; construct with an open bus, then call :meth:`run` until ``stop`` is set."""

    def __init__(self, bus: Bus, settings: PerceptionSettings) -> None:
        from services.perception.detector import load_detector
        from services.perception.model import DEFAULT_MODEL_PATH

        self.bus = bus
        self.settings = settings
        path = Path(settings.model_path) if settings.model_path else DEFAULT_MODEL_PATH
        if settings.input_size and (len(settings.input_size) != 2 or min(settings.input_size) <= 0):
            raise ConfigError(f"perception input_size must be [height, width], got {settings.input_size}")
        input_hw = (settings.input_size[0], settings.input_size[1]) if settings.input_size else None
        self.model = load_detector(
            path, settings.detector, settings.providers or ["auto"], settings.intra_op_threads,
            settings.intra_op_spinning, input_hw,
        )  # fmt: skip
        self.labels = LabelMap.load(Path(settings.label_map) if settings.label_map else None, settings.unmapped_labels)
        self.thresholds = _thresholds(self.model.default_thresholds, settings.thresholds)
        self.frames: Inbox[RGBDFrame] = bus.inbox(RGBD, capacity=1)
        self.publisher = bus.publisher(DETECTIONS)
        self.metrics = StageMetrics(settings.metrics_port, settings.metrics_host, bus)
        self.published = 0
        log.info(
            "model %s (%s, input %s), pipelined=%s", self.model.name, self.model.kind,
            self.model.input_hw or "camera size", settings.pipelined,
        )  # fmt: skip

    # -- stages
    def decode(self, work: Work) -> bool:
        """Decode and validate colour and depth; False (counted, logged) when the frame is unusable."""
        t0 = time.perf_counter()
        msg = work.msg
        cam = msg.camera
        try:
            rgb = decode_rgb(msg.rgb_encoding, msg.rgb, cam.width, cam.height)
            depth = decode_depth(msg.depth_encoding, msg.depth, cam.width, cam.height, msg.depth_scale)
        except ValueError as e:
            self._drop("bad_image", str(e))
            return False
        if not np.isfinite(depth).any():
            self._drop("empty_depth", f"frame {msg.seq} has no valid depth reading")
            return False
        work.frame = Frame(rgb=rgb, depth_m=depth, camera=cam, T_map_camera=pose_from_list(msg.T_map_camera))
        work.timings_ms["decode"] = (time.perf_counter() - t0) * 1000
        return True

    def infer(self, work: Work) -> None:
        t0 = time.perf_counter()
        assert work.frame is not None
        work.raw = self.model.infer(work.frame.rgb)
        work.timings_ms["inference"] = (time.perf_counter() - t0) * 1000

    def finish(self, work: Work) -> Detections:
        """Post-process, build nodes and publish; returns the published message."""
        assert work.frame is not None
        t0 = time.perf_counter()
        graph, unmapped = self.labels.apply(self.model.postprocess(work.raw, self.thresholds))
        if unmapped:
            self.metrics.dropped_entities("unmapped_label", unmapped)
        t1 = time.perf_counter()
        entities, relations, _stats = build_nodes(graph, work.frame, self.settings.nodes)
        if self.settings.geometry.enabled:
            relations = merge_relations(relations, geometric_relations(entities, self.settings.geometry))
        coarse = depth_coarse(work.frame.depth_m, self.settings.nodes.depth_coarse_factor)
        t2 = time.perf_counter()
        work.timings_ms["postprocess"] = (t1 - t0) * 1000
        work.timings_ms["nodes"] = (t2 - t1) * 1000
        work.timings_ms["total"] = (time.time_ns() - work.received_ns) / 1e6
        msg = work.msg
        det = Detections(
            robot=msg.robot,
            seq=msg.seq,
            stamp_ns=msg.stamp_ns,
            camera=msg.camera,
            T_map_camera=msg.T_map_camera,
            model=self.model.name,
            entities=entities,
            relations=relations,
            timings_ms=dict(work.timings_ms),
            depth_coarse=coarse,
        )
        self.publisher.put(det)
        self.published += 1
        self.metrics.observe(work.timings_ms)
        return det

    def _drop(self, cause: str, detail: str) -> None:
        self.bus.metrics.count_dropped(RGBD.suffix, cause, detail)
        self.metrics.dropped(cause)

    # -- loops
    def _next(self, stop: threading.Event) -> Work | None:
        while not stop.is_set():
            msg = self.frames.get(timeout=0.2)
            if msg is not None:
                return Work(msg=msg, received_ns=time.time_ns())
        return None

    def run(self, stop: threading.Event) -> None:
        if not self.settings.pipelined:
            while (work := self._next(stop)) is not None:
                if self.decode(work):
                    self.infer(work)
                    self._guarded(self.finish, work)
            return
        to_infer: queue.Queue[Work] = queue.Queue(maxsize=1)
        to_finish: queue.Queue[Work] = queue.Queue(maxsize=1)

        def decoder() -> None:
            while (work := self._next(stop)) is not None:
                if self.decode(work):
                    _put(to_infer, work, stop)

        def inferrer() -> None:
            while (work := _get(to_infer, stop)) is not None:
                if self._guarded(self.infer, work):
                    _put(to_finish, work, stop)

        def finisher() -> None:
            while (work := _get(to_finish, stop)) is not None:
                self._guarded(self.finish, work)

        threads = [
            threading.Thread(target=f, name=f"perception-{f.__name__}", daemon=True)
            for f in (decoder, inferrer, finisher)
        ]
        for t in threads:
            t.start()
        stop.wait()
        for t in threads:
            t.join(timeout=5)

    def _guarded(self, stage: Any, work: Work) -> bool:
        """Run a stage; a failure drops this frame (counted, logged) and the service goes on."""
        try:
            stage(work)
            return True
        except Exception as e:
            log.exception("frame %d failed in %s", work.msg.seq, stage.__name__)
            self._drop("stage_error", f"{stage.__name__}: {e!r}")
            return False


def _thresholds(base: Thresholds, overrides: dict[str, float]) -> Thresholds:
    """The detector's defaults with the configured overrides, validated (a count may come as 20.0 from TOML)."""
    try:
        return msgspec.convert({**msgspec.structs.asdict(base), **overrides}, Thresholds, strict=False)
    except (msgspec.ValidationError, ValueError) as e:
        raise ConfigError(f"perception thresholds {overrides}: {e}") from e


def _put(q: queue.Queue[Work], item: Work, stop: threading.Event) -> None:
    while not stop.is_set():
        try:
            q.put(item, timeout=0.2)
            return
        except queue.Full:
            continue


def _get(q: queue.Queue[Work], stop: threading.Event) -> Work | None:
    while not stop.is_set():
        try:
            return q.get(timeout=0.2)
        except queue.Empty:
            continue
    return None
