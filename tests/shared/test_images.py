"""Colour decoding: images the camera's size decode; a header that claims another size is refused unread."""

from __future__ import annotations

import struct
import tracemalloc

import numpy as np
import pytest

from shared.images import compressed_size, decode_rgb, encode_rgb

RGB = np.random.default_rng(3).integers(0, 255, (48, 64, 3), dtype=np.uint8)


@pytest.mark.parametrize("encoding", ["png", "jpeg"])
def test_a_compressed_image_of_the_camera_size_decodes(encoding: str) -> None:
    data = encode_rgb(RGB, encoding)
    assert compressed_size(encoding, data) == (64, 48)
    out = decode_rgb(encoding, data, 64, 48)
    assert out.shape == (48, 64, 3)
    if encoding == "png":
        np.testing.assert_array_equal(out, RGB)


def claim_size(encoding: str, data: bytes, width: int, height: int) -> bytes:
    """The same file with its header stating another size (the pixel data is left as it is)."""
    if encoding == "png":
        return data[:16] + struct.pack(">II", width, height) + data[24:]
    at = data.index(b"\xff\xc0")
    return data[: at + 5] + struct.pack(">HH", height, width) + data[at + 9 :]


@pytest.mark.parametrize("encoding", ["png", "jpeg"])
def test_a_header_claiming_a_huge_image_is_refused_before_decoding(encoding: str) -> None:
    bomb = claim_size(encoding, encode_rgb(RGB, encoding), 30000, 30000)
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match="is 30000x30000, camera says 64x48"):
            decode_rgb(encoding, bomb, 64, 48)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1024 * 1024  # decoding would have taken 2.7 GB


@pytest.mark.parametrize(
    ("encoding", "data", "message"),
    [
        ("png", b"\x89PNG\r\n\x1a\n", "no IHDR"),
        ("jpeg", b"\xff\xd8\xff\xe0\x00\x10JFIF", "no frame header"),
        ("jpeg", b"not a jpeg", "SOI"),
    ],
)
def test_an_unreadable_header_is_a_clear_error(encoding: str, data: bytes, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        decode_rgb(encoding, data, 64, 48)
