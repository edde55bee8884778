"""Node construction on analytic RGB-D frames: centroids, extents, colours, filters, relations."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.perception.nodes import Frame, NodeSettings, build_nodes, colour_name, depth_coarse
from services.perception.postprocess import SceneGraph, SGEntity, SGRelation
from shared.geometry import decode_depth, pose_from_list
from shared.images import decode_rgb
from shared.masks import decode_mask
from shared.messages import RGBDFrame
from tests.perception.scenes import camera_pose, render_boxes

BLUE, RED = (30, 60, 200), (200, 30, 30)


def decoded(msg: RGBDFrame) -> Frame:
    cam = msg.camera
    return Frame(
        rgb=decode_rgb(msg.rgb_encoding, msg.rgb, cam.width, cam.height),
        depth_m=decode_depth(msg.depth_encoding, msg.depth, cam.width, cam.height, msg.depth_scale),
        camera=cam,
        T_map_camera=pose_from_list(msg.T_map_camera),
    )


def graph_from_colour(frame: Frame, stride: int = 4, bleed_px: int = 0) -> SceneGraph:
    """Ground-truth-like masks at mask resolution: blue -> bottle, red -> cup (optionally dilated)."""
    rgb = frame.rgb.astype(int)
    ents = []
    for label, ch in (("bottle", 2), ("cup", 0)):
        others = np.delete(rgb, ch, axis=2).max(axis=2)
        full = (rgb[..., ch] - others) > 60
        if bleed_px:
            full = cv2.dilate(full.astype(np.uint8), np.ones((2 * bleed_px + 1,) * 2, np.uint8)).astype(bool)
        small = cv2.resize(full.astype(np.uint8), (frame.rgb.shape[1] // stride, frame.rgb.shape[0] // stride),
                           interpolation=cv2.INTER_NEAREST).astype(bool)  # fmt: skip
        ents.append(SGEntity(label=label, class_id=0, score=0.9, mask=small, isthing=True))
    rels = [SGRelation(subject_idx=0, predicate="next to", object_idx=1, score=0.8)]
    return SceneGraph(entities=ents, relations=rels)


T = camera_pose((0.0, 0.0, 1.2), yaw=0.0, pitch=0.5)
BOTTLE = ((1.5, 0.2, 0.85), (0.08, 0.08, 0.25), BLUE)
CUP = ((1.4, -0.3, 0.8), (0.1, 0.1, 0.12), RED)


def test_centroids_and_extents_match_the_boxes() -> None:
    frame = decoded(render_boxes(T, [BOTTLE, CUP]))
    entities, relations, _ = build_nodes(graph_from_colour(frame), frame, NodeSettings())
    assert [e.label for e in entities] == ["bottle", "cup"]
    for e, (centre, size, _) in zip(entities, [BOTTLE, CUP], strict=True):
        np.testing.assert_allclose(e.centroid, centre, atol=0.02)
        np.testing.assert_allclose(e.extent, size, atol=0.1)
        pts = np.frombuffer(e.points, "<f4").reshape(-1, 3)
        assert 12 <= len(pts) <= 256
        assert np.abs(pts - np.asarray(centre)).max() < 0.2  # surface points lie on the object
        mask = decode_mask(e.mask)
        assert mask.shape == (480, 640)
        x0, y0, x1, y1 = e.bbox
        assert mask[y0:y1, x0:x1].sum() == mask.sum()
    assert [(r.subject, r.predicate, r.object) for r in relations] == [(0, "next to", 1)]
    assert entities[0].attributes["colour"] == "blue" and entities[1].attributes["colour"] == "red"


def test_mask_bleeding_onto_the_background_does_not_move_the_centroid() -> None:
    frame = decoded(render_boxes(T, [BOTTLE, CUP]))
    entities, _, _ = build_nodes(graph_from_colour(frame, bleed_px=6), frame, NodeSettings())
    np.testing.assert_allclose(entities[0].centroid, BOTTLE[0], atol=0.03)


def test_far_objects_are_filtered_and_their_relations_dropped() -> None:
    far_cup = ((5.0, -0.5, 0.8), (0.3, 0.3, 0.3), RED)
    frame = decoded(render_boxes(camera_pose((0.0, 0.0, 1.2), 0.0, 0.25), [BOTTLE, far_cup], background_m=9.0))
    entities, relations, stats = build_nodes(graph_from_colour(frame), frame, NodeSettings(max_range_m=4.0))
    assert [e.label for e in entities] == ["bottle"]
    assert stats.too_far == 1
    assert relations == []


def test_entity_without_depth_is_dropped() -> None:
    frame = decoded(render_boxes(T, [BOTTLE, CUP]))
    depth = frame.depth_m.copy()
    ys, xs = np.nonzero(frame.rgb[..., 2] > 150)
    depth[ys.min() - 8 : ys.max() + 8, xs.min() - 8 : xs.max() + 8] = np.nan  # no reading around the bottle
    frame = Frame(frame.rgb, depth, frame.camera, frame.T_map_camera)
    entities, _, stats = build_nodes(graph_from_colour(frame), frame, NodeSettings())
    assert [e.label for e in entities] == ["cup"] and stats.no_depth == 1


def test_stuff_is_not_an_entity() -> None:
    frame = decoded(render_boxes(T, [BOTTLE]))
    wall = SGEntity(label="wall", class_id=0, score=0.9, mask=np.ones((120, 160), bool), isthing=False)
    entities, _, stats = build_nodes(SceneGraph(entities=[wall]), frame, NodeSettings())
    assert entities == [] and stats.stuff == 1


@pytest.mark.parametrize(
    ("rgb", "name"),
    [((30, 60, 200), "blue"), ((10, 20, 70), "blue"), ((200, 30, 30), "red"), ((40, 160, 40), "green"),
     ((230, 220, 40), "yellow"), ((120, 70, 30), "brown"), ((240, 240, 235), "white"), ((20, 20, 20), "black"),
     ((128, 128, 128), "grey"), ((150, 50, 200), "purple"), ((240, 130, 20), "orange")],
)  # fmt: skip
def test_colour_names_survive_shading(rgb: tuple[int, int, int], name: str) -> None:
    shade = np.linspace(0.75, 1.0, 50)[:, None]
    pixels = np.clip(np.asarray(rgb)[None, :] * shade, 0, 255).astype(np.uint8)
    assert colour_name(pixels) == name


def test_depth_coarse_is_min_pooled_float16() -> None:
    frame = decoded(render_boxes(T, [BOTTLE]))
    coarse = depth_coarse(frame.depth_m, 8)
    assert (coarse.width, coarse.height, coarse.factor) == (80, 60, 8)
    pooled = np.frombuffer(coarse.data, "<f2").reshape(60, 80)
    block = frame.depth_m[:8, :8]
    assert pooled[0, 0] == pytest.approx(np.nanmin(block), abs=0.01)


def test_centroid_from_a_simulator_frame_matches_ground_truth(tmp_path: object) -> None:
    """A blue bottle on the apartment's kitchen table, rendered with the sensor model (noisy depth,
    missing edges), through the real loader, onnxruntime, post-processing and node construction."""
    from pathlib import Path

    from services.perception.model import SceneGraphModel
    from services.robotsim.export import camera_for, look_at
    from services.robotsim.render import Renderer
    from services.robotsim.scene import ObjectState, SceneBuilder
    from shared.world import load_world
    from tests.perception.colour_model import write_colour_model

    world = load_world("apartment")
    top = next(f for f in world.furniture if f.id == "kitchen_table").supports()[0].centre
    scene = SceneBuilder(world).build(
        [ObjectState(id="b", label="bottle", colour="blue", base=[top[0] + 0.1, top[1], top[2]])]
    )
    truth = next(s for s in scene.segments.values() if s.object_id == "b")
    centre = (np.asarray(truth.aabb_min) + np.asarray(truth.aabb_max)) / 2
    camera = camera_for(480, 640)
    T = look_at([top[0] + 0.2, top[1] + 1.3, 1.4], [top[0], top[1], top[2]])
    render = Renderer(camera).render(scene, T, noise=True, rng=np.random.default_rng(0))
    model = SceneGraphModel.load(write_colour_model(Path(str(tmp_path)) / "colour.onnx"))
    frame = Frame(render.rgb, render.depth_m, camera, T)
    entities, _, _ = build_nodes(model.postprocess(model.infer(render.rgb)), frame, NodeSettings())
    bottles = [e for e in entities if e.label == "bottle"]
    assert len(bottles) == 1
    np.testing.assert_allclose(bottles[0].centroid, centre, atol=0.05)
    assert bottles[0].attributes["colour"] == "blue"


GREEN = (40, 160, 40)
FLOOR = ((3.0, 0.0, -0.05), (10.0, 10.0, 0.1), (120, 120, 120))
WALL = ((2.85, 0.0, 1.5), (0.1, 8.0, 3.0), (128, 128, 128))  # its front face at x = 2.8
COUNTER = ((2.5, 0.0, 0.45), (0.6, 1.6, 0.9), GREEN)  # against the wall, 1.6 m wide, 0.6 m deep


def green_counter(frame: Frame) -> SceneGraph:
    rgb = frame.rgb.astype(int)
    mask = (rgb[..., 1] - np.delete(rgb, 1, axis=2).max(axis=2)) > 60
    return SceneGraph(entities=[SGEntity(label="counter", class_id=0, score=0.9, mask=mask, isthing=True)])


@pytest.mark.parametrize("pitch", [0.0, 0.2, 0.35, 0.6])
def test_a_wide_counter_against_a_wall_is_centred_in_front_of_the_wall(pitch: float) -> None:
    """Pushed back by half its 1.6 m width the counter's node would sit 0.1 m or more beyond the wall."""
    frame = decoded(render_boxes(camera_pose((0.0, 0.0, 1.2), 0.0, pitch), [FLOOR, WALL, COUNTER]))
    (counter,), _, _ = build_nodes(green_counter(frame), frame, NodeSettings())
    centre, size, _ = COUNTER
    assert centre[0] - size[0] / 2 < counter.centroid[0] < centre[0] + 0.05  # behind its face, short of its back
    assert abs(counter.centroid[0] - centre[0]) < 0.15
    assert abs(counter.centroid[1] - centre[1]) < 0.02
    assert abs(counter.centroid[2] - centre[2]) < 0.1


def test_a_cup_is_lifted_the_same_with_a_wall_close_behind_it() -> None:
    """A small object is pushed back by half its width whatever the background past its outline."""
    wall = ((1.62, 0.0, 1.5), (0.1, 8.0, 3.0), (128, 128, 128))  # 0.12 m behind the cup's back
    open_room = decoded(render_boxes(T, [BOTTLE, CUP]))
    walled = decoded(render_boxes(T, [BOTTLE, CUP, wall]))
    (_, cup_open), _, _ = build_nodes(graph_from_colour(open_room), open_room, NodeSettings())
    (_, cup_walled), _, _ = build_nodes(graph_from_colour(walled), walled, NodeSettings())
    np.testing.assert_allclose(cup_walled.centroid, cup_open.centroid, atol=1e-6)
    np.testing.assert_allclose(cup_walled.centroid, CUP[0], atol=0.02)
