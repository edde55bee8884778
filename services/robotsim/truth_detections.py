"""Perfect perception: the simulator's true instance masks and labels, lifted to Detections as perception lifts its own.

:class:`TruthCamera` holds a copy of the simulated scene built from the ground truth (the world's
furniture, the objects where :class:`shared.messages.GroundTruth` puts them, the user standing where
the world file says) and renders its instance ids from any camera pose. A camera frame's true masks,
its own sensor depth and :func:`services.perception.nodes.build_nodes` then make the Detections a
perfect model would have produced: every difference between such a map and the truth is the map's
doing, not the model's. The same render says which things a frame shows (:meth:`TruthCamera.view`).

Objects keep the yaw the world file gives them (the simulator's control queryable moves an object
without turning it; an added object has yaw 0, as the simulator adds it). Pure: no transport.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.perception.nodes import Frame, NodeSettings, build_nodes, depth_coarse
from services.perception.postprocess import SceneGraph, SGEntity
from services.robotsim.render import Renderer
from services.robotsim.scene import Distractor, ObjectState, Scene, SceneBuilder, Segment, objects_from_world
from services.robotsim.shapes import COLOUR_RGB, PERSON_PARTS, object_centre_height
from shared.camera import CameraInfo
from shared.geometry import decode_depth, pose_from_list
from shared.images import decode_rgb
from shared.messages import Detections, GroundTruth, RGBDFrame
from shared.vocabulary import THING_CLASSES
from shared.world import World

MODEL_NAME = "ground-truth"
# Of the image's pixels: 40 at 320x240, a 6x6 patch, about the least the model's input shows an object by.
VISIBLE_MIN_FRACTION = 40 / (320 * 240)


@dataclass(frozen=True)
class Seen:
    """One thing a frame shows: world id, label, visible pixels, median true depth (m), box centre (map frame)."""

    id: str
    label: str
    pixels: int
    depth_m: float
    position: tuple[float, float, float]


@dataclass(frozen=True)
class View:
    """A true render from one camera pose: instance ids and exact depth (H, W; metres, NaN where nothing)."""

    instance: NDArray[np.uint16]
    depth_true_m: NDArray[np.float32]
    seen: list[Seen]


class TruthCamera:
    """Renders what one camera sees of the true world (not thread-safe: one renderer, one scene)."""

    def __init__(self, world: World, camera: CameraInfo, nodes: NodeSettings | None = None) -> None:
        self.world = world
        self.camera = camera
        self.nodes = nodes or NodeSettings()
        self.builder = SceneBuilder(world)
        self.renderer = Renderer(camera)
        self.min_pixels = max(1, round(VISIBLE_MIN_FRACTION * camera.width * camera.height))
        self.yaw = {o.id: math.radians(o.yaw_deg) for o in world.objects}
        ux, uy = world.user.position
        self.person = Distractor(PERSON_PARTS, COLOUR_RGB["green"], (ux, uy, 0.0))
        self.scene: Scene = self.builder.build(objects_from_world(world), [self.person])

    def set_truth(self, truth: GroundTruth) -> None:
        """Rebuild the scene from the simulator's truth; held objects (robot or user) are not drawn."""
        objects = [
            ObjectState(
                o.id,
                o.label,
                o.attributes.get("colour", "white"),
                (o.position[0], o.position[1], o.position[2] - object_centre_height(o.label)),
                self.yaw.get(o.id, 0.0),
            )
            for o in truth.objects
            if not o.held and o.attributes.get("holder") != "user"
        ]
        self.scene = self.builder.build(objects, [self.person])

    def things(self) -> list[Segment]:
        """The segments of every object and piece of furniture in the scene (their boxes are map-frame)."""
        return [s for s in self.scene.segments.values() if s.label is not None and s.isthing and s.object_id]

    def view(self, T_map_camera: NDArray[np.floating]) -> View:
        """Render from ``T_map_camera`` (4x4); blocks about 20 ms at 320x240.

        ``seen``: the objects and furniture with at least ``min_pixels`` pixels (VISIBLE_MIN_FRACTION of the
        image) whose median depth lies within perception's range (``nodes.min_range_m`` to ``max_range_m``),
        what the frame can show the map."""
        r = self.renderer.render(self.scene, T_map_camera)
        ids, counts = np.unique(r.instance, return_counts=True)
        seen = []
        for sid, n in zip(ids.tolist(), counts.tolist(), strict=True):
            seg = self.scene.segments.get(sid)
            if seg is None or seg.label is None or not seg.isthing or seg.object_id is None or n < self.min_pixels:
                continue
            z = float(np.nanmedian(r.depth_true_m[r.instance == sid]))
            if self.nodes.min_range_m <= z <= self.nodes.max_range_m:
                centre = tuple(float(a + b) / 2 for a, b in zip(seg.aabb_min, seg.aabb_max, strict=True))
                seen.append(Seen(seg.object_id, seg.label, n, z, (centre[0], centre[1], centre[2])))
        return View(r.instance, r.depth_true_m, seen)

    def detections(self, msg: RGBDFrame, view: View) -> Detections:
        """The Detections a perfect model gives for ``msg``: its own colour and depth, ``view``'s true masks
        (``view`` rendered from the frame's pose) for every thing the frame shows, score 1, no relations."""
        cam = msg.camera
        rgb = decode_rgb(msg.rgb_encoding, msg.rgb, cam.width, cam.height)
        depth = decode_depth(msg.depth_encoding, msg.depth, cam.width, cam.height, msg.depth_scale)
        segment = {s.object_id: s.id for s in self.things()}
        graph = SceneGraph(
            entities=[
                SGEntity(s.label, THING_CLASSES.index(s.label), 1.0, view.instance == segment[s.id], True)
                for s in view.seen
            ]
        )
        frame = Frame(rgb=rgb, depth_m=depth, camera=cam, T_map_camera=pose_from_list(msg.T_map_camera))
        entities, _, _ = build_nodes(graph, frame, self.nodes)
        return Detections(
            robot=msg.robot,
            seq=msg.seq,
            stamp_ns=msg.stamp_ns,
            camera=cam,
            T_map_camera=msg.T_map_camera,
            model=MODEL_NAME,
            entities=entities,
            relations=[],
            timings_ms={},
            depth_coarse=depth_coarse(depth, self.nodes.depth_coarse_factor),
        )
