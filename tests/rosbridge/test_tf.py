"""The transform buffer: composition along the tree, inverse edges, static vs dynamic, unknown frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.rosbridge.tf import TransformBuffer, TransformError, transform_from_ros


def pose(xyz: tuple[float, float, float], xyzw: tuple[float, float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(xyzw).as_matrix()  # scipy's quaternion order is (x, y, z, w) too
    T[:3, 3] = xyz
    return T


A = ((1.0, 2.0, 0.0), (0.0, 0.0, math.sin(0.3), math.cos(0.3)))
B = ((0.5, -0.2, 0.1), (0.1, 0.2, 0.3, math.sqrt(1 - 0.14)))
C = ((0.0, 0.0, 1.2), (-0.5, 0.5, -0.5, 0.5))


def test_transform_from_ros_matches_scipy_and_refuses_bad_values() -> None:
    for xyz, q in (A, B, C):
        assert np.allclose(transform_from_ros(xyz, q), pose(xyz, q), atol=1e-12)
    with pytest.raises(ValueError, match="non-finite"):
        transform_from_ros((math.nan, 0, 0), (0, 0, 0, 1))
    with pytest.raises(ValueError, match="norm"):
        transform_from_ros((0, 0, 0), (0, 0, 0, 0))


def buffer() -> TransformBuffer:
    tf = TransformBuffer()
    tf.set_transform("map", "odom", transform_from_ros(*A), 100, static=False)
    tf.set_transform("odom", "base_link", transform_from_ros(*B), 100, static=False)
    tf.set_transform("/base_link", "camera", transform_from_ros(*C), 0, static=True)  # a leading slash is accepted
    tf.set_transform("base_link", "arm", transform_from_ros((0.2, 0, 0.3), (0, 0, 0, 1)), 0, static=True)
    return tf


def test_composition_along_the_chain() -> None:
    found = buffer().lookup("map", "camera")
    assert np.allclose(found.T, pose(*A) @ pose(*B) @ pose(*C), atol=1e-12)
    assert sorted(found.dynamic_stamps_ns) == [100, 100]


def test_inverse_and_sibling_lookups() -> None:
    tf = buffer()
    assert np.allclose(tf.lookup("camera", "map").T, np.linalg.inv(pose(*A) @ pose(*B) @ pose(*C)), atol=1e-12)
    expected = np.linalg.inv(pose(*C)) @ transform_from_ros((0.2, 0, 0.3), (0, 0, 0, 1))
    found = tf.lookup("camera", "arm")  # across the common parent base_link, static edges only
    assert np.allclose(found.T, expected, atol=1e-12) and found.dynamic_stamps_ns == ()
    assert np.allclose(tf.lookup("odom", "odom").T, np.eye(4))


def test_latest_dynamic_edge_wins_and_static_edges_stay() -> None:
    tf = buffer()
    moved = transform_from_ros((3.0, 0, 0), (0, 0, 0, 1))
    assert tf.set_transform("map", "odom", moved, 200, static=False)
    assert not tf.set_transform("map", "odom", transform_from_ros(*A), 150, static=False)  # out of order: ignored
    assert np.allclose(tf.lookup("map", "odom").T, moved)
    assert not tf.set_transform("base_link", "camera", np.eye(4), 300, static=False)  # a static edge is not overridden
    assert np.allclose(tf.lookup("base_link", "camera").T, pose(*C), atol=1e-12)
    assert tf.set_transform("base_link", "camera", np.eye(4), 0, static=True)  # but a new static one replaces it
    assert np.allclose(tf.lookup("base_link", "camera").T, np.eye(4))


def test_unknown_and_disconnected_frames_raise() -> None:
    tf = buffer()
    with pytest.raises(TransformError, match="unknown frame 'nowhere'"):
        tf.lookup("map", "nowhere")
    tf.set_transform("world", "other", np.eye(4), 0, static=True)
    with pytest.raises(TransformError, match="not connected"):
        tf.lookup("map", "other")
    with pytest.raises(TransformError, match="none yet"):
        TransformBuffer().lookup("map", "base_link")
    with pytest.raises(ValueError):
        tf.set_transform("a", "a", np.eye(4), 0, static=True)
