"""Colour image decoding for RGBDFrame payloads."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

U8 = NDArray[np.uint8]


def decode_rgb(encoding: str, data: bytes | memoryview, width: int, height: int) -> U8:
    """Decode ``rgb8``, ``jpeg`` or ``png`` bytes to an (H, W, 3) uint8 RGB array.

    Raises ValueError naming the problem for unknown encodings, corrupt or truncated
    compressed data, and images whose size differs from the camera's.
    """
    if encoding == "rgb8":
        if len(data) != width * height * 3:
            raise ValueError(f"rgb8 has {len(data)} bytes, expected {width * height * 3}")
        return np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3)
    if encoding not in ("jpeg", "png"):
        raise ValueError(f"unknown rgb encoding {encoding!r} (expected rgb8, jpeg or png)")
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{encoding} data could not be decoded (corrupt or truncated)")
    if bgr.shape[:2] != (height, width):
        raise ValueError(f"{encoding} image is {bgr.shape[1]}x{bgr.shape[0]}, camera says {width}x{height}")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def encode_rgb(rgb: U8, encoding: str, quality: int = 90) -> bytes:
    """(H, W, 3) uint8 RGB to wire bytes."""
    if encoding == "rgb8":
        return np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    elif encoding == "png":
        ok, buf = cv2.imencode(".png", bgr)
    else:
        raise ValueError(f"unknown rgb encoding {encoding!r}")
    if not ok:
        raise ValueError(f"{encoding} encoding failed")
    return bytes(buf.tobytes())
