"""Colour and depth paired by header stamp: one slot each, the newest pair wins, nothing queues (pure)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, Literal, TypeVar

C = TypeVar("C")
D = TypeVar("D")
Kind = Literal["color", "depth"]


@dataclass(frozen=True)
class Pair(Generic[C, D]):
    color: C
    depth: D
    stamp_ns: int  # the colour image's stamp


@dataclass(frozen=True)
class Offered(Generic[C, D]):
    """What one offer did: a completed pair, and how many earlier images can no longer pair (dropped)."""

    pair: Pair[C, D] | None
    dropped: int


class StampPairer(Generic[C, D]):
    """Holds at most the newest colour and the newest depth image.

    When both are held and their stamps differ by at most ``tolerance_ns`` they leave as a pair; otherwise
    the older of the two is dropped, since stamps only grow and it can never match a later image.
    """

    def __init__(self, tolerance_ns: int) -> None:
        self.tolerance_ns = tolerance_ns
        self._color: tuple[int, C] | None = None
        self._depth: tuple[int, D] | None = None

    def offer_color(self, stamp_ns: int, image: C) -> Offered[C, D]:
        dropped = int(self._color is not None)
        self._color = (stamp_ns, image)
        return self._match(dropped)

    def offer_depth(self, stamp_ns: int, image: D) -> Offered[C, D]:
        dropped = int(self._depth is not None)
        self._depth = (stamp_ns, image)
        return self._match(dropped)

    def _match(self, dropped: int) -> Offered[C, D]:
        if self._color is None or self._depth is None:
            return Offered(None, dropped)
        (tc, color), (td, depth) = self._color, self._depth
        if abs(tc - td) <= self.tolerance_ns:
            self._color = self._depth = None
            return Offered(Pair(color, depth, tc), dropped)
        if tc < td:
            self._color = None
        else:
            self._depth = None
        return Offered(None, dropped + 1)
