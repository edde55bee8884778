"""Association: coarse masks from RLE, predicted masks from 3D points, IoU, Hungarian under λ_IoU."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from services.mapstore.association import (
    AssociationParams,
    Grid,
    SparseMasks,
    TrackPoints,
    associate,
    iou_matrix,
    predicted_masks,
    rle_to_grid,
    rles_to_cells,
    rles_to_grid,
)
from services.mapstore.synthetic import Box, Renderer, look_at
from shared.geometry import invert, pose_from_list
from shared.masks import decode_mask, encode_mask

PARAMS = AssociationParams(iou_min=0.2, tiny_mask_cells=6, tiny_gate_m=0.15, max_distance_m=1.0)


@settings(max_examples=60, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(8, 40), st.integers(8, 40))), st.integers(1, 8))
def test_rle_to_grid_samples_cell_centres(mask: np.ndarray, factor: int) -> None:
    rle = encode_mask(mask)
    grid = Grid(rows=mask.shape[0] // factor, cols=mask.shape[1] // factor, factor=factor)
    expected = decode_mask(rle)[factor // 2 :: factor, factor // 2 :: factor][: grid.rows, : grid.cols]
    np.testing.assert_array_equal(rle_to_grid(rle, grid).reshape(grid.rows, grid.cols), expected)
    # the batched form agrees mask by mask, also next to an empty and a full mask
    others = [encode_mask(np.zeros_like(mask)), rle, encode_mask(np.ones_like(mask))]
    batch = rles_to_grid(others, grid)
    np.testing.assert_array_equal(batch[1].reshape(grid.rows, grid.cols), expected)
    assert not batch[0].any() and batch[2].all()
    # ... and as cell lists: the same cells, detection by detection, in ascending order
    cells = rles_to_cells(others, grid)
    owner, cell = np.nonzero(batch)
    np.testing.assert_array_equal(cells.owner, owner)
    np.testing.assert_array_equal(cells.cell, cell)
    np.testing.assert_array_equal(cells.area, batch.sum(axis=1))


def test_no_masks_give_no_cells() -> None:
    cells = rles_to_cells([], Grid(rows=4, cols=5, factor=8))
    assert cells.area.size == 0 and cells.dense(20).shape == (0, 20)


def test_predicted_mask_of_stored_points_overlaps_the_rendered_mask(rng: np.random.Generator) -> None:
    r = Renderer()
    box = Box("b", "box", (2.0, 0.0, 0.5), (0.3, 0.3, 0.3))
    det = r.render([box], look_at([0.0, 0.0, 1.0], [2.0, 0.0, 0.5]), rng)
    (e,) = det.entities
    grid = Grid.for_camera(det.camera, 8)
    pts = np.frombuffer(e.points, dtype="<f4").reshape(-1, 3).astype(np.float64)
    # the camera has moved since the points were stored: the prediction is the paper's ΔT·M warp, done in 3D
    T_new = look_at([0.3, 0.8, 1.2], [2.0, 0.6, 0.5])
    det2 = r.render([box], T_new, rng)
    pred = predicted_masks(
        det2.camera, invert(pose_from_list(det2.T_map_camera)), TrackPoints(pts, np.zeros(len(pts), int), 1), grid, 0.02
    )
    seen = rle_to_grid(det2.entities[0].mask, grid)[None]
    stale = rle_to_grid(e.mask, grid)[None]
    assert iou_matrix(pred, seen)[0, 0] > 0.45  # well above λ_IoU = 0.2
    assert iou_matrix(pred, seen)[0, 0] > iou_matrix(stale, seen)[0, 0]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.005, 0.02, 0.05, 0.2]))
def test_predicted_masks_are_the_union_of_the_points_squares(seed: int, radius: float) -> None:
    """Each point covers the square of half-width ceil(fx·r / z / factor − 0.5), at most
    MAX_SPLAT_HALF_CELLS, clipped to the grid: checked cell by cell against a loop over the points, with
    points near and beyond the image edges and behind the camera."""
    from services.mapstore.association import MAX_SPLAT_HALF_CELLS
    from services.mapstore.synthetic import default_camera

    rng = np.random.default_rng(seed)
    cam = default_camera()
    grid = Grid.for_camera(cam, 8)
    tracks = 3
    z = rng.uniform(-0.2, 4.0, 60)
    u = rng.uniform(-40, cam.width + 40, 60)
    v = rng.uniform(-40, cam.height + 40, 60)
    pts = np.stack([(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z], axis=1)  # camera = map frame
    owner = rng.integers(0, tracks, 60)
    got = predicted_masks(cam, np.eye(4), TrackPoints(pts, owner, tracks), grid, radius)
    want = np.zeros((tracks, grid.rows, grid.cols), bool)
    for p, t in zip(pts, owner, strict=True):
        if p[2] <= 1e-6:
            continue
        c, r = int(np.floor((cam.fx * p[0] / p[2] + cam.cx) / 8)), int(np.floor((cam.fy * p[1] / p[2] + cam.cy) / 8))
        h = int(np.clip(np.ceil(cam.fx * radius / p[2] / 8 - 0.5), 0, MAX_SPLAT_HALF_CELLS))
        want[t, max(r - h, 0) : max(r + h + 1, 0), max(c - h, 0) : max(c + h + 1, 0)] = True
    np.testing.assert_array_equal(got, want.reshape(tracks, -1))


def test_iou_matrix_values() -> None:
    a = np.zeros((2, 10), bool)
    a[0, :4] = True  # 4 cells
    a[1, 6:] = True
    b = np.zeros((1, 10), bool)
    b[0, 2:6] = True
    np.testing.assert_allclose(iou_matrix(a, b), [[2 / 6], [0.0]])


@settings(max_examples=40, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(0, 6), st.integers(1, 30))), st.data())
def test_iou_matrix_of_cell_lists_is_intersection_over_union(det: np.ndarray, data: st.DataObject) -> None:
    pred = data.draw(arrays(np.bool_, st.tuples(st.integers(0, 6), st.just(det.shape[1]))))
    inter = (pred[:, None, :] & det[None, :, :]).sum(axis=2)
    union = (pred[:, None, :] | det[None, :, :]).sum(axis=2)
    np.testing.assert_allclose(
        iou_matrix(pred, SparseMasks.from_dense(det)), np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    )


def _pairs(iou: list[list[float]], same: list[list[bool]], dist: list[list[float]], areas: tuple[int, int] = (50, 50)):
    iou_a = np.asarray(iou)
    t, m = iou_a.shape
    return associate(
        iou_a,
        np.asarray(same),
        np.asarray(dist),
        np.full(t, areas[0]),
        np.full(m, areas[1]),
        PARAMS,
    )


def test_hungarian_picks_the_best_joint_assignment() -> None:
    # greedy would give track 0 detection 0 (0.6) and leave track 1 with nothing above λ
    pairs = _pairs([[0.6, 0.5], [0.55, 0.1]], [[True, True], [True, True]], [[0.3, 0.3], [0.3, 0.3]])
    assert sorted(pairs) == [(0, 1), (1, 0)]


def test_labels_lambda_and_distance_gate_refuse_pairs() -> None:
    assert _pairs([[0.9]], [[False]], [[0.0]]) == []
    assert _pairs([[0.15]], [[True]], [[0.5]]) == []  # under λ_IoU, not near
    assert _pairs([[0.9]], [[True]], [[1.5]]) == []  # beyond max_distance_m


def test_tiny_masks_use_the_3d_gate() -> None:
    assert _pairs([[0.0]], [[True]], [[0.05]], areas=(3, 3)) == [(0, 0)]
    assert _pairs([[0.0]], [[True]], [[0.2]], areas=(3, 3)) == []
    # two tiny detections: the nearer one wins
    assert _pairs([[0.0, 0.0]], [[True, True]], [[0.12, 0.02]], areas=(3, 3)) == [(0, 1)]
