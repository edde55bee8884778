"""Zenoh adapter of the ROS 2 bridge: ROS topics in (raw CDR), RGBDFrame and RobotState out.

Zenoh callbacks only copy the payload into a :class:`Mailbox` (one slot per image stream and for the
camera info, a bounded queue for ``/tf``, an unbounded one for ``/tf_static``); one loop decodes, pairs
and publishes. ``/tf_static`` is latched in ROS (transient local): rmw_zenoh and zenoh-bridge-ros2dds
serve it from an advanced publisher's cache, so the bridge subscribes to it with history.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from typing import Any

import zenoh
import zenoh.ext

from services.rosbridge.pairing import StampPairer
from services.rosbridge.ros import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    TF_MESSAGE,
    BadInput,
    CdrDecoder,
    Color,
    Depth,
    camera_from_info,
    color_from_compressed,
    color_from_image,
    depth_from_image,
    ros_key,
    transforms_from_tf,
)
from services.rosbridge.settings import RosBridgeSettings
from services.rosbridge.tf import Lookup, TransformBuffer, TransformError
from shared.bus import Bus
from shared.geometry import pose_to_list
from shared.messages import CameraInfo, RGBDFrame, RobotState
from shared.topics import RGBD, STATE

log = logging.getLogger("timesight.rosbridge")

TF_QUEUE = 1000  # /tf messages held between two loop passes; beyond that the oldest go (counted)


class Mailbox:
    """Between Zenoh's callback threads and the bridge loop; a callback never blocks."""

    LATEST = ("color", "depth", "camera_info")

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest: dict[str, bytes | None] = dict.fromkeys(self.LATEST)
        self._tf: deque[bytes] = deque()
        self._tf_static: deque[bytes] = deque()
        self.overwritten: dict[str, int] = dict.fromkeys((*self.LATEST, "tf"), 0)

    def put(self, stream: str, payload: bytes) -> None:
        with self._cond:
            if stream == "tf_static":
                self._tf_static.append(payload)
            elif stream == "tf":
                if len(self._tf) >= TF_QUEUE:
                    self._tf.popleft()
                    self.overwritten["tf"] += 1
                self._tf.append(payload)
            else:
                if self._latest[stream] is not None:
                    self.overwritten[stream] += 1
                self._latest[stream] = payload
            self._cond.notify()

    def take(self, timeout_s: float) -> tuple[list[bytes], list[bytes], dict[str, bytes], dict[str, int]]:
        """Wait up to ``timeout_s`` for anything; returns (tf_static, tf, latest by stream, overwritten counts)."""
        with self._cond:
            if not self._tf_static and not self._tf and all(v is None for v in self._latest.values()):
                self._cond.wait(timeout_s)
            static, dynamic = list(self._tf_static), list(self._tf)
            self._tf_static.clear()
            self._tf.clear()
            latest = {k: v for k, v in self._latest.items() if v is not None}
            self._latest = dict.fromkeys(self.LATEST)
            overwritten = {k: v for k, v in self.overwritten.items() if v}
            self.overwritten = dict.fromkeys(self.overwritten, 0)
        return static, dynamic, latest, overwritten

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()


class RosBridge:
    """Subscribes to the robot's ROS topics on construction; :meth:`run` publishes until ``stop`` is set."""

    def __init__(self, bus: Bus, settings: RosBridgeSettings) -> None:
        self.bus = bus
        self.settings = settings
        self.decoder = CdrDecoder()
        self.tf = TransformBuffer()
        self.pairer: StampPairer[Color, Depth] = StampPairer(int(settings.pair_tolerance_ms * 1e6))
        self.camera: CameraInfo | None = None
        self.seq = 0
        self.mailbox = Mailbox()
        self.rgbd = bus.publisher(RGBD)
        self.state = bus.publisher(STATE)
        s = settings
        color_type = IMAGE if s.color_transport == "raw" else COMPRESSED_IMAGE
        # stream -> (ROS topic, ROS type); the topic names the drop counters, as an operator knows it
        self.streams: dict[str, tuple[str, str]] = {
            "color": (s.color_topic, color_type),
            "depth": (s.depth_topic, IMAGE),
            "camera_info": (s.camera_info_topic, CAMERA_INFO),
            "tf": (s.tf_topic, TF_MESSAGE),
            "tf_static": (s.tf_static_topic, TF_MESSAGE),
        }
        self.keys = {
            stream: ros_key(s.mode, topic, msgtype, s.domain, s.namespace)
            for stream, (topic, msgtype) in self.streams.items()
        }
        self._subscribers: list[Any] = []
        try:
            for stream, key in self.keys.items():
                callback = self._callback(stream)
                sub: Any
                if stream == "tf_static":
                    sub = zenoh.ext.declare_advanced_subscriber(
                        bus.session, key, callback, history=zenoh.ext.HistoryConfig(detect_late_publishers=True)
                    )
                else:
                    sub = bus.session.declare_subscriber(key, callback)
                self._subscribers.append(sub)
        except BaseException:
            self.close()
            raise
        log.info("ROS 2 (%s) topics: %s", s.mode, ", ".join(f"{k} <- {v}" for k, v in self.keys.items()))

    def _callback(self, stream: str) -> Any:
        topic = self.streams[stream][0]
        metrics, mailbox = self.bus.metrics, self.mailbox

        def callback(sample: zenoh.Sample) -> None:
            metrics.count_received(topic)
            mailbox.put(stream, sample.payload.to_bytes())

        return callback

    def close(self) -> None:
        """Undeclare the ROS subscriptions (before the bus closes its session)."""
        for sub in reversed(self._subscribers):
            try:
                sub.undeclare()
            except zenoh.ZError:
                log.debug("undeclare failed during close", exc_info=True)
        self._subscribers.clear()
        self.mailbox.wake()

    # ------------------------------------------------------------------ loop
    def run(self, stop: threading.Event) -> None:
        period = 1.0 / self.settings.state_rate_hz
        next_state = time.monotonic()
        try:
            while not stop.is_set():
                static, dynamic, latest, overwritten = self.mailbox.take(max(0.0, next_state - time.monotonic()))
                for stream, n in overwritten.items():
                    for _ in range(n):
                        self._drop(self.streams[stream][0], "overwritten", "a newer message replaced it")
                self.process(static, dynamic, latest)
                if time.monotonic() >= next_state:
                    self.publish_state()
                    next_state = max(next_state + period, time.monotonic())
        finally:
            self.close()

    def process(self, static: list[bytes], dynamic: list[bytes], latest: dict[str, bytes]) -> None:
        """Apply tf first (so an image sees the newest pose), then the camera info, then the images."""
        for payload in static:
            self._apply_tf(payload, static=True)
        for payload in dynamic:
            self._apply_tf(payload, static=False)
        if "camera_info" in latest:
            self._guard("camera_info", self._camera_info, latest["camera_info"])
        if "depth" in latest:
            self._guard("depth", self._depth, latest["depth"])
        if "color" in latest:
            self._guard("color", self._color, latest["color"])

    def _drop(self, name: str, cause: str, detail: str) -> None:
        self.bus.metrics.count_dropped(name, cause, detail)

    def _guard(self, stream: str, handler: Any, payload: bytes) -> None:
        try:
            handler(payload)
        except BadInput as e:
            self._drop(self.streams[stream][0], e.cause, e.detail)
        except Exception as e:  # a bug must not stop the bridge; counted and logged with its traceback
            self._drop(self.streams[stream][0], "handler_error", repr(e))
            log.exception("handling %s failed", stream)

    def _apply_tf(self, payload: bytes, static: bool) -> None:
        stream = "tf_static" if static else "tf"
        topic = self.streams[stream][0]
        try:
            msg = self.decoder.decode(payload, TF_MESSAGE)
            good, bad = transforms_from_tf(msg)
        except BadInput as e:
            self._drop(topic, e.cause, e.detail)
            return
        for b in bad:
            self._drop(topic, b.cause, b.detail)
        for t in good:
            self.tf.set_transform(t.parent, t.child, t.T_parent_child, t.stamp_ns, static)

    def _camera_info(self, payload: bytes) -> None:
        self.camera = camera_from_info(self.decoder.decode(payload, CAMERA_INFO))

    def _depth(self, payload: bytes) -> None:
        depth = depth_from_image(self.decoder.decode(payload, IMAGE))
        self._offered(self.pairer.offer_depth(depth.stamp_ns, depth))

    def _color(self, payload: bytes) -> None:
        msgtype = self.streams["color"][1]
        msg = self.decoder.decode(payload, msgtype)
        color = color_from_image(msg) if msgtype == IMAGE else color_from_compressed(msg)
        self._offered(self.pairer.offer_color(color.stamp_ns, color))

    def _offered(self, offered: Any) -> None:
        for _ in range(offered.dropped):
            self._drop(RGBD.suffix, "unpaired", "a colour or depth image found no partner within the tolerance")
        if offered.pair is not None:
            try:
                self.rgbd.put(self.frame(offered.pair.color, offered.pair.depth))
                self.seq += 1
            except BadInput as e:
                self._drop(RGBD.suffix, e.cause, e.detail)

    # ------------------------------------------------------------------ outputs
    def _lookup(self, target: str, source: str, stamp_ns: int | None) -> Lookup:
        """The newest composed transform; raises BadInput ``no_transform`` or ``stale_transform``."""
        try:
            found = self.tf.lookup(target, source)
        except TransformError as e:
            raise BadInput("no_transform", f"{target} -> {source}: {e}") from e
        skew_ns = self.settings.max_tf_skew_ms * 1e6
        if stamp_ns is not None and skew_ns > 0:
            worst = max((abs(s - stamp_ns) for s in found.dynamic_stamps_ns), default=0)
            if worst > skew_ns:
                raise BadInput(
                    "stale_transform",
                    f"{target} -> {source}: a transform on the path is {worst / 1e6:.0f} ms away from the image"
                    f" (max_tf_skew_ms {self.settings.max_tf_skew_ms:g})",
                )
        return found

    def frame(self, color: Color, depth: Depth) -> RGBDFrame:
        """Our RGBDFrame from a colour + depth pair. Raises BadInput."""
        camera = self.camera
        if camera is None:
            raise BadInput("no_camera_info", f"no valid camera_info on {self.settings.camera_info_topic} yet")
        for what, w, h in (("colour", color.width, color.height), ("depth", depth.width, depth.height)):
            if w and (w, h) != (camera.width, camera.height):
                raise BadInput("size", f"{what} image is {w}x{h}, camera_info says {camera.width}x{camera.height}")
        camera_frame = self.settings.camera_frame or color.frame_id
        T = self._lookup(self.settings.map_frame, camera_frame, color.stamp_ns).T
        try:
            return RGBDFrame(
                robot=self.bus.robot,
                seq=self.seq,
                stamp_ns=color.stamp_ns,
                camera=camera,
                T_map_camera=pose_to_list(T),
                rgb_encoding=color.encoding,
                rgb=color.data,
                depth_encoding=depth.encoding,
                depth=depth.data,
                depth_scale=self.settings.depth_scale,
            )
        except ValueError as e:
            raise BadInput("invalid", str(e)) from e

    def publish_state(self) -> None:
        """RobotState from tf (the newest map -> base), when it is known; counts a drop otherwise."""
        s = self.settings
        try:
            base = self._lookup(s.map_frame, s.base_frame, None)
            T_map_camera: list[float] | None = None
            if s.camera_frame:
                with contextlib.suppress(BadInput):  # the camera pose is optional in RobotState
                    T_map_camera = pose_to_list(self._lookup(s.map_frame, s.camera_frame, None).T)
            stamp = max(base.dynamic_stamps_ns, default=time.time_ns())
            msg = RobotState(
                robot=self.bus.robot,
                stamp_ns=max(stamp, 0),
                T_map_base=pose_to_list(base.T),
                holding=None,
                busy=False,
                T_map_camera=T_map_camera,
            )
        except BadInput as e:
            self._drop(STATE.suffix, e.cause, e.detail)
            return
        except ValueError as e:
            self._drop(STATE.suffix, "invalid", str(e))
            return
        self.state.put(msg)
