"""Wire structs: round-trips, schema names, and clear rejection of malformed messages."""

from __future__ import annotations

import math

import msgspec
import pytest

from shared.bus import Codec, DecodeFailure
from shared.messages import WIRE_TYPES, ActionGoal, Detections, MapEvent, Relation, RGBDFrame, RobotState
from tests.shared.factories import POSE, detections, examples, map_object, map_relation_payload, rgbd_frame


@pytest.mark.parametrize("msg", examples(), ids=lambda m: type(m).__name__)
def test_every_message_round_trips(msg: msgspec.Struct) -> None:
    codec = Codec(type(msg))
    assert codec.decode(codec.encode(msg), codec.encoding) == msg


def test_every_wire_type_has_an_example_and_a_versioned_encoding() -> None:
    assert {type(m) for m in examples()} == set(WIRE_TYPES)
    for cls in WIRE_TYPES:
        assert cls.encoding() == f"application/msgpack;timesight/{cls.__name__}@{cls.SCHEMA_VERSION}"
    assert Detections.encoding() == "application/msgpack;timesight/Detections@2"


def test_wrong_field_type_is_rejected_with_the_field_path() -> None:
    raw = msgspec.to_builtins(RobotState(robot="r1", stamp_ns=1, T_map_base=POSE))
    raw["stamp_ns"] = "yesterday"
    with pytest.raises(DecodeFailure) as e:
        Codec(RobotState).decode(msgspec.msgpack.encode(raw))
    assert e.value.cause == "invalid"
    assert "stamp_ns" in str(e.value)


def test_nan_pose_is_rejected() -> None:
    bad = list(POSE)
    bad[3] = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        RobotState(robot="r1", stamp_ns=1, T_map_base=bad)


def test_non_rigid_pose_is_rejected_on_decode() -> None:
    raw = msgspec.to_builtins(RobotState(robot="r1", stamp_ns=1, T_map_base=POSE))
    raw["T_map_base"][0] = 2.0  # scales x: not a rotation
    with pytest.raises(DecodeFailure, match="non-rigid"):
        Codec(RobotState).decode(msgspec.msgpack.encode(raw))


def test_depth_buffer_must_match_camera() -> None:
    frame = rgbd_frame()
    raw = msgspec.structs.asdict(frame)
    raw["depth"] = frame.depth[:-2]
    with pytest.raises(DecodeFailure, match="depth buffer has"):
        Codec(RGBDFrame).decode(msgspec.msgpack.encode(raw))


def test_relation_to_missing_entity_is_rejected() -> None:
    det = detections(2)
    with pytest.raises(ValueError, match="missing entity"):
        msgspec.structs.replace(det, relations=[Relation(subject=0, predicate="on", object=9, score=0.5)])


def test_garbage_bytes_are_a_decode_failure() -> None:
    with pytest.raises(DecodeFailure) as e:
        Codec(Detections).decode(b"\xc1\xff not msgpack")
    assert e.value.cause == "decode"


def test_other_schema_in_encoding_is_refused() -> None:
    goal = ActionGoal(goal_id="g", action="navigate")
    with pytest.raises(DecodeFailure) as e:
        Codec(ActionGoal).decode(Codec(ActionGoal).encode(goal), "application/msgpack;timesight/ActionGoal@2")
    assert e.value.cause == "schema"


def test_unknown_fields_from_a_newer_sender_are_ignored() -> None:
    raw = msgspec.to_builtins(ActionGoal(goal_id="g", action="navigate"))
    raw["added_in_v2"] = 1
    assert Codec(ActionGoal).decode(msgspec.msgpack.encode(raw)).goal_id == "g"


def test_event_payload_must_fit_its_kind() -> None:
    with pytest.raises(ValueError, match="carries"):
        MapEvent(revision=1, kind="relation_added", payload=map_object())
    with pytest.raises(ValueError, match="carries"):
        MapEvent(revision=1, kind="object_added", payload=map_relation_payload())


def test_map_json_is_plain_and_tagged() -> None:
    snap_json = msgspec.json.decode(msgspec.json.encode(examples()[4]))
    assert snap_json["objects"][0]["type"] == "object"
    assert snap_json["relations"][0]["type"] == "relation"


def test_a_version_1_detections_is_refused_as_schema() -> None:
    codec = Codec(Detections)
    with pytest.raises(DecodeFailure) as e:
        codec.decode(codec.encode(detections()), "application/msgpack;timesight/Detections@1")
    assert e.value.cause == "schema"
