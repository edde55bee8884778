"""`timesight ros-bridge` in its own process: ROS 2 CDR on rmw_zenoh or ros2dds keys in, our RGBDFrame out."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import zenoh
import zenoh.ext
from scipy.spatial.transform import Rotation

from services.rosbridge.ros import CdrDecoder, dds_type_name
from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.messages import RGBDFrame, RobotState
from shared.topics import RGBD, STATE
from tests.rosbridge import rosmsgs

pytestmark = pytest.mark.integration

MS = 1_000_000
W, H = 32, 24
FX, FY, CX, CY = 30.0, 31.0, 15.5, 11.5
T0 = 1_700_000_000 * 1_000_000_000  # a wall-clock stamp, as a real robot sends
ODOM = ((1.0, 2.0, 0.0), (0.0, 0.0, math.sin(0.2), math.cos(0.2)))  # map -> odom
BASE = ((0.5, -0.25, 0.0), (0.0, 0.0, math.sin(0.4), math.cos(0.4)))  # odom -> base_link
MOUNT = ((0.1, 0.0, 1.2), (0.0, math.sin(0.1), 0.0, math.cos(0.1)))  # base_link -> camera_link (tilted)
OPTICAL = ((0.0, 0.0, 0.0), rosmsgs.OPTICAL_XYZW)  # camera_link -> camera_color_optical_frame
TYPES = {
    "color": "sensor_msgs/msg/Image",
    "depth": "sensor_msgs/msg/Image",
    "camera_info": "sensor_msgs/msg/CameraInfo",
    "tf": "tf2_msgs/msg/TFMessage",
    "tf_static": "tf2_msgs/msg/TFMessage",
}
TOPICS = {
    "color": "camera/color/image_raw",
    "depth": "camera/aligned_depth_to_color/image_raw",
    "camera_info": "camera/color/camera_info",
    "tf": "tf",
    "tf_static": "tf_static",
}
HASHES = {t: CdrDecoder().hash_rihs01(t) for t in set(TYPES.values())}


def pose(xyz: tuple[float, ...], xyzw: tuple[float, ...]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(xyzw).as_matrix()
    T[:3, 3] = xyz
    return T


T_MAP_BASE = pose(*ODOM) @ pose(*BASE)
T_MAP_CAMERA = T_MAP_BASE @ pose(*MOUNT) @ pose(*OPTICAL)


def wait_until(
    predicate: Callable[[], object], timeout_s: float = 10.0, every: Callable[[], None] | None = None
) -> bool:
    """Poll ``predicate``; call ``every`` (a re-send) every 0.25 s while waiting."""
    deadline = time.monotonic() + timeout_s
    next_every = 0.0
    while time.monotonic() < deadline:
        if predicate():
            return True
        if every is not None and time.monotonic() >= next_every:
            every()
            next_every = time.monotonic() + 0.25
        time.sleep(0.01)
    return False


class Robot:
    """Plays a ROS 2 robot: puts CDR on the keys rmw_zenoh or zenoh-bridge-ros2dds would use."""

    def __init__(self, session: zenoh.Session, mode: str, prefix: str) -> None:
        self.session = session
        self.mode = mode
        self.prefix = prefix
        self.seq = 0
        self.static_pub = zenoh.ext.declare_advanced_publisher(  # /tf_static is latched (transient local)
            session,
            self.key("tf_static"),
            cache=zenoh.ext.CacheConfig(max_samples=1),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=0.5, sporadic_heartbeat=None),
            publisher_detection=True,
        )

    def key(self, stream: str) -> str:
        if self.mode == "rmw_zenoh":
            msgtype = TYPES[stream]
            return f"{self.prefix}/{TOPICS[stream]}/{dds_type_name(msgtype)}/{HASHES[msgtype]}"
        return f"{self.prefix}/{TOPICS[stream]}"

    def put(self, stream: str, payload: bytes) -> None:
        self.seq += 1
        attachment = rosmsgs.rmw_attachment(self.seq, time.time_ns()) if self.mode == "rmw_zenoh" else None
        if stream == "tf_static":
            self.static_pub.put(payload, attachment=attachment)
            return
        self.session.put(
            self.key(stream), payload, attachment=attachment, congestion_control=zenoh.CongestionControl.BLOCK
        )

    def static_tf(self) -> None:
        edges = [("base_link", "camera_link", *MOUNT, 0), ("camera_link", "camera_color_optical_frame", *OPTICAL, 0)]
        self.put("tf_static", rosmsgs.cdr(rosmsgs.tf_message(edges)))

    def tf(self, stamp_ns: int, odom: tuple = ODOM) -> None:
        edges = [("map", "odom", *odom, stamp_ns), ("odom", "base_link", *BASE, stamp_ns)]
        self.put("tf", rosmsgs.cdr(rosmsgs.tf_message(edges)))

    def camera_info(self) -> None:
        self.put("camera_info", rosmsgs.cdr(rosmsgs.camera_info(T0, W, H, FX, FY, CX, CY)))

    def frame(self, stamp_ns: int, rgb: np.ndarray, depth: np.ndarray, depth_stamp_ns: int | None = None) -> None:
        encoding = "16UC1" if depth.dtype == np.uint16 else "32FC1"
        depth_stamp = stamp_ns if depth_stamp_ns is None else depth_stamp_ns
        self.put("depth", rosmsgs.cdr(rosmsgs.image(depth_stamp, depth, encoding)))
        self.put("color", rosmsgs.cdr(rosmsgs.image(stamp_ns, rgb, "rgb8")))


def images(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (H, W, 3), dtype=np.uint8), rng.integers(0, 5000, (H, W), dtype=np.uint16)


class Received:
    """Our RGBDFrame and RobotState as the rest of timesight sees them."""

    def __init__(self, bus: Bus) -> None:
        self.frames: list[RGBDFrame] = []
        self.states: list[RobotState] = []
        self._lock = threading.Lock()
        bus.subscribe(RGBD, self._frame)
        bus.subscribe(STATE, self._state)

    def _frame(self, msg: RGBDFrame) -> None:
        with self._lock:
            self.frames.append(msg)

    def _state(self, msg: RobotState) -> None:
        with self._lock:
            self.states.append(msg)

    def frame_at(self, stamp_ns: int) -> RGBDFrame | None:
        with self._lock:
            return next((f for f in self.frames if f.stamp_ns == stamp_ns), None)


@contextmanager
def ros_robot(router: str, mode: str, prefix: str) -> Iterator[tuple[Robot, Received, Bus]]:
    settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router]))
    with Bus.open(settings) as bus:
        robot = Robot(bus.session, mode, prefix)
        try:
            yield robot, Received(bus), bus
        finally:
            robot.static_pub.undeclare()  # type: ignore[no-untyped-call]


def drop_lines(log: str, topic: str, cause: str) -> int:
    """Drops of one cause: the bridge logs the first as a warning, the others at level debug."""
    return log.count(f"timesight.bus: dropped a sample on {topic} ({cause})")


def warning_lines(log: str, topic: str, cause: str) -> int:
    return log.count(f"WARNING timesight.bus: dropped a sample on {topic} ({cause})")


DEBUG = {"TIMESIGHT_LOG_LEVEL": "debug"}


def test_rmw_zenoh_robot_to_rgbd_frames(router: str, spawn: object) -> None:
    with ros_robot(router, "rmw_zenoh", "0") as (robot, got, bus):
        robot.static_tf()  # before the bridge starts: it must fetch the latched /tf_static
        proc = spawn(
            ["ros-bridge", "--connect", router, "--robot", "r1", "--ros-mode", "rmw_zenoh", "--domain", "0"], DEBUG
        )  # type: ignore[operator]
        assert bus.wait_for_services({"rosbridge"}, timeout_s=30) == set(), proc.log()

        # No /tf yet: the pair is dropped for want of map -> camera, and the cause is logged once.
        rgb, depth = images(0)
        robot.camera_info()
        stamp = [T0]

        def resend_without_tf() -> None:
            stamp[0] += 40 * MS
            robot.frame(stamp[0], rgb, depth)

        assert wait_until(lambda: drop_lines(proc.log(), "sensors/rgbd", "no_transform"), 15, resend_without_tf), (
            proc.log()
        )

        # With /tf: the frame arrives with our encodings, the camera's intrinsics and the composed pose.
        t1 = stamp[0] + 1000 * MS
        robot.tf(t1)
        rgb, depth = images(1)

        def resend_valid() -> None:
            robot.tf(t1)
            robot.frame(t1, rgb, depth, depth_stamp_ns=t1 + 5 * MS)  # within the 20 ms tolerance

        assert wait_until(lambda: got.frame_at(t1), 10, resend_valid), proc.log()
        frame = got.frame_at(t1)
        assert frame is not None and frame.robot == "r1"
        assert (frame.rgb_encoding, frame.depth_encoding, frame.depth_scale) == ("rgb8", "16UC1", 0.001)
        assert bytes(frame.rgb) == rgb.tobytes() and bytes(frame.depth) == depth.astype("<u2").tobytes()
        assert (frame.camera.width, frame.camera.height) == (W, H)
        assert (frame.camera.fx, frame.camera.fy, frame.camera.cx, frame.camera.cy) == (FX, FY, CX, CY)
        assert np.allclose(np.reshape(frame.T_map_camera, (4, 4)), T_MAP_CAMERA, atol=1e-9)

        # RobotState from tf at a modest rate.
        assert wait_until(lambda: got.states, 5), proc.log()
        state = got.states[-1]
        assert np.allclose(np.reshape(state.T_map_base, (4, 4)), T_MAP_BASE, atol=1e-9)
        assert state.holding is None and state.busy is False and state.stamp_ns == t1
        assert state.T_map_camera is not None

        # Bad input, two of each kind: counted and dropped with one log line per cause; the bridge goes on.
        t2 = t1 + 100 * MS
        robot.tf(t2)
        bad_rgb = rosmsgs.cdr(rosmsgs.image(t2, rgb[:, :, 0], "mono8"))
        truncated = rosmsgs.cdr(rosmsgs.image(t2, depth, "16UC1"))[:-10]
        nan_tf = rosmsgs.cdr(rosmsgs.tf_message([("map", "odom", (math.nan, 0, 0), (0, 0, 0, 1), t2)]))
        for stream, payload, topic, cause in (
            ("color", b"\x00\x01\x00\x00 not cdr", "/camera/color/image_raw", "cdr"),
            ("color", bad_rgb, "/camera/color/image_raw", "encoding"),
            ("depth", truncated, "/camera/aligned_depth_to_color/image_raw", "cdr"),
            ("tf", nan_tf, "/tf", "non_finite"),
        ):
            for n in (1, 2):  # one at a time: an image slot keeps only the newest message
                robot.put(stream, payload)
                assert wait_until(lambda t=topic, c=cause, n=n: drop_lines(proc.log(), t, c) == n, 10), proc.log()
            assert warning_lines(proc.log(), topic, cause) == 1
        wrong_size = np.zeros((H, W + 2), np.uint16)  # aligned depth of another size than the camera
        robot.frame(t2, rgb, wrong_size)
        assert wait_until(lambda: drop_lines(proc.log(), "sensors/rgbd", "size") == 1, 10), proc.log()
        assert warning_lines(proc.log(), "sensors/rgbd", "no_transform") == 1

        # Pairing by stamp: a depth 50 ms off is no partner; the next colour at the depth's stamp is.
        t3 = t2 + 100 * MS
        robot.tf(t3 + 50 * MS)
        robot.put("color", rosmsgs.cdr(rosmsgs.image(t3, rgb, "rgb8")))
        robot.put("depth", rosmsgs.cdr(rosmsgs.image(t3 + 50 * MS, depth, "16UC1")))
        rgb4, _ = images(4)
        robot.put("color", rosmsgs.cdr(rosmsgs.image(t3 + 50 * MS, rgb4, "rgb8")))
        assert wait_until(lambda: got.frame_at(t3 + 50 * MS), 10), proc.log()
        frame = got.frame_at(t3 + 50 * MS)
        assert frame is not None and bytes(frame.rgb) == rgb4.tobytes()
        assert got.frame_at(t3) is None and got.frame_at(t2) is None
        assert "Traceback" not in proc.log()
        assert proc.stop() == 0, proc.log()  # type: ignore[attr-defined]


def test_ros2dds_robot_with_bgr8_and_metric_depth(router: str, spawn: object) -> None:
    with ros_robot(router, "ros2dds", "bot1") as (robot, got, bus):
        robot.static_tf()
        args = ["ros-bridge", "--connect", router, "--robot", "r2", "--ros-mode", "ros2dds", "--namespace", "bot1"]
        proc = spawn(args)  # type: ignore[operator]
        assert bus.wait_for_services({"rosbridge"}, timeout_s=30, robot="r2") == set(), proc.log()
        rgb, _ = images(2)
        metres = np.full((H, W), 1.25, np.float32)
        metres[0, 0] = math.nan  # no reading: passed on as is
        robot.camera_info()

        def resend() -> None:
            robot.tf(T0)
            robot.put("depth", rosmsgs.cdr(rosmsgs.image(T0, metres, "32FC1")))
            robot.put("color", rosmsgs.cdr(rosmsgs.image(T0, rgb[:, :, ::-1], "bgr8")))

        frames: list[RGBDFrame] = []
        with Bus.open(CommonSettings(robot="r2", zenoh=ZenohSettings(mode="client", connect=[router]))) as rx:
            rx.subscribe(RGBD, frames.append)
            assert wait_until(lambda: frames, 15, resend), proc.log()
        frame = frames[0]
        assert frame.robot == "r2" and frame.stamp_ns == T0
        assert bytes(frame.rgb) == rgb.tobytes()
        assert frame.depth_encoding == "32FC1" and bytes(frame.depth) == metres.astype("<f4").tobytes()
        assert np.allclose(np.reshape(frame.T_map_camera, (4, 4)), T_MAP_CAMERA, atol=1e-9)
        assert not got.frames  # robot r1's key carries nothing from this bridge
        assert proc.stop() == 0, proc.log()  # type: ignore[attr-defined]
