"""Panoptic scene-graph dataset export: rendered frames with segments, relations and poses (docs/DATASET.md).

Viewpoints are sampled the way a robot looks at tables and shelves: a camera 1.0 to 1.6 m up,
0.7 to 2.3 m in front of a support surface, aimed at a point on it (raised above a surface higher than
the eye); with ``--robot-views`` a share of them is taken from the simulated robot's own camera height
instead, never raised, as the robot sees a shelf's top board from below. Domain randomisation: light,
wall, floor and furniture colours, textures, object positions and colours, clutter (extra objects),
objects inside bowls and boxes, and void distractor shapes.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from services.robotsim.layout import vary_layout
from services.robotsim.navigation import OccupancyGrid
from services.robotsim.relations import relations
from services.robotsim.render import CAVITY_FLOOR, Renderer, SensorModel
from services.robotsim.scene import (
    Appearance,
    Distractor,
    FloorCells,
    ObjectState,
    Scene,
    SceneBuilder,
    objects_from_world,
    triple,
)
from services.robotsim.shapes import COLOUR_RGB, Kind, Part, object_extent
from shared.geometry import make_transform, pose_to_list
from shared.messages import CameraInfo
from shared.vocabulary import CLASSES, COLOURS, OBJECT_CLASSES, PREDICATES, THING_CLASSES
from shared.world import Support, World, WorldError, load_world

log = logging.getLogger("timesight.sim.export")

FORMAT = "timesight-psg"
VERSION = 1
DEPTH_SCALE = 0.001
APPEARANCE_EVERY = 8  # frames that share one randomised appearance of a world
ROBOT_EYE_M = 1.4  # the simulated robot's camera height (SimSettings camera.height_m)
SUPPORT_WEIGHT = {"table": 3.0, "desk": 3.0, "counter": 3.0, "shelf": 3.0, "cabinet": 1.5, "sofa": 1.0, "bed": 1.0}


@dataclass(frozen=True)
class ExportOptions:
    worlds: tuple[str, ...] = ("apartment", "office", "hospital")
    frames: int = 100
    height: int = 480
    width: int = 640
    seed: int = 0
    noise: bool = True
    randomise: bool = True
    robot_views: float = 0.0  # share of viewpoints at the robot's camera height (0 keeps older exports' frames)
    vary_furniture: bool = False  # a new furniture layout with every appearance (False keeps older exports' frames)


def camera_for(height: int, width: int) -> CameraInfo:
    """The default 640x480, f = 525 px camera scaled to ``width`` x ``height``."""
    sx, sy = width / 640.0, height / 480.0
    return CameraInfo(width=width, height=height, fx=525.0 * sx, fy=525.0 * sy, cx=(width - 1) / 2, cy=(height - 1) / 2)


def look_at(
    eye: Sequence[float] | NDArray[np.floating], target: Sequence[float] | NDArray[np.floating], roll: float = 0.0
) -> NDArray[np.float64]:
    """T_map_camera of an OpenCV optical camera at ``eye`` looking at ``target`` (map frame, z up)."""
    e, t = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = t - e
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    if roll:
        c, s = math.cos(roll), math.sin(roll)
        x, y = c * x + s * y, -s * x + c * y
    return make_transform(np.stack([x, y, z], 1), e.tolist())


class FrameSampler:
    """Random scenes and viewpoints of one world (all randomness from ``rng``)."""

    def __init__(
        self,
        world: World,
        rng: np.random.Generator,
        randomise: bool = True,
        robot_views: float = 0.0,
        vary_furniture: bool = False,
    ) -> None:
        self.base_world = world
        self.rng = rng
        self.randomise = randomise
        self.robot_views = robot_views
        self.vary_furniture = vary_furniture
        self.floor_cells = FloorCells(world)  # depends on the rooms only, which no randomisation changes
        self._furnish(world, Appearance())

    def _furnish(self, world: World, appearance: Appearance) -> None:
        """Set up the supports, free space and scene builder of ``world`` (the base world or a new layout)."""
        self.world = world
        self.supports = [s for s in world.supports() if s.half[0] > 0.1 and s.half[1] > 0.1]
        if not self.supports:
            raise WorldError(f"world {world.name}: no support surface (table, shelf, ...) for the export to look at")
        furniture = world.furniture_by_id()
        # a shelf's boards share its weight, so shelves are not looked at more often than tables
        self.support_weights = np.array(
            [
                SUPPORT_WEIGHT.get(furniture[s.furniture].label, 1.0) / furniture[s.furniture].levels
                for s in self.supports
            ]
        )
        self.support_weights /= self.support_weights.sum()
        self.grid = OccupancyGrid(world, radius_m=0.2, resolution_m=0.05)
        self.builder = SceneBuilder(world, appearance, self.floor_cells)

    def new_appearance(self) -> None:
        """Draw a new appearance (and, with ``vary_furniture``, a new furniture layout) of the base world."""
        appearance = Appearance.random(self.base_world, self.rng) if self.randomise else Appearance()
        if self.randomise and self.vary_furniture:
            self._furnish(vary_layout(self.base_world, self.rng), appearance)
        else:
            self.builder = SceneBuilder(self.world, appearance, self.floor_cells)

    def _random_support(self) -> Support:
        return self.supports[int(self.rng.choice(len(self.supports), p=self.support_weights))]

    def _place_on(
        self, support: Support, label: str, taken: list[tuple[float, float, float]]
    ) -> tuple[float, float, float]:
        ex, ey, _ = object_extent(label)
        margin = max(ex, ey) / 2
        for _ in range(8):
            hu, hv = max(support.half[0] - margin, 0.0), max(support.half[1] - margin, 0.0)
            uv = self.rng.uniform([-hu, -hv], [hu, hv])
            xy = support.to_map(uv)
            if all(abs(z - support.centre[2]) > 0.02 or math.hypot(x - xy[0], y - xy[1]) > 0.1 for x, y, z in taken):
                break
        return (float(xy[0]), float(xy[1]), float(support.centre[2]))

    def objects(self, focus: Support | None = None) -> tuple[list[ObjectState], list[Distractor]]:
        """The world's objects rearranged and recoloured, plus clutter (most of it on ``focus``), nesting and
        distractors."""
        base = objects_from_world(self.world)
        if not self.randomise:
            return base, []
        rng = self.rng
        out: list[ObjectState] = []
        taken: list[tuple[float, float, float]] = []
        for o in base:
            colour = str(rng.choice(COLOURS)) if rng.random() < 0.3 else o.colour
            if rng.random() < 0.6:
                pos = self._place_on(self._random_support(), o.label, taken)
                o = o.moved(pos, float(rng.uniform(-math.pi, math.pi)))
            o = ObjectState(o.id, o.label, colour, o.base, o.yaw)
            taken.append(o.base)
            out.append(o)
        n_focus = int(rng.integers(2, 9)) if focus is not None else 0
        for k in range(n_focus + int(rng.integers(0, 5))):
            label = str(rng.choice(OBJECT_CLASSES))
            support = focus if focus is not None and k < n_focus else self._random_support()
            pos = self._place_on(support, label, taken)
            taken.append(pos)
            out.append(
                ObjectState(f"clutter_{k}", label, str(rng.choice(COLOURS)), pos, float(rng.uniform(-3.14, 3.14)))
            )
        containers = [o for o in out if o.label in ("bowl", "box")]
        for c in containers:
            if rng.random() < 0.35:
                label = str(rng.choice(("apple", "banana", "phone", "remote")))
                ex = object_extent(c.label)
                z = c.base[2] + (ex[2] * CAVITY_FLOOR if c.label == "bowl" else ex[2])  # on the inner floor or the lid
                out.append(
                    ObjectState(f"nested_{c.id}", label, str(rng.choice(COLOURS)), (c.base[0], c.base[1], z), c.yaw)
                )
        distractors: list[Distractor] = []
        for _ in range(int(rng.integers(0, 4))):
            support = focus if focus is not None and rng.random() < 0.5 else self._random_support()
            size = rng.uniform(0.04, 0.16, 3)
            kind = Kind(int(rng.choice([Kind.BOX, Kind.CYLINDER, Kind.SPHERE])))
            if kind == Kind.SPHERE:
                size[:] = size[0]
            if kind == Kind.CYLINDER:
                size[1] = size[0]
            part = Part(
                kind, (0.0, 0.0, float(size[2]) / 2), (float(size[0]) / 2, float(size[1]) / 2, float(size[2]) / 2)
            )
            rgb = triple(rng.uniform(0.05, 0.95, 3))
            pos = self._place_on(support, "box", taken)
            distractors.append(Distractor((part,), rgb, pos, float(rng.uniform(-3.14, 3.14))))
        return out, distractors

    def _free(self, xy: NDArray[np.float64], room: str | None) -> bool:
        """Whether a camera may stand at ``xy``: in ``room``, 0.2 m clear of walls and furniture."""
        return room is not None and self.grid.is_free(xy) and self.world.room_of(xy) == room

    def viewpoint(self, focus: Support | None = None) -> NDArray[np.float64]:
        """T_map_camera looking at ``focus`` (or a random support surface) from in front of it.

        A share ``robot_views`` of them stands where the robot would: the eye at its camera height,
        0.7 to 1.6 m away, not raised above a surface higher than the eye. Falls back to other supports,
        then to a random room view, when no free spot sees it.
        """
        rng = self.rng
        robot = self.robot_views > 0 and rng.random() < self.robot_views  # no draw at 0: older exports unchanged
        furniture = self.world.furniture_by_id()
        for attempt in range(50):
            s = focus if focus is not None and attempt < 30 else self._random_support()
            f = furniture[s.furniture]
            room = self.world.room_of(s.centre[:2])
            uv = rng.uniform([-s.half[0], -s.half[1]], [s.half[0], s.half[1]]) * 0.8
            target = np.array([*s.to_map(uv), s.centre[2] + rng.uniform(0.0, 0.1)])
            if f.label == "shelf":  # open side is local -y
                base_dir = f.yaw - math.pi / 2
                az = base_dir + rng.uniform(-0.6, 0.6)
            else:
                az = rng.uniform(-math.pi, math.pi)
            dist = rng.uniform(0.7, 1.6) if robot else rng.uniform(0.7, 2.3)
            eye_xy = target[:2] + dist * np.array([math.cos(az), math.sin(az)])
            if not self._free(eye_xy, room):
                continue
            eye = np.array([eye_xy[0], eye_xy[1], ROBOT_EYE_M if robot else rng.uniform(1.0, 1.6)])
            if not robot and target[2] > eye[2] - 0.05:
                eye[2] = min(target[2] + rng.uniform(0.2, 0.5), 1.8)
            return look_at(eye, target + rng.normal(0, 0.05, 3), float(rng.normal(0, 0.02)))
        # fallback: somewhere free in a random room, looking ahead and down
        for _ in range(200):
            spec = self.world.room_specs[int(rng.integers(len(self.world.room_specs)))]
            poly = np.asarray(spec.polygon)
            xy = rng.uniform(poly.min(0), poly.max(0))
            if self._free(xy, spec.id):
                yaw = rng.uniform(-math.pi, math.pi)
                eye = np.array([xy[0], xy[1], 1.4])
                ahead = eye + np.array([math.cos(yaw), math.sin(yaw), -math.tan(rng.uniform(0.2, 0.6))])
                return look_at(eye, ahead)
        raise RuntimeError(f"world {self.world.name}: found no free viewpoint")

    def frame(self) -> tuple[Scene, NDArray[np.float64]]:
        """A randomised scene and a viewpoint on the support surface most of its clutter stands on."""
        focus = self._random_support()
        objects, distractors = self.objects(focus)
        return self.builder.build(objects, distractors), self.viewpoint(focus)


def nearest_colour(rgb: NDArray[np.floating]) -> str:
    names = list(COLOUR_RGB)
    table = np.asarray([COLOUR_RGB[n] for n in names])
    return names[int(np.argmin(((table - np.asarray(rgb)) ** 2).sum(1)))]


def frame_record(
    world: str,
    scene: Scene,
    T_map_camera: NDArray[np.float64],
    instance: NDArray[np.uint16],
    depth_true: NDArray[np.float32],
    rgb: NDArray[np.uint8],
    min_area: int,
) -> tuple[NDArray[np.uint16], dict[str, object]]:
    """The panoptic image (segment ids 1..K, 0 void) and the frame's JSON record."""
    ids, areas = np.unique(instance, return_counts=True)
    keep = [
        int(i)
        for i, n in zip(ids, areas, strict=True)
        if i != 0 and n >= min_area and scene.segments[int(i)].label is not None
    ]
    lut = np.zeros(int(instance.max()) + 1, dtype=np.uint16)
    for new, old in enumerate(keep, start=1):
        lut[old] = new
    panoptic = lut[instance]
    class_index = {c: k for k, c in enumerate(CLASSES)}
    segments = []
    for new, old in enumerate(keep, start=1):
        seg = scene.segments[old]
        ys, xs = np.nonzero(panoptic == new)
        colour = seg.colour or nearest_colour(rgb[ys, xs].mean(0) / 255.0)
        segments.append(
            {
                "id": new,
                "label": seg.label,
                "class_id": class_index[str(seg.label)],
                "isthing": seg.label in THING_CLASSES,
                "object_id": seg.object_id,
                "bbox": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                "area": len(xs),
                "attributes": {"colour": colour},
            }
        )
    triples = relations(scene, instance, depth_true, min_area)
    rels = [
        {"subject": int(lut[t.subject]), "predicate": t.predicate, "object": int(lut[t.object])}
        for t in triples
        if lut[t.subject] and lut[t.object]
    ]
    record: dict[str, object] = {
        "world": world,
        "T_map_camera": pose_to_list(T_map_camera),
        "segments": segments,
        "relations": rels,
    }
    return panoptic, record


def write_png(path: Path, image: NDArray[np.uint8] | NDArray[np.uint16]) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


class Progress:
    """A one-line progress bar on stderr (CLI progress, not logging)."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label, self.start, self.last = total, label, time.monotonic(), 0.0

    def __call__(self, done: int) -> None:
        now = time.monotonic()
        if done < self.total and now - self.last < 0.5:
            return
        self.last = now
        rate = done / max(now - self.start, 1e-9)
        eta = (self.total - done) / rate if rate > 0 else 0.0
        bar = "#" * int(30 * done / max(self.total, 1))
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {done}/{self.total} {rate:.1f} frames/s eta {eta:.0f} s")
        if done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


class _FrameWriter:
    """Renders and writes frames by number; every frame draws from its own seed, so any subset of frames
    (another worker, a resumed export) comes out the same."""

    def __init__(self, out: Path, options: ExportOptions) -> None:
        self.options = options
        self.worlds = [load_world(w) for w in options.worlds]
        self.samplers = [
            FrameSampler(
                w,
                np.random.default_rng([options.seed, k]),
                options.randomise,
                options.robot_views,
                options.vary_furniture,
            )
            for k, w in enumerate(self.worlds)
        ]
        self.blocks = [-1] * len(self.samplers)  # the appearance block each sampler is set up for
        self.renderer = Renderer(camera_for(options.height, options.width), SensorModel())
        self.frames_dir = out / "frames"
        self.min_area = max(4, options.height * options.width // 4000)

    def write(self, i: int) -> None:
        o = self.options
        k = i % len(self.samplers)
        sampler = self.samplers[k]
        block = (i // len(self.samplers)) // APPEARANCE_EVERY
        if self.blocks[k] != block:
            sampler.rng = np.random.default_rng([o.seed, k, block, 0])
            sampler.new_appearance()
            self.blocks[k] = block
        sampler.rng = np.random.default_rng([o.seed, i, 1])
        scene, T = sampler.frame()
        r = self.renderer.render(scene, T, noise=o.noise, rng=np.random.default_rng([o.seed, i, 2]))
        panoptic, record = frame_record(sampler.world.name, scene, T, r.instance, r.depth_true_m, r.rgb, self.min_area)
        stem = self.frames_dir / f"{i:06d}"
        write_png(stem.with_suffix(".rgb.png"), np.ascontiguousarray(r.rgb[..., ::-1]))  # OpenCV writes BGR
        depth_mm = np.clip(np.rint(np.nan_to_num(r.depth_m, nan=0.0) / DEPTH_SCALE), 0, 65535).astype(np.uint16)
        write_png(stem.with_suffix(".depth.png"), depth_mm)
        write_png(stem.with_suffix(".panoptic.png"), panoptic)
        # the record last: a frame whose json exists is complete (resume relies on it)
        stem.with_suffix(".json").write_text(json.dumps(record))


_WRITER: _FrameWriter | None = None  # one per worker process


def _worker_init(out: Path, options: ExportOptions) -> None:
    global _WRITER
    _WRITER = _FrameWriter(out, options)


def _worker_write(frames: list[int]) -> int:
    assert _WRITER is not None
    for i in frames:
        _WRITER.write(i)
    return len(frames)


def export(
    out: Path,
    options: ExportOptions,
    progress: Callable[[int], None] | None = None,
    workers: int = 1,
    resume: bool = False,
) -> dict[str, object]:
    """Write ``options.frames`` frames under ``out`` (see docs/DATASET.md); returns meta.json's content.

    ``workers`` > 1 renders in that many processes; ``resume`` skips frames whose json already exists.
    The files do not depend on either.
    """
    frames_dir = out / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    todo = [i for i in range(options.frames) if not (resume and (frames_dir / f"{i:06d}.json").exists())]
    done = options.frames - len(todo)
    if progress is not None:
        progress(done)
    if workers <= 1:
        writer = _FrameWriter(out, options)
        worlds = writer.worlds
        for i in todo:
            writer.write(i)
            done += 1
            if progress is not None:
                progress(done)
    else:
        worlds = [load_world(w) for w in options.worlds]
        # frames of one appearance block stay together, so a worker rarely rebuilds a scene's appearance
        chunk = len(worlds) * 4
        chunks = [todo[k : k + chunk] for k in range(0, len(todo), chunk)]
        with multiprocessing.get_context("spawn").Pool(workers, _worker_init, (out, options)) as pool:
            for n in pool.imap_unordered(_worker_write, chunks):
                done += n
                if progress is not None:
                    progress(done)
    camera = camera_for(options.height, options.width)
    meta: dict[str, object] = {
        "format": FORMAT,
        "version": VERSION,
        "classes": list(CLASSES),
        "thing_classes": list(THING_CLASSES),
        "predicates": list(PREDICATES),
        "camera": {
            "width": camera.width,
            "height": camera.height,
            "fx": camera.fx,
            "fy": camera.fy,
            "cx": camera.cx,
            "cy": camera.cy,
        },
        "depth_scale": DEPTH_SCALE,
        "frames": options.frames,
        "worlds": [w.name for w in worlds],
        "seed": options.seed,
        "robot_views": options.robot_views,
        "vary_furniture": options.vary_furniture,
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    log.info("exported %d frames of %s to %s", options.frames, meta["worlds"], out)
    return meta
