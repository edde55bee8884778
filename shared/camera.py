"""Pinhole camera intrinsics as carried on the wire; geometry and messages both build on it."""

from __future__ import annotations

import math
from typing import Annotated

from msgspec import Meta, Struct


class CameraInfo(Struct, frozen=True):
    """Pinhole intrinsics in pixels (OpenCV optical frame)."""

    width: Annotated[int, Meta(gt=0, le=16384)]
    height: Annotated[int, Meta(gt=0, le=16384)]
    fx: Annotated[float, Meta(gt=0.0)]
    fy: Annotated[float, Meta(gt=0.0)]
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.fx, self.fy, self.cx, self.cy)):
            raise ValueError("camera holds a non-finite value")
