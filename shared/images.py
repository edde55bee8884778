"""Colour image decoding for RGBDFrame payloads."""

from __future__ import annotations

import struct

import cv2
import numpy as np
from numpy.typing import NDArray

U8 = NDArray[np.uint8]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic); C4, C8 and CC are other segments
JPEG_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})


def compressed_size(encoding: str, data: bytes | memoryview) -> tuple[int, int]:
    """(width, height) that a ``png`` or ``jpeg`` image's header states, read without decoding it.

    Raises ValueError when the header cannot be read. Checking it first keeps a small file that claims
    a huge image from being decoded into memory its camera never promised.
    """
    head = memoryview(data)  # JPEG segments are skipped by their lengths: nothing is copied
    if encoding == "png":
        if len(head) < 24 or bytes(head[:8]) != PNG_SIGNATURE or bytes(head[12:16]) != b"IHDR":
            raise ValueError("png data has no IHDR header")
        width, height = struct.unpack(">II", head[16:24])
        return width, height
    at = 2
    if bytes(head[:2]) != b"\xff\xd8":
        raise ValueError("jpeg data does not start with SOI")
    while at + 4 <= len(head):
        if head[at] != 0xFF:
            raise ValueError(f"jpeg header is corrupt at byte {at}")
        marker = head[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if 0xD0 <= marker <= 0xD9 or marker == 0x01:  # markers without a length
            at += 2
            continue
        (length,) = struct.unpack(">H", head[at + 2 : at + 4])
        if marker in JPEG_SOF:
            if at + 9 > len(head):
                break
            height, width = struct.unpack(">HH", head[at + 5 : at + 9])
            return width, height
        at += 2 + length
    raise ValueError("jpeg data has no frame header")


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
    stated = compressed_size(encoding, data)
    if stated != (width, height):
        raise ValueError(f"{encoding} image is {stated[0]}x{stated[1]}, camera says {width}x{height}")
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
