"""Step 2, projection: the frame's camera geometry and its entities' camera depth and apparent size."""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np

from services.mapstore.projection import FrameView, observe
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, CUP, EYE, TABLE


def test_the_view_inverts_the_pose_and_measures_depth_along_the_optical_axis(
    shoot: Callable[..., Detections],
) -> None:
    view = FrameView.of(shoot([BOTTLE]))
    np.testing.assert_allclose(view.T_cam_map @ view.T_map_cam, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(view.camera_position, EYE)
    ahead = view.camera_position + 2.5 * view.T_map_cam[:3, 2]
    np.testing.assert_allclose(view.depth_of(ahead[None]), [2.5])
    assert view.depth.shape == (view.grid.rows, view.grid.cols)


def test_near_keeps_points_in_front_and_around_the_image_within_range(shoot: Callable[..., Detections]) -> None:
    view = FrameView.of(shoot([BOTTLE]))
    forward = view.T_map_cam[:3, 2]
    right = view.T_map_cam[:3, 0]
    c = view.camera_position
    points = np.asarray([c + 2 * forward, c - 2 * forward, c + 6 * forward, c + 2 * forward + 1.5 * right])
    assert view.near(points, max_range_m=4.0).tolist() == [
        True,
        False,
        False,
        True,
    ]  # outside the image, within 1.5 of it
    assert not view.near((c + 2 * forward + 9 * right)[None], max_range_m=4.0)[0]


def test_observe_drops_entities_out_of_range_and_sizes_the_rest(shoot: Callable[..., Detections]) -> None:
    det = shoot([TABLE, BOTTLE, CUP])
    view = FrameView.of(det)
    far = msgspec.structs.replace(det.entities[2], centroid=list(view.camera_position + 5.0 * view.T_map_cam[:3, 2]))
    obs = observe(view, [det.entities[0], det.entities[1], far], min_range_m=0.2, max_range_m=4.0)
    assert [e.label for e in obs.entities] == ["table", "bottle"]
    np.testing.assert_allclose(obs.depth_m, view.depth_of(obs.centroids))
    fx, width = det.camera.fx, det.camera.width
    want = [fx * max(e.extent) / (width * d) for e, d in zip(obs.entities, obs.depth_m, strict=True)]
    np.testing.assert_allclose(obs.apparent, want)
    assert len(observe(view, [], 0.2, 4.0)) == 0
