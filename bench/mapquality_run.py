"""One map-quality run: the stack of one world, the survey, the scripted changes, and what the camera showed."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import msgspec
import numpy as np
from numpy.typing import NDArray

from bench.mapquality_score import MATCH_M
from services.demo import Robot, Viewpoint
from services.robotsim.bridge import SIM_CONTROL
from services.robotsim.navigation import OccupancyGrid
from services.robotsim.robot import RobotPose, T_map_camera, head_angles_to
from services.robotsim.settings import CameraSettings
from services.robotsim.shapes import object_centre_height
from services.robotsim.truth_detections import Seen, TruthCamera
from services.supervisor import Supervisor, free_port, wait_for_port
from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.geometry import invert, pose_from_list, transform_points
from shared.messages import Detections, GroundTruth, MapEvent, MapObject, RGBDFrame, Target, TruthObject
from shared.topics import DETECTIONS, MAP_EVENTS, RGBD
from shared.world import World

# The e2e benchmark's camera: the default 640x480 (fx = fy = 525) at half the size.
CAMERA = CameraSettings(width=320, height=240, fx=262.5, fy=262.5)
SIM_ENV = {
    "TIMESIGHT_SIM__CAMERA__WIDTH": str(CAMERA.width),
    "TIMESIGHT_SIM__CAMERA__HEIGHT": str(CAMERA.height),
    "TIMESIGHT_SIM__CAMERA__FX": str(CAMERA.fx),
    "TIMESIGHT_SIM__CAMERA__FY": str(CAMERA.fy),
}
COARSE = 8  # true depth kept per frame at every 8th pixel, for "is this point in view" after the run
OCCLUSION_MARGIN_M = 0.3  # a point this much behind the true surface at its pixel is hidden
MAX_RANGE_M = 4.0  # perception's distance filter


class StackError(RuntimeError):
    """A service did not start or died; the message holds the tail of its log."""


class Interrupted(Exception):
    """The run is stopping (Ctrl-C, or another stack failed): a job ends at its next look."""


@dataclass(frozen=True)
class FrameRecord:
    """A frame the map received: sensor stamp, true camera pose, coarse true depth, what it showed."""

    stamp_ns: int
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


def in_view(f: FrameRecord, p_map: tuple[float, float, float] | list[float]) -> bool:
    """Whether map point ``p_map`` lies in the frame's image, within range and not behind a true surface."""
    p = transform_points(invert(f.T_map_camera), np.asarray([p_map], dtype=np.float64))[0]
    if not 0.2 <= p[2] <= MAX_RANGE_M:
        return False
    c = CAMERA.info()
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

    def __init__(self, bus: Bus, world: World, perfect: bool) -> None:
        self.bus = bus
        self.perfect = perfect
        self.camera = TruthCamera(world, CAMERA.info())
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
                self.record.frames.append(FrameRecord(msg.stamp_ns, T, coarse, view.seen))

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

    def settle(self, timeout_s: float = 20.0) -> int:
        """Wait until the observer has recorded a frame taken after now (perception and the truth render
        lag behind the camera); returns now's sensor stamp (ns)."""
        now = self.sim_now_ns()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.observer.record.lock:
                if self.observer.record.frames and self.observer.record.frames[-1].stamp_ns >= now:
                    break
            time.sleep(0.1)
        return now


@contextmanager
def stack(
    world: World, perfect: bool, endpoint: str, log_dir: Path, robot: str, seed: int, time_scale: float,
    start_timeout_s: float, stop: threading.Event,
) -> Iterator[Run]:  # fmt: skip
    """Simulator, perception (not with ``perfect``) and mapstore for ``robot`` on the router; stops them on exit."""
    map_port = free_port()
    map_url = f"http://127.0.0.1:{map_port}"
    common = ["--connect", endpoint, "--robot", robot]
    services = {"sim", "mapstore"} | (set() if perfect else {"perception"})
    with Supervisor(log_dir, env=SIM_ENV) as sup:
        sup.start("sim", ["sim", *common, "--world", world.name, "--seed", str(seed),
                          "--time-scale", str(time_scale)])  # fmt: skip
        if not perfect:
            sup.start("perception", ["perception", *common])
        sup.start("mapstore", ["mapstore", *common, "--world", world.name, "--port", str(map_port),
                               "--database", str(log_dir / "map.sqlite")])  # fmt: skip
        settings = CommonSettings(robot=robot, zenoh=ZenohSettings(mode="client", connect=[endpoint]))
        with Bus.open(settings) as bus:
            observer = Observer(bus, world, perfect)
            try:
                missing = set(services)
                deadline = time.monotonic() + start_timeout_s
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


def support_of(world: World, position: list[float] | tuple[float, float, float], centre_z: float) -> str | None:
    """The furniture an object stands on (its base ``centre_z`` below its centre), or None on the floor."""
    base_z = position[2] - centre_z
    for s in world.supports():
        if abs(s.centre[2] - base_z) < 0.03 and bool(s.contains(np.asarray(position[:2]))):
            return s.furniture
    return None


def free_spot(
    world: World, furniture: str, label: str, truth: GroundTruth, rng: np.random.Generator, margin_m: float = 0.1
) -> tuple[float, float, float] | None:
    """A random point on the top of ``furniture`` (map x, y, surface z) at least 0.15 m from every object and
    farther than MATCH_M from any other ``label``: the map cannot take one of those for the moved object."""
    tops = [s for s in world.supports() if s.furniture == furniture]
    if not tops:
        return None
    top = max(tops, key=lambda s: s.centre[2])
    hu, hv = top.half[0] - margin_m, top.half[1] - margin_m
    if hu <= 0 or hv <= 0:
        return None
    for _ in range(30):
        xy = top.to_map(rng.uniform([-hu, -hv], [hu, hv]))
        gaps = [(o.label, math.dist(o.position[:2], xy)) for o in truth.objects]
        if all(d >= 0.15 and (lb != label or d > MATCH_M) for lb, d in gaps):
            return float(xy[0]), float(xy[1]), float(top.centre[2])
    return None


def behind_person(world: World, grid: OccupancyGrid, target: tuple[float, float, float]) -> Viewpoint | None:
    """A free spot from which the user stands between the camera and ``target`` (1.0-1.6 m past the user)."""
    ux, uy = world.user.position
    dx, dy = ux - target[0], uy - target[1]
    d = math.hypot(dx, dy)
    if not 0.4 <= d <= 2.2:
        return None
    for beyond in (1.0, 1.3, 1.6):
        x, y = ux + dx / d * beyond, uy + dy / d * beyond
        if grid.is_free((x, y)) and d + beyond <= MAX_RANGE_M - 0.3:
            return Viewpoint("user", x, y, math.atan2(-dy, -dx), target)
    return None


# ------------------------------------------------------------------ reading the record


def map_after(events: list[MapEvent], stamp_ns: int) -> dict[str, MapObject]:
    """The map's objects as the events up to sensor time ``stamp_ns`` left them (revision order)."""
    state: dict[str, MapObject] = {}
    for ev in sorted(events, key=lambda e: e.revision):
        if ev.stamp_ns > stamp_ns or not isinstance(ev.payload, MapObject):
            continue
        if ev.kind == "object_removed":
            state.pop(ev.payload.id, None)
        else:
            state[ev.payload.id] = ev.payload
    return state


def first_event(events: list[MapEvent], since_ns: int, test: Callable[[MapEvent, MapObject], bool]) -> MapEvent | None:
    """The first object event (revision order) at or after ``since_ns`` that passes ``test``."""
    for ev in sorted(events, key=lambda e: e.revision):
        if ev.stamp_ns >= since_ns and isinstance(ev.payload, MapObject) and test(ev, ev.payload):
            return ev
    return None


def gone(ev: MapEvent, o: MapObject) -> bool:
    """The event takes the object off the map or marks it missing."""
    return ev.kind == "object_removed" or o.state == "missing"


def present_near(label: str, p: list[float], but: set[str]) -> Callable[[MapEvent, MapObject], bool]:
    """An event that leaves an object of ``label`` on the map within MATCH_M of ``p`` (not one of ``but``)."""
    return lambda ev, m: (
        m.label == label and m.id not in but and not gone(ev, m) and math.dist(m.position, p) <= MATCH_M
    )


def left(map_id: str, p: list[float]) -> Callable[[MapEvent, MapObject], bool]:
    """An event that drops object ``map_id``, marks it missing or puts it farther than MATCH_M from ``p``."""
    return lambda ev, m: m.id == map_id and (gone(ev, m) or math.dist(m.position, p) > MATCH_M)


# ------------------------------------------------------------------ scripted changes


@dataclass(frozen=True)
class Plan:
    """Which objects the scripted changes touch (truth ids) and where the moved ones go."""

    moves: list[tuple[str, str, tuple[float, float, float]]]  # id, new furniture, new base
    removals: list[str]
    hidden: tuple[str, Viewpoint] | None


def plan_changes(
    world: World, grid: OccupancyGrid, views: list[Viewpoint], truth: GroundTruth, n_moves: int, n_removals: int,
    rng: np.random.Generator,
) -> Plan:  # fmt: skip
    """From the truth alone, so both perception modes get the same plan. Of the objects the viewpoint of
    their own furniture shows (so the robot can see their place empty): the one nearest the user that a
    spot behind the user hides, then ``n_moves`` to move to free spots on other surveyed furniture that
    its viewpoint shows, and ``n_removals`` to remove."""
    camera = TruthCamera(world, CAMERA.info())
    by_furniture = {v.furniture: v for v in views}

    def shows(v: Viewpoint, oid: str, t: GroundTruth = truth) -> bool:
        camera.set_truth(t)
        return any(s.id == oid for s in camera.view(camera_pose(v)).seen)

    cands = [o for o in truth.objects if home_of(world, o) in by_furniture]
    cands = [o for o in cands if shows(by_furniture[home_of(world, o) or ""], o.id)]
    ux, uy = world.user.position
    hidden = None
    for o in sorted(cands, key=lambda o: math.hypot(o.position[0] - ux, o.position[1] - uy)):
        spot = behind_person(world, grid, (o.position[0], o.position[1], o.position[2]))
        if spot is not None and not shows(spot, o.id):
            hidden = (o.id, spot)
            break
    rest = [o for o in cands if hidden is None or o.id != hidden[0]]
    order = [rest[i] for i in rng.permutation(len(rest))]
    moves = []
    for o in order[:n_moves]:
        others = [f for f in sorted(by_furniture) if f != home_of(world, o)]
        for k in rng.permutation(len(others)):
            spot = free_spot(world, others[k], o.label, truth, rng)
            if spot is not None and shows(by_furniture[others[k]], o.id, moved_to(truth, o.id, spot)):
                moves.append((o.id, others[k], spot))
                break
    removals = [o.id for o in order[n_moves : n_moves + n_removals]]
    return Plan(moves, removals, hidden)


def camera_pose(v: Viewpoint) -> NDArray[np.float64]:
    """T_map_camera of the robot standing at ``v`` and looking at its point, as the simulator turns it."""
    yaw, tilt = head_angles_to(RobotPose(v.x, v.y, v.yaw), v.look, CAMERA.height_m)
    return T_map_camera(RobotPose(v.x, v.y, yaw).with_head(pan=0.0, tilt=tilt), CAMERA.height_m)


def moved_to(truth: GroundTruth, oid: str, base: tuple[float, float, float]) -> GroundTruth:
    """The truth with object ``oid`` standing at ``base``."""
    objects = [
        o
        if o.id != oid
        else msgspec.structs.replace(o, position=[base[0], base[1], base[2] + object_centre_height(o.label)])
        for o in truth.objects
    ]
    return msgspec.structs.replace(truth, objects=objects)


def home_of(world: World, o: TruthObject) -> str | None:
    """The furniture a true object stands on."""
    return support_of(world, o.position, object_centre_height(o.label))


def do_changes(
    run: Run, views: list[Viewpoint], plan: Plan, matched: dict[str, str], dwell_s: float,
    progress: Callable[[str], None],
) -> dict[str, Any]:  # fmt: skip
    """Carry out ``plan`` (hide, move, remove), the robot looking as a person would expect; the figures.

    ``matched``: truth id -> map id after the survey. A removed or hidden object the survey did not map
    is reported (``map_id`` None) but not scored; a moved one is scored on its new place alone.
    """
    record = run.observer.record
    by_furniture = {v.furniture: v for v in views}
    start_ns = run.sim_now_ns()
    before = {o.id: o for o in run.control(op="truth").objects}
    out: dict[str, Any] = {"hidden": None, "moves": [], "removals": []}
    touched: set[str] = set()
    hidden: dict[str, Any] | None = None

    if plan.hidden is not None:
        oid, spot = plan.hidden
        o = before[oid]
        t0 = run.sim_now_ns()
        run.look(spot, 2 * dwell_s)
        t1 = run.settle()
        run.look(by_furniture[home_of(run.world, o) or ""], dwell_s)
        frames = [f for f in record.frames_since(t0) if f.stamp_ns <= t1]
        occluded = sum(not any(s.id == oid for s in f.seen) and in_view(_unoccluded(f), o.position) for f in frames)
        hidden = {"id": oid, "label": o.label, "map_id": matched.get(oid), "since_ns": t0,
                  "frames_behind_person": len(frames), "frames_occluded": occluded}  # fmt: skip
        progress(f"hid the {o.label} behind the user: {occluded}/{len(frames)} frames occluded")

    for oid, furniture, base in plan.moves:
        o = before[oid]
        touched.add(oid)
        t0 = run.sim_now_ns()
        moved = run.control(op="move", id=oid, x=f"{base[0]:.3f}", y=f"{base[1]:.3f}", z=f"{base[2]:.3f}")
        new = next(x for x in moved.objects if x.id == oid).position
        run.look(by_furniture[home_of(run.world, o) or ""], dwell_s)
        run.look(by_furniture[furniture], 2 * dwell_s)
        run.settle()
        with record.lock:
            earlier = map_after(record.events, t0)
        there_already = {m.id for m in earlier.values() if m.label == o.label and math.dist(m.position, new) <= MATCH_M}
        there = first_event(record.events, t0, present_near(o.label, new, there_already))
        shown = [f.stamp_ns for f in record.frames_since(t0) if any(s.id == oid for s in f.seen)]
        obs = None if there is None else sum(s <= there.stamp_ns for s in shown)
        kept = there is not None and there.payload.id == matched.get(oid)  # type: ignore[union-attr]
        out["moves"].append({"id": oid, "label": o.label, "to": furniture, "from_position": o.position,
                             "to_position": new, "map_id": matched.get(oid), "mapped": there is not None,
                             "observations": obs, "frames_showing_it": len(shown), "kept_id": kept})  # fmt: skip
        if there is None:
            progress(f"moved the {o.label} to the {furniture}: NOT mapped there ({len(shown)} frames showed it)")
        else:
            progress(f"moved the {o.label} to the {furniture}: mapped after {obs} of {len(shown)} observations, "
                     f"{'same' if kept else 'NEW'} id")  # fmt: skip

    for oid in plan.removals:
        o = before[oid]
        touched.add(oid)
        t0 = run.sim_now_ns()
        run.control(op="remove", id=oid)
        run.look(by_furniture[home_of(run.world, o) or ""], 2 * dwell_s)
        run.settle()
        mid = matched.get(oid)
        cleared = None if mid is None else first_event(record.events, t0, left(mid, o.position))
        views_of_place = [f.stamp_ns for f in record.frames_since(t0) if in_view(f, o.position)]
        views_n = None if cleared is None else sum(s <= cleared.stamp_ns for s in views_of_place)
        out["removals"].append({"id": oid, "label": o.label, "map_id": mid, "detected": cleared is not None,
                                "views_of_place": len(views_of_place), "views_until_detected": views_n})  # fmt: skip
        if mid is None:
            progress(f"removed the {o.label}: not in the survey's map, not scored")
        elif cleared is None:
            progress(f"removed the {o.label}: NOT detected ({len(views_of_place)} views of its place)")
        else:
            progress(f"removed the {o.label}: detected after {views_n} of {len(views_of_place)} views of its place")

    # a false removal: a survey-matched thing nobody touched that the map dropped or marked missing
    false_removed = []
    for tid, mid in matched.items():
        if tid in touched:
            continue
        ev = first_event(record.events, start_ns, lambda ev, m, mid=mid: m.id == mid and gone(ev, m))
        if ev is not None:
            false_removed.append({"id": tid, "map_id": mid, "event": ev.kind})
    out["false_removed"] = false_removed
    if hidden is not None:  # kept: the map never dropped it nor marked it missing, to the end of the run
        mid = hidden["map_id"]
        lost = (
            None
            if mid is None
            else first_event(record.events, hidden.pop("since_ns"), lambda ev, m: m.id == mid and gone(ev, m))
        )
        out["hidden"] = {**hidden, "kept": None if mid is None else lost is None}
        if mid is not None:
            progress(f"the {hidden['label']} hidden behind the user was {'kept' if lost is None else 'LOST'}")
    return out


def _unoccluded(f: FrameRecord) -> FrameRecord:
    """The frame with no surface at all: ``in_view`` then asks only whether a point is in the frustum."""
    return FrameRecord(f.stamp_ns, f.T_map_camera, np.full_like(f.depth_coarse_m, np.nan), f.seen)
