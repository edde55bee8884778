"""Box tests of one object: the footprint sweep, same-label overlap, a piece resting on another, a misread."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.mapstore.overlap import Boxes, a_part, coincide, overlapping_footprints


def boxes(*rows: tuple[tuple[float, float, float], tuple[float, float, float], int], first_slot: int = 0) -> Boxes:
    """Boxes from (centre, extent, label code) rows; slots numbered from ``first_slot``."""
    return Boxes(
        centre=np.asarray([r[0] for r in rows], dtype=np.float64),
        extent=np.asarray([r[1] for r in rows], dtype=np.float64),
        code=np.asarray([r[2] for r in rows], dtype=np.int64),
        slot=np.arange(first_slot, first_slot + len(rows), dtype=np.int64),
    )


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 40), st.integers(0, 2**32 - 1))
def test_the_footprint_sweep_finds_the_pairs_of_the_dense_test(n: int, seed: int) -> None:
    """The x sweep of the duplicate test gives the pairs of an n x n overlap test, in its order; boxes on a
    coarse lattice give ties, touching edges and empty extents."""
    rng = np.random.default_rng(seed)
    lo = rng.integers(0, 6, (n, 3)) * 0.25
    hi = lo + rng.integers(0, 4, (n, 3)) * 0.25
    wx = np.minimum(hi[:, None, 0], hi[None, :, 0]) - np.maximum(lo[:, None, 0], lo[None, :, 0])
    wy = np.minimum(hi[:, None, 1], hi[None, :, 1]) - np.maximum(lo[:, None, 1], lo[None, :, 1])
    overlap = (wx > 0) & (wy > 0)
    np.fill_diagonal(overlap, False)
    i, j = overlapping_footprints(lo, hi)
    want_i, want_j = np.nonzero(overlap)
    np.testing.assert_array_equal(i, want_i)
    np.testing.assert_array_equal(j, want_j)


def test_same_label_boxes_sharing_enough_of_the_smaller_one_coincide() -> None:
    b = boxes(
        ((0.0, 0.0, 0.5), (1.0, 1.0, 1.0), 0),
        ((0.3, 0.0, 0.5), (1.0, 1.0, 1.0), 0),  # shares 70 % with the first
        ((0.9, 0.0, 0.5), (1.0, 1.0, 1.0), 0),  # shares 10 % with the first, 40 % with the second
    )
    ok = coincide(b, b, duplicate_overlap=0.3, misread_iou=0.4, same_label=True, square=True)
    assert ok.tolist() == [[False, True, False], [True, False, True], [False, True, False]]


def test_the_square_sweep_and_the_dense_test_agree() -> None:
    rng = np.random.default_rng(3)
    b = Boxes(
        centre=rng.uniform(0, 2, (30, 3)),
        extent=rng.uniform(0.1, 0.8, (30, 3)),
        code=rng.integers(0, 3, 30),
        slot=np.arange(30),
    )
    square = coincide(b, b, 0.3, 0.4, square=True)
    dense = coincide(b, b, 0.3, 0.4)
    assert square.any()
    np.testing.assert_array_equal(square, dense)


def test_another_label_coincides_only_at_a_large_3d_iou() -> None:
    """A mug read as a bottle at the same place is the bottle; an apple in a bowl is not the bowl."""
    bottle = boxes(((0.0, 0.0, 0.1), (0.08, 0.08, 0.2), 0))
    mug_here = boxes(((0.005, 0.0, 0.1), (0.08, 0.08, 0.19), 1), first_slot=1)
    bowl = boxes(((0.0, 0.0, 0.05), (0.3, 0.3, 0.1), 2), first_slot=2)
    apple = boxes(((0.0, 0.0, 0.06), (0.08, 0.08, 0.08), 3), first_slot=3)
    assert coincide(mug_here, bottle, 0.3, 0.4)[0, 0]
    assert not coincide(apple, bowl, 0.3, 0.4)[0, 0]
    assert not coincide(mug_here, bottle, 0.3, 0.4, same_label=True)[0, 0]
    same_slot = boxes(((0.005, 0.0, 0.1), (0.08, 0.08, 0.19), 1))
    assert not coincide(same_slot, bottle, 0.3, 0.4)[0, 0]  # a track never coincides with itself


def test_a_flat_piece_on_top_is_a_part_but_a_stacked_twin_is_not() -> None:
    """A bottle's cap segmented apart rests on its body; two stacked books of one height are two books."""
    body_lo, body_hi = np.array([0.0, 0.0, 0.0]), np.array([0.08, 0.08, 0.2])
    cap_lo, cap_hi = np.array([0.02, 0.02, 0.21]), np.array([0.06, 0.06, 0.25])
    book_lo, book_hi = np.array([0.0, 0.0, 0.2]), np.array([0.08, 0.08, 0.4])
    assert bool(a_part(cap_lo, cap_hi, body_lo, body_hi))
    assert not bool(a_part(book_lo, book_hi, body_lo, body_hi))
    up = np.array([0.0, 0.0, 0.1])
    far_lo, far_hi = cap_lo + up, cap_hi + up  # 11 cm above the body: not resting on it
    assert not bool(a_part(far_lo, far_hi, body_lo, body_hi))
