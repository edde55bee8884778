"""Geometry: property tests for transforms, projection, masks and polygons."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shared.geometry import (
    backproject,
    check_transform,
    check_transform_list,
    compose,
    decode_depth,
    encode_depth_16uc1,
    invert,
    make_transform,
    min_pool_depth,
    points_in_polygon,
    polygon_area,
    pose_to_list,
    project,
    transform_points,
)
from shared.masks import decode_mask, encode_mask, mask_area
from shared.messages import CameraInfo

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
angles = st.floats(-np.pi, np.pi, allow_nan=False)


@st.composite
def rigid(draw: st.DrawFn) -> np.ndarray:
    axis = np.array([draw(finite), draw(finite), draw(finite)]) + 1e-3
    axis /= np.linalg.norm(axis)
    angle = draw(angles)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    return make_transform(R, [draw(finite), draw(finite), draw(finite)])


@given(rigid())
def test_transform_times_inverse_is_identity(T: np.ndarray) -> None:
    check_transform(T)
    np.testing.assert_allclose(compose(T, invert(T)), np.eye(4), atol=1e-9)
    np.testing.assert_allclose(compose(invert(T), T), np.eye(4), atol=1e-9)


@given(rigid(), arrays(np.float64, (5, 3), elements=finite))
def test_transform_points_matches_homogeneous_product(T: np.ndarray, p: np.ndarray) -> None:
    homo = np.c_[p, np.ones(5)] @ T.T
    np.testing.assert_allclose(transform_points(T, p), homo[:, :3], atol=1e-9)


CAM = CameraInfo(width=640, height=480, fx=525.0, fy=520.0, cx=319.5, cy=241.0)


@given(
    st.floats(0, 639, allow_nan=False),
    st.floats(0, 479, allow_nan=False),
    st.floats(0.1, 20, allow_nan=False),
)
def test_project_inverts_backproject(u: float, v: float, z: float) -> None:
    p = backproject(CAM, np.array([u]), np.array([v]), np.array([z]))
    uv, depth = project(CAM, p)
    np.testing.assert_allclose(uv[0], [u, v], atol=1e-7)
    np.testing.assert_allclose(depth, [z], atol=1e-12)


def test_points_behind_the_camera_do_not_project() -> None:
    uv, _ = project(CAM, np.array([[0.0, 0.0, -1.0]]))
    assert np.isnan(uv).all()


@pytest.mark.parametrize(
    ("T", "message"),
    [
        (np.eye(3), "shape"),
        (np.diag([1.0, 1.0, 2.0, 1.0]), "non-rigid"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "non-rigid"),
        (np.full((4, 4), np.nan), "non-finite"),
        (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
    ],
)
def test_bad_transforms_are_rejected(T: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check_transform(T)


@given(arrays(np.bool_, st.tuples(st.integers(1, 20), st.integers(1, 20))))
def test_rle_round_trip(mask: np.ndarray) -> None:
    rle = encode_mask(mask)
    assert sum(rle.counts) == mask.size
    assert mask_area(rle) == int(mask.sum())
    np.testing.assert_array_equal(decode_mask(rle), mask)


@settings(max_examples=50)
@given(arrays(np.float64, (6, 8), elements=st.floats(0.0, 60.0, allow_nan=False)))
def test_16uc1_depth_round_trip_within_a_millimetre(depth: np.ndarray) -> None:
    depth[depth < 0.001] = np.nan
    back = decode_depth("16UC1", encode_depth_16uc1(depth), 8, 6, 0.001)
    valid = np.isfinite(depth) & (np.rint(depth * 1000) > 0)
    np.testing.assert_allclose(back[valid], depth[valid], atol=0.0005 + 1e-6)
    assert np.isnan(back[~valid]).all()


def test_32fc1_zero_and_nan_mean_no_reading() -> None:
    raw = np.array([[0.0, np.nan, 1.5, np.inf]], dtype="<f4")
    out = decode_depth("32FC1", raw.tobytes(), 4, 1, 0.001)
    assert np.isnan(out[0, [0, 1, 3]]).all()
    assert out[0, 2] == pytest.approx(1.5)


def test_unknown_depth_encoding_is_named() -> None:
    with pytest.raises(ValueError, match="mono8"):
        decode_depth("mono8", b"\x00", 1, 1, 0.001)


def test_min_pool_keeps_nearest_reading_and_marks_empty_blocks() -> None:
    depth = np.full((4, 4), np.nan, dtype=np.float32)
    depth[0, 1] = 2.0
    depth[1, 0] = 1.0
    pooled = min_pool_depth(depth, 2)
    assert pooled.shape == (2, 2)
    assert pooled[0, 0] == pytest.approx(1.0)
    assert (pooled[1:, :] == 0).all() and pooled[0, 1] == 0


def test_points_in_polygon_on_an_l_shape() -> None:
    poly = [[0, 0], [4, 0], [4, 1], [1, 1], [1, 3], [0, 3]]
    pts = np.array([[0.5, 0.5], [3, 0.5], [0.5, 2.5], [3, 2.5], [-1, 0.5]])
    assert points_in_polygon(pts, poly).tolist() == [True, True, True, False, False]
    assert polygon_area(poly) == pytest.approx(6.0)


@given(rigid())
def test_wire_pose_check_accepts_rigid_transforms(T: np.ndarray) -> None:
    check_transform_list(pose_to_list(T), "pose")


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ([1.0] * 15, "not 16"),
        ([2.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "non-rigid"),
        ([-1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "non-rigid"),  # a reflection
        ([1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1], "last row"),
        ([1.0, 0, 0, float("inf"), 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "non-finite"),
    ],
)
def test_wire_pose_check_rejects(values: list[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check_transform_list(values, "pose")
