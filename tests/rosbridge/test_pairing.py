"""Colour and depth pair by stamp within the tolerance; the newest pair wins and nothing queues."""

from __future__ import annotations

from services.rosbridge.pairing import StampPairer

MS = 1_000_000


def test_pairs_within_tolerance_in_either_order() -> None:
    p: StampPairer[str, str] = StampPairer(20 * MS)
    assert p.offer_color(100 * MS, "c1").pair is None
    out = p.offer_depth(110 * MS, "d1")
    assert out.pair is not None and (out.pair.color, out.pair.depth, out.pair.stamp_ns) == ("c1", "d1", 100 * MS)
    assert p.offer_depth(200 * MS, "d2").pair is None
    out = p.offer_color(195 * MS, "c2")
    assert out.pair is not None and out.pair.stamp_ns == 195 * MS and out.dropped == 0


def test_the_older_image_is_dropped_when_stamps_differ() -> None:
    p: StampPairer[str, str] = StampPairer(20 * MS)
    p.offer_color(100 * MS, "c1")
    out = p.offer_depth(150 * MS, "d1")  # too far: c1 can never pair with anything newer
    assert out.pair is None and out.dropped == 1
    out = p.offer_color(150 * MS, "c2")
    assert out.pair is not None and (out.pair.color, out.pair.depth) == ("c2", "d1")


def test_a_newer_image_replaces_a_waiting_one() -> None:
    p: StampPairer[str, str] = StampPairer(20 * MS)
    p.offer_color(100 * MS, "c1")
    out = p.offer_color(133 * MS, "c2")
    assert out.pair is None and out.dropped == 1
    out = p.offer_depth(134 * MS, "d")
    assert out.pair is not None and out.pair.color == "c2"
