"""Message limits: every over-limit Detections is refused as over_limit, before it allocates what it claims."""

from __future__ import annotations

import tracemalloc

import msgspec
import pytest

from shared import limits
from shared.bus import Codec, DecodeFailure, codec_for
from shared.messages import Detections
from tests.shared.factories import detections_builtins
from tests.shared.oversized import OVER_LIMIT, many_entities, maximal, over_limit, runs

CODEC: Codec[Detections] = codec_for(Detections)


def peak_decode_bytes(payload: bytes) -> tuple[int, Detections | DecodeFailure]:
    """Python memory allocated at the peak of decoding ``payload`` (what stays allocated included)."""
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        try:
            result: Detections | DecodeFailure = CODEC.decode(payload)
        except DecodeFailure as e:
            result = e
        peak = tracemalloc.get_traced_memory()[1] - before
    finally:
        tracemalloc.stop()
    return peak, result


@pytest.mark.parametrize("name", OVER_LIMIT)
def test_each_limit_is_refused_as_over_limit(name: str) -> None:
    with pytest.raises(DecodeFailure) as failure:
        CODEC.decode(over_limit(name))
    assert failure.value.cause == "over_limit", failure.value.detail


def test_the_same_sample_within_the_limits_decodes() -> None:
    assert isinstance(CODEC.decode(msgspec.msgpack.encode(detections_builtins())), Detections)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["entities"][0].update(centroid=[0.0, 0.0, 0.0, 0.0]), "length <= 3"),
        (lambda d: d["entities"][0]["mask"].update(height=240, width=320, runs=runs(76800)), "mask is 240x320"),
        (lambda d: d["entities"][0]["mask"].update(runs=runs(1, 2)), "mask runs cover 3 pixels, 480x640"),
        (lambda d: d["entities"][0]["mask"].update(runs=b"\x01\x02"), "mask runs hold 2 bytes"),
    ],
    ids=["vec3-of-four", "mask-not-camera-size", "runs-not-covering-the-mask", "runs-not-uint32"],
)
def test_other_length_errors_stay_invalid(edit: object, message: str) -> None:
    d = detections_builtins()
    edit(d)  # type: ignore[operator]
    with pytest.raises(DecodeFailure, match=message) as failure:
        CODEC.decode(msgspec.msgpack.encode(d))
    assert failure.value.cause == "invalid"


def test_an_over_limit_list_allocates_nothing_proportional_to_its_claim() -> None:
    payload = many_entities(30_000)
    assert len(payload) > 30_000_000  # like the 45 MB sample that took a map store to 1.5 GB
    peak, result = peak_decode_bytes(payload)
    assert isinstance(result, DecodeFailure) and result.cause == "over_limit"
    assert peak < 64 * 1024, f"refusing {len(payload)} bytes allocated {peak} bytes"


@pytest.mark.parametrize("name", OVER_LIMIT)
def test_each_over_limit_sample_allocates_little(name: str) -> None:
    peak, result = peak_decode_bytes(over_limit(name))
    assert isinstance(result, DecodeFailure)
    assert peak < 256 * 1024, f"{name}: {peak} bytes"


# A decoded Detections holds at most this many bytes of Python objects per byte of payload: blobs (mask runs,
# points, depth) are views of the payload, and the objects that cost more than their bytes (entities,
# attributes, relations) are capped in number.
DECODED_BYTES_PER_PAYLOAD_BYTE = 2


def test_maximal_messages_stay_within_the_documented_memory_bound() -> None:
    for seq in range(3):
        payload = maximal(seq)
        peak, result = peak_decode_bytes(payload)
        assert isinstance(result, Detections), result
        assert len(result.entities) == limits.MAX_ENTITIES and len(result.relations) == limits.MAX_RELATIONS
        assert len(payload) < peak <= DECODED_BYTES_PER_PAYLOAD_BYTE * limits.MAX_DETECTIONS_BYTES, peak
