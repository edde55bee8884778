"""One map-quality run: the stack of one world, the observer that records what each frame showed, the survey."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

from bench.stack_errors import Interrupted, StackError
from services.demo import Robot, Viewpoint
from services.perception.nodes import NodeSettings
from services.robotsim.bridge import SIM_CONTROL
from services.robotsim.navigation import OccupancyGrid
from services.robotsim.settings import CameraSettings
from services.robotsim.truth_detections import Seen, TruthCamera
from services.supervisor import Supervisor, free_port, wait_for_port
from shared.bus import Bus
from shared.camera import CameraInfo
from shared.config import CommonSettings, ZenohSettings
from shared.geometry import invert, pose_from_list, transform_points
from shared.messages import Detections, GroundTruth, MapEvent, MapObject, RGBDFrame, Target
from shared.topics import DETECTIONS, MAP_EVENTS, RGBD
from shared.world import World

# e2e: the e2e benchmark's camera, the default 640x480 (fx = fy = 525) at half the size; demo: the default.
CAMERAS = {"e2e": CameraSettings(width=320, height=240, fx=262.5, fy=262.5), "demo": CameraSettings()}


def sim_env(camera: CameraSettings) -> dict[str, str]:
    """The simulator's environment overrides that give it ``camera``."""
    return {f"TIMESIGHT_SIM__CAMERA__{k.upper()}": str(getattr(camera, k)) for k in ("width", "height", "fx", "fy")}


COARSE = 8  # true depth kept per frame at every 8th pixel, for "is this point in view" after the run
OCCLUSION_MARGIN_M = 0.3  # a point this much behind the true surface at its pixel is hidden
MAX_RANGE_M = NodeSettings().max_range_m  # perception's distance filter


@dataclass(frozen=True)
class FrameRecord:
    """A frame the map received: sensor stamp, camera, true camera pose, coarse true depth, what it showed."""

    stamp_ns: int
    camera: CameraInfo
    T_map_camera: np.ndarray
    depth_coarse_m: np.ndarray  # (H / COARSE, W / COARSE) metres, NaN where nothing
    seen: list[Seen]


@dataclass
class Record:
    """Everything a run collects; filled by the observer's thread and the run's own."""

    frames: list[FrameRecord] = field(default_factory=list)
    events: list[MapEvent] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def frames_since(self, stamp_ns: int) -> list[FrameRecord]:
        with self.lock:
            return [f for f in self.frames if f.stamp_ns >= stamp_ns]

    def seen_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        with self.lock:
            for f in self.frames:
                for s in f.seen:
                    counts[s.id] = counts.get(s.id, 0) + 1
        return counts


def render_camera(camera: CameraInfo, max_width: int = 320) -> CameraInfo:
    """``camera`` scaled down by a whole factor to at most ``max_width`` pixels across: the truth is rendered
    at this size (a 640x480 render per frame is more than the bench keeps up with on two shared cores;
    perception's node code upsamples the masks to the frame's size)."""
    k = max(1, -(-camera.width // max_width))
    return CameraInfo(width=camera.width // k, height=camera.height // k, fx=camera.fx / k, fy=camera.fy / k,
                      cx=(camera.cx + 0.5) / k - 0.5, cy=(camera.cy + 0.5) / k - 0.5)  # fmt: skip


def in_view(f: FrameRecord, p_map: tuple[float, float, float] | list[float]) -> bool:
    """Whether map point ``p_map`` lies in the frame's image, within range and not behind a true surface."""
    p = transform_points(invert(f.T_map_camera), np.asarray([p_map], dtype=np.float64))[0]
    if not 0.2 <= p[2] <= MAX_RANGE_M:
        return False
    c = f.camera
    u, v = c.fx * p[0] / p[2] + c.cx, c.fy * p[1] / p[2] + c.cy
    if not (0 <= u < c.width and 0 <= v < c.height):
        return False
    surface = f.depth_coarse_m[min(int(v) // COARSE, f.depth_coarse_m.shape[0] - 1),
                               min(int(u) // COARSE, f.depth_coarse_m.shape[1] - 1)]  # fmt: skip
    return not (math.isfinite(surface) and p[2] > surface + OCCLUSION_MARGIN_M)


class Observer:
    """Watches one robot's frames with a :class:`TruthCamera` (a thread of its own until :meth:`close`).

    ``perfect``: takes the simulator's frames and publishes the truth's Detections on the detections key
    (no perception service runs); otherwise reads perception's Detections. Either way each frame the map
    received is rendered from its pose, against the truth of its time, and recorded with what it showed.
    """

    def __init__(self, bus: Bus, world: World, camera: CameraSettings, perfect: bool) -> None:
        self.bus = bus
        self.perfect = perfect
        self.camera = TruthCamera(world, render_camera(camera.info()))
        self.record = Record()
        self.truths: list[GroundTruth] = []  # in stamp order
        self._shown = -1  # index of the truth the camera's scene holds
        self._stop = threading.Event()
        bus.subscribe(MAP_EVENTS, self._on_event)
        if perfect:
            self.frames = bus.inbox(RGBD, capacity=1)
            self.publisher = bus.publisher(DETECTIONS)
        else:
            self.detections = bus.inbox(DETECTIONS)
        self._thread = threading.Thread(target=self._run, name=f"observer-{bus.robot}", daemon=True)
        self._thread.start()

    def truth(self, t: GroundTruth) -> None:
        with self.record.lock:
            self.truths.append(t)

    def _on_event(self, ev: MapEvent) -> None:
        with self.record.lock:
            self.record.events.append(ev)

    def _scene_for(self, stamp_ns: int) -> None:
        with self.record.lock:
            k = max((i for i, t in enumerate(self.truths) if t.stamp_ns <= stamp_ns), default=0)
            truth = self.truths[k] if self.truths else None
        if truth is not None and k != self._shown:
            self.camera.set_truth(truth)
            self._shown = k

    def _run(self) -> None:
        while not self._stop.is_set():
            msg: RGBDFrame | Detections | None = (self.frames if self.perfect else self.detections).get(timeout=0.2)
            if msg is None:
                continue
            self._scene_for(msg.stamp_ns)
            T = pose_from_list(msg.T_map_camera)
            view = self.camera.view(T)
            if isinstance(msg, RGBDFrame):
                self.publisher.put(self.camera.detections(msg, view))
            coarse = view.depth_true_m[COARSE // 2 :: COARSE, COARSE // 2 :: COARSE].copy()
            with self.record.lock:
                self.record.frames.append(FrameRecord(msg.stamp_ns, self.camera.camera, T, coarse, view.seen))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


class Run:
    """The bench's handle on one stack: the robot, the simulator's control queryable, the map's HTTP API."""

    def __init__(
        self, sup: Supervisor, bus: Bus, world: World, map_url: str, observer: Observer, stop: threading.Event
    ) -> None:
        self.sup, self.bus, self.world, self.observer, self.stop = sup, bus, world, observer, stop
        self.robot = Robot(bus)
        self.http = httpx.Client(timeout=15)
        self.map_url = map_url
        self.grid = OccupancyGrid(world)

    def check(self) -> None:
        """Raise Interrupted when the run is stopping, StackError naming any service that has exited."""
        if self.stop.is_set():
            raise Interrupted
        dead = self.sup.dead()
        if dead:
            raise StackError("; ".join(f"{c.name} exited with {c.popen.returncode}:\n{c.tail()}" for c in dead))

    def control(self, **params: str) -> GroundTruth:
        """Ask the simulator (truth, move, remove); the observer learns the truth it answers with."""
        truth = self.bus.query(SIM_CONTROL, params, timeout_s=10)
        self.observer.truth(truth)
        return truth

    def map_objects(self) -> list[MapObject]:
        r = self.http.get(f"{self.map_url}/map")
        r.raise_for_status()
        return [MapObject(**{k: v for k, v in o.items() if k != "type"}) for o in r.json()["objects"]]

    def look(self, v: Viewpoint, dwell_s: float) -> bool:
        """Drive to ``v``, look at its point and wait ``dwell_s`` wall seconds; False when it cannot get there."""
        self.check()
        went = self.robot.run("navigate", Target(x=v.x, y=v.y, yaw=v.yaw), timeout_s=60)
        if went is None or went.status != "succeeded":
            return False
        self.robot.run("look_at", Target(x=v.look[0], y=v.look[1], z=v.look[2]), timeout_s=20)
        time.sleep(dwell_s)  # frames through perception and into the map (wall clock: perception's pace)
        return True

    def sim_now_ns(self) -> int:
        return self.control(op="truth").stamp_ns

    def settle(self, timeout_s: float = 120.0) -> int:
        """Wait until the observer has recorded a frame taken after now (perception and the truth renders
        lag behind the camera, more so on a busy host); returns now's sensor stamp (ns). Raises StackError
        when it is still behind after ``timeout_s``: figures read then would miss frames."""
        now = self.sim_now_ns()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.check()
            with self.observer.record.lock:
                if self.observer.record.frames and self.observer.record.frames[-1].stamp_ns >= now:
                    return now
            time.sleep(0.1)
        raise StackError(
            f"{self.bus.robot}: the bench's truth renders are still behind the frames after {timeout_s:.0f} s"
        )


@dataclass(frozen=True)
class Setup:
    """What every stack of a run shares: the simulator's camera, seed and clock, and the start-up limit."""

    camera: CameraSettings
    seed: int
    time_scale: float
    start_timeout_s: float


@contextmanager
def stack(
    world: World, perfect: bool, setup: Setup, endpoint: str, log_dir: Path, robot: str, stop: threading.Event
) -> Iterator[Run]:
    """Simulator, perception (not with ``perfect``) and mapstore for ``robot`` on the router; stops them on exit."""
    map_port = free_port()
    map_url = f"http://127.0.0.1:{map_port}"
    common = ["--connect", endpoint, "--robot", robot]
    services = {"sim", "mapstore"} | (set() if perfect else {"perception"})
    with Supervisor(log_dir, env=sim_env(setup.camera)) as sup:
        sup.start("sim", ["sim", *common, "--world", world.name, "--seed", str(setup.seed),
                          "--time-scale", str(setup.time_scale)])  # fmt: skip
        if not perfect:
            sup.start("perception", ["perception", *common])
        sup.start("mapstore", ["mapstore", *common, "--world", world.name, "--port", str(map_port),
                               "--database", str(log_dir / "map.sqlite")])  # fmt: skip
        settings = CommonSettings(robot=robot, zenoh=ZenohSettings(mode="client", connect=[endpoint]))
        with Bus.open(settings) as bus:
            observer = Observer(bus, world, setup.camera, perfect)
            try:
                missing = set(services)
                deadline = time.monotonic() + setup.start_timeout_s
                while missing and time.monotonic() < deadline and not sup.dead():
                    missing = bus.wait_for_services(services, 1.0)
                up = not sup.dead() and wait_for_port(map_port, max(1.0, deadline - time.monotonic()))
                if missing or sup.dead() or not up:
                    problems = [f"{c.name} exited with {c.popen.returncode}:\n{c.tail()}" for c in sup.dead()]
                    problems += [f"{n} never declared itself alive" for n in sorted(missing)]
                    raise StackError(f"{world.name}/{robot}: " + "; ".join(problems or ["the map port did not open"]))
                run = Run(sup, bus, world, map_url, observer, stop)
                try:
                    run.control(op="truth")
                    yield run
                finally:
                    run.http.close()
            finally:
                observer.close()


def survey(run: Run, views: list[Viewpoint], dwell_s: float, progress: Callable[[str], None]) -> None:
    """The robot's normal survey: every viewpoint in turn, looking at its furniture for ``dwell_s``."""
    for i, v in enumerate(views, 1):
        ok = run.look(v, dwell_s)
        if i == len(views) or i % 4 == 0 or not ok:
            progress(f"survey {i}/{len(views)}" + ("" if ok else f" (could not reach {v.furniture})"))
