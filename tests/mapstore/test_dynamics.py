"""Missing-object reasoning: in view, occluded by nearer depth, or visible and therefore expected."""

from __future__ import annotations

import numpy as np
import pytest

from services.mapstore.association import Grid, TrackPoints
from services.mapstore.dynamics import (
    VisibilityParams,
    apparent_fraction,
    coarse_depth,
    expected_visibility,
    miss_weight,
    probability,
    update_logodds,
)
from services.mapstore.synthetic import Box, Renderer, look_at
from shared.geometry import invert, pose_from_list
from shared.messages import CameraInfo, Room

PARAMS = VisibilityParams(
    min_range_m=0.2, max_range_m=6.0, image_margin_px=8.0, occlusion_margin_m=0.05, min_unoccluded_fraction=0.5
)
TARGET = Box("b", "bottle", (2.0, 0.0, 0.6), (0.08, 0.08, 0.2))


def _visibility(
    boxes: list[Box],
    eye: list[float],
    rng: np.random.Generator,
    track_at: tuple[float, float, float],
    params: VisibilityParams = PARAMS,
):
    """Visibility of a track at ``track_at`` (a 3x3x3 lattice of TARGET's size there) in a frame of ``boxes``."""
    r = Renderer()
    T = look_at(eye, [2.0, 0.0, 0.6])
    det = r.render(boxes, T, rng)
    lattice = np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, 3)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    pts = (np.asarray(track_at) + lattice * np.asarray(TARGET.size))[None]
    grid = Grid(det.depth_coarse.height, det.depth_coarse.width, det.depth_coarse.factor)
    return expected_visibility(
        det.camera,
        invert(pose_from_list(det.T_map_camera)),
        np.asarray([track_at]),
        TrackPoints.padded(pts, np.ones(pts.shape[:2], bool)),
        np.array([0.2]),
        coarse_depth(det.depth_coarse),
        grid,
        params,
    )


def test_an_empty_spot_in_view_is_visible(rng: np.random.Generator) -> None:
    v = _visibility([], [0.0, 0.0, 1.0], rng, TARGET.centre)
    assert v.in_view[0] and v.visible[0] and not v.occluded[0]
    assert v.empty[0]  # the camera sees the background through where the track's points are


def test_an_object_present_is_visible(rng: np.random.Generator) -> None:
    v = _visibility([TARGET], [0.0, 0.0, 1.0], rng, TARGET.centre)
    assert not v.empty[0]
    assert v.visible[0]


def test_a_person_in_front_occludes(rng: np.random.Generator) -> None:
    person = Box("p", None, (1.0, 0.0, 0.9), (0.4, 0.5, 1.8))
    v = _visibility([person], [0.0, 0.0, 1.0], rng, TARGET.centre)
    assert v.in_view[0] and v.occluded[0] and not v.visible[0] and not v.empty[0]


def test_behind_the_camera_or_beyond_range_is_not_in_view(rng: np.random.Generator) -> None:
    v = _visibility([], [1.0, 0.0, 1.0], rng, (0.0, 0.0, 0.6))  # a spot behind the camera
    assert not v.in_view[0] and not v.visible[0]
    v = _visibility([], [-6.0, 0.0, 1.0], rng, TARGET.centre)  # 8 m away
    assert not v.in_view[0]


def test_no_depth_reading_says_nothing() -> None:
    from services.mapstore.synthetic import default_camera

    cam = default_camera()
    T_cam_map = invert(look_at([0.0, 0.0, 1.0], [2.0, 0.0, 1.0]))
    grid = Grid(cam.height // 8, cam.width // 8, 8)
    v = expected_visibility(
        cam,
        T_cam_map,
        np.array([[2.0, 0.0, 1.0]]),
        TrackPoints(np.array([[2.0, 0.0, 1.0]]), np.array([0]), 1),
        np.array([0.1]),
        np.zeros((grid.rows, grid.cols), np.float32),
        grid,
        PARAMS,
    )
    assert v.in_view[0] and not v.visible[0]


def test_a_track_out_of_view_is_not_visible_whatever_its_points(rng: np.random.Generator) -> None:
    """Visibility is decided for tracks whose centroid is in view; a track out of view (here its centroid
    beyond the image edge) is neither visible nor occluded, even with surface points in the image, and it
    does not change the answer for the tracks beside it."""
    from services.mapstore.synthetic import default_camera

    cam = default_camera()
    T_cam_map = invert(look_at([0.0, 0.0, 1.0], [2.0, 0.0, 1.0]))
    grid = Grid(cam.height // 8, cam.width // 8, 8)
    depth = np.full((grid.rows, grid.cols), 5.0, np.float32)  # an empty room: nothing hides either spot
    inside, outside = [2.0, 0.0, 1.0], [2.0, 3.0, 1.0]  # ahead; far to the side, out of the image
    points = TrackPoints(np.array([inside, inside, outside]), np.array([0, 1, 1]), 2)
    v = expected_visibility(
        cam, T_cam_map, np.array([inside, outside]), points, np.array([0.1, 0.1]), depth, grid, PARAMS
    )
    assert v.in_view.tolist() == [True, False] and v.visible.tolist() == [True, False]
    assert not v.occluded.any()


def test_logodds_hits_misses_and_cap() -> None:
    lo = update_logodds(
        np.array([0.0, 0.0, 2.4, 0.0]),
        np.array([True, False, True, True]),
        np.array([False, True, False, True]),
        0.85,
        0.6,
        2.5,
    )
    np.testing.assert_allclose(lo, [0.85, -0.6, 2.5, 0.85])  # a hit outweighs a simultaneous miss
    assert float(probability(0.0)) == 0.5


@pytest.mark.parametrize("furniture_is_static", [True, False])
def test_a_second_piece_of_furniture_is_not_the_first_one_moved(
    rooms: list[Room], rng: np.random.Generator, furniture_is_static: bool
) -> None:
    """Furniture is static: seeing another shelf where the first should be visible but is not makes two
    shelves, not one shelf moved (which is what a movable label would get)."""
    from services.mapstore.core import MapCore
    from services.mapstore.settings import CoreSettings

    settings = CoreSettings() if furniture_is_static else CoreSettings(static_labels=[])
    core = MapCore(rooms, settings, rng)
    renderer = Renderer()
    shelf_a = Box("a", "shelf", (2.0, 1.0, 0.6), (0.8, 0.35, 1.2), "white")
    shelf_b = Box("b", "shelf", (2.0, 3.0, 0.6), (0.8, 0.35, 1.2), "white")
    events = []
    for i in range(4):
        T = look_at((0.3, 1.0, 1.4), shelf_a.centre)
        events += core.apply_detections(renderer.render([shelf_a], T, rng, seq=i, stamp_ns=i * 10**8))
    for i in range(4, 10):
        T = look_at((0.3, 2.0, 1.4), (2.0, 2.0, 0.6))
        events += core.apply_detections(renderer.render([shelf_b], T, rng, seq=i, stamp_ns=i * 10**8))
    moved = "object_moved" in {e.kind for e in events}
    assert moved is not furniture_is_static
    shelves = [o for o in core.snapshot().objects if o.label == "shelf"]
    assert any(abs(o.position[1] - 3.0) < 0.1 for o in shelves)


def test_an_object_too_small_in_the_image_is_not_expected_to_be_seen(rng: np.random.Generator) -> None:
    """A 0.2 m object 2 m away spans ~26 px of 320: expected seen at a 5 % threshold, not at 10 %."""
    import dataclasses

    near = dataclasses.replace(PARAMS, min_apparent_fraction=0.05)
    assert _visibility([], [0.0, 0.0, 1.0], rng, TARGET.centre, near).in_view[0]
    strict = dataclasses.replace(PARAMS, min_apparent_fraction=0.10)
    v = _visibility([], [0.0, 0.0, 1.0], rng, TARGET.centre, strict)
    assert not v.in_view[0] and not v.visible[0]


def test_a_miss_weighs_less_the_smaller_the_object_looks() -> None:
    cam = CameraInfo(width=640, height=480, fx=640.0, fy=640.0, cx=319.5, cy=239.5)
    # a 0.2 m bottle at 1, 2, 3 m and behind the camera; full weight from 8 %, none under 5 % of the width
    a = apparent_fraction(cam, np.array([1.0, 2.0, 3.0, -1.0]), np.full(4, 0.2))
    np.testing.assert_allclose(a, [0.2, 0.1, 0.2 / 3, 0.0])
    w = miss_weight(a, 0.05, 0.08)
    np.testing.assert_allclose(w, [1.0, 1.0, (0.2 / 3 - 0.05) / 0.03, 0.0])
    np.testing.assert_array_equal(miss_weight(a, 0.05, 0.05), np.ones(4))  # disabled
