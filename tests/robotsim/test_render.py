"""Renderer: analytic depth and areas before noise, the sensor model, colours as named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robotsim.export import look_at
from services.robotsim.render import CAVITY_FLOOR, Renderer, SensorModel
from services.robotsim.scene import FLOOR_ID, WALL_ID, Distractor, ObjectState, SceneBuilder, objects_from_world
from services.robotsim.shapes import COLOUR_RGB, Kind, Part, object_extent
from shared.world import World, load_world
from tests.robotsim.conftest import CAMERA, room_world

EYE = np.array([0.0, 0.0, 1.0])
FORWARD = look_at(EYE, EYE + np.array([1.0, 0.0, 0.0]))  # optical axis along map +x, horizontal


def empty_world() -> World:
    return room_world(
        furniture=[],
        objects=[],
        rooms=[{"id": "hall", "name": "hall", "polygon": [[-2, -10], [10, -10], [10, 10], [-2, 10]]}],
    )


def shape(
    kind: Kind,
    centre: tuple[float, float, float],
    half: tuple[float, float, float],
    rgb: tuple[float, float, float] = (0.9, 0.9, 0.9),
) -> Distractor:
    """A primitive centred at ``centre`` (map frame)."""
    return Distractor((Part(kind, (0.0, 0.0, 0.0), half),), rgb, centre)


def test_box_face_depth_and_area_are_analytic() -> None:
    # front face at x = 2.0, 0.6 m wide, 0.4 m high, facing the camera
    scene = SceneBuilder(empty_world()).build([], [shape(Kind.BOX, (2.25, 0.0, 1.0), (0.25, 0.3, 0.2))])
    r = Renderer(CAMERA).render(scene, FORWARD)
    box = r.instance >= 3  # ids 1 and 2 are floor and walls
    assert np.abs(r.depth_m[box] - 2.0).max() < 1e-3
    expected = (CAMERA.fx * 0.6 / 2.0) * (CAMERA.fy * 0.4 / 2.0)
    assert box.sum() == pytest.approx(expected, rel=0.03)


def test_sphere_depth_and_silhouette_are_analytic() -> None:
    c, radius = np.array([3.0, 0.0, 1.0]), 0.3
    scene = SceneBuilder(empty_world()).build([], [shape(Kind.SPHERE, tuple(c), (radius,) * 3)])
    r = Renderer(CAMERA).render(scene, FORWARD)
    ball = r.instance >= 3
    vs, us = np.nonzero(ball)
    # each ray through a pixel centre: map-frame direction with camera z = 1
    d = np.stack([np.ones_like(us, dtype=float), -(us - CAMERA.cx) / CAMERA.fx, -(vs - CAMERA.cy) / CAMERA.fy], 1)
    oc = EYE - c
    b = 2 * d @ oc
    a = (d * d).sum(1)
    t = (-b - np.sqrt(b * b - 4 * a * (oc @ oc - radius**2))) / (2 * a)
    assert np.abs(r.depth_m[vs, us] - t).max() < 1e-3
    rho = CAMERA.fx * radius / math.sqrt(3.0**2 - radius**2)
    assert ball.sum() == pytest.approx(math.pi * rho**2, rel=0.03)


def test_floor_depth_below_the_horizon() -> None:
    scene = SceneBuilder(empty_world()).build([])
    r = Renderer(CAMERA).render(scene, FORWARD)
    v = 200  # a row below the principal point looks down at the floor
    expected = 1.0 * CAMERA.fy / (v - CAMERA.cy)
    assert r.instance[v, 160] == FLOOR_ID
    assert r.depth_m[v, 160] == pytest.approx(expected, abs=1e-3)
    assert r.instance[100, 160] == WALL_ID  # the far wall, 10 m ahead


def test_depth_noise_grows_with_distance() -> None:
    near = SceneBuilder(empty_world()).build([], [shape(Kind.BOX, (1.05, 0.0, 1.0), (0.05, 1.0, 1.0))])
    far = SceneBuilder(empty_world()).build([], [shape(Kind.BOX, (4.05, 0.0, 1.0), (0.05, 4.0, 1.0))])
    renderer = Renderer(CAMERA, SensorModel(edge_dropout=0.0, speckle_dropout=0.0))
    errors = []
    for scene in (near, far):
        r = renderer.render(scene, FORWARD, noise=True, rng=np.random.default_rng(3))
        centre = np.s_[100:140, 140:180]
        errors.append(np.nanstd(r.depth_m[centre] - r.depth_true_m[centre]))
    assert errors[1] > 5 * errors[0]
    assert errors[0] < 0.004


def test_dark_surfaces_and_edges_lose_depth() -> None:
    dark = shape(Kind.BOX, (2.5, -0.5, 1.0), (0.2, 0.3, 0.3), COLOUR_RGB["black"])
    pale = shape(Kind.BOX, (2.5, 0.5, 1.0), (0.2, 0.3, 0.3), COLOUR_RGB["white"])
    scene = SceneBuilder(empty_world()).build([], [dark, pale])
    r = Renderer(CAMERA).render(scene, FORWARD, noise=True, rng=np.random.default_rng(0))
    dark_px = r.instance == r.instance[120, 200]  # map -y is image right
    pale_px = r.instance == r.instance[120, 120]
    assert np.isnan(r.depth_m[dark_px]).mean() > 0.3
    assert np.isnan(r.depth_m[pale_px]).mean() < 0.15


def test_noise_is_deterministic_for_a_seed() -> None:
    w = load_world("apartment")
    scene = SceneBuilder(w).build(objects_from_world(w))
    T = look_at([2.3, 3.0, 1.4], [2.3, 1.5, 0.75])
    renderer = Renderer(CAMERA)
    a = renderer.render(scene, T, noise=True, rng=np.random.default_rng(7))
    b = renderer.render(scene, T, noise=True, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(np.nan_to_num(a.depth_m), np.nan_to_num(b.depth_m))


def test_blue_bottle_is_visibly_blue() -> None:
    w = load_world("apartment")
    scene = SceneBuilder(w).build(objects_from_world(w))
    r = Renderer(CAMERA).render(scene, look_at([2.3, 3.0, 1.4], [2.3, 1.5, 0.75]))
    seg = scene.segment_of_object("blue_bottle")
    assert seg is not None
    pixels = r.rgb[r.instance == seg].astype(float)
    assert len(pixels) > 50
    red, green, blue = np.median(pixels, axis=0)
    assert blue > 1.5 * max(red, green)
    assert set(np.unique(r.instance)) - {0} <= set(scene.segments)


def test_motion_blur_smears_horizontally() -> None:
    w = load_world("apartment")
    scene = SceneBuilder(w).build(objects_from_world(w))
    T = look_at([2.3, 3.0, 1.4], [2.3, 1.5, 0.75])
    sharp = Renderer(CAMERA, SensorModel(rgb_sigma=0.0)).render(scene, T, noise=True, rng=np.random.default_rng(1))
    blurred = Renderer(CAMERA, SensorModel(rgb_sigma=0.0, motion_blur_px=9.0)).render(
        scene, T, noise=True, rng=np.random.default_rng(1)
    )

    def energy(img: np.ndarray) -> float:
        return float(np.abs(np.diff(img.astype(float), axis=1)).mean())

    assert energy(blurred.rgb) < 0.8 * energy(sharp.rgb)
    np.testing.assert_array_equal(blurred.instance, sharp.instance)


def test_looking_into_a_cup_sees_its_inner_floor() -> None:
    scene = SceneBuilder(empty_world()).build([ObjectState("cup", "cup", "red", (2.0, 0.0, 0.5))])
    r = Renderer(CAMERA).render(scene, look_at([2.0, 0.0, 1.5], [2.0, 0.0, 0.0]))
    height = object_extent("cup")[2]
    floor_z = 0.5 + CAVITY_FLOOR * height
    cy, cx = int(CAMERA.cy), int(CAMERA.cx)
    assert r.depth_m[cy, cx] == pytest.approx(1.5 - floor_z, abs=1e-3)
    cup = r.instance == r.instance[cy, cx]
    assert r.depth_m[cup].min() == pytest.approx(1.5 - (0.5 + height), abs=2e-3)  # the rim


def test_edge_tail_gives_heavy_tailed_depth_on_edges_and_leaves_the_rest_as_it_was() -> None:
    scene = SceneBuilder(empty_world()).build([], [shape(Kind.BOX, (2.05, 0.0, 1.0), (0.05, 0.4, 0.3))])
    plain = SensorModel(edge_dropout=0.0, speckle_dropout=0.0, dark_dropout=0.0)
    tailed = SensorModel(edge_dropout=0.0, speckle_dropout=0.0, dark_dropout=0.0, edge_tail=1.0, edge_tail_scale_m=0.1)
    renderer = Renderer(CAMERA)
    a = renderer.render(scene, FORWARD, noise=True, rng=np.random.default_rng(5), sensor=plain)
    b = renderer.render(scene, FORWARD, noise=True, rng=np.random.default_rng(5), sensor=tailed)
    seg = a.instance
    edge = np.zeros(seg.shape, dtype=bool)
    edge[:, 1:] |= seg[:, 1:] != seg[:, :-1]
    edge[:, :-1] |= seg[:, 1:] != seg[:, :-1]
    edge[1:, :] |= seg[1:, :] != seg[:-1, :]
    edge[:-1, :] |= seg[1:, :] != seg[:-1, :]
    box = seg == seg[120, 160]
    inside = box & ~edge
    np.testing.assert_array_equal(a.depth_m[inside], b.depth_m[inside])  # off the edges: the same readings
    on = box & edge & np.isfinite(a.depth_m) & np.isfinite(b.depth_m)  # the box's rim, 2 m away
    err_a, err_b = (np.abs(r.depth_m[on] - r.depth_true_m[on]) for r in (a, b))
    assert np.percentile(err_a, 99) < 0.03  # Gaussian: a few sigma at 2 m
    assert np.percentile(err_b, 90) > 0.1 and err_b.max() > 1.0  # Cauchy: a tenth beyond its scale, some far
