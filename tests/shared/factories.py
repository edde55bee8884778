"""Valid example messages of every wire type, for round-trip and bus tests."""

from __future__ import annotations

from typing import Any

import msgspec
import numpy as np

from shared.geometry import encode_depth_16uc1, make_transform, pose_to_list, rot_z
from shared.masks import encode_mask
from shared.messages import (
    ActionCancel,
    ActionFeedback,
    ActionGoal,
    ActionResult,
    CameraInfo,
    DepthCoarse,
    Detections,
    Entity,
    GroundTruth,
    MapEvent,
    MapObject,
    MapRelation,
    MapSnapshot,
    Message,
    Relation,
    RGBDFrame,
    RobotState,
    Room,
    Target,
    TruthObject,
    encode,
)

CAMERA = CameraInfo(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)
POSE = pose_to_list(make_transform(rot_z(0.3), [1.0, 2.0, 1.4]))


def rgbd_frame(seq: int = 0, camera: CameraInfo = CAMERA) -> RGBDFrame:
    rng = np.random.default_rng(seq)
    rgb = rng.integers(0, 255, (camera.height, camera.width, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 4.0, (camera.height, camera.width))
    return RGBDFrame(
        robot="r1",
        seq=seq,
        stamp_ns=1_700_000_000_000_000_000 + seq,
        camera=camera,
        T_map_camera=POSE,
        rgb_encoding="rgb8",
        rgb=rgb.tobytes(),
        depth_encoding="16UC1",
        depth=encode_depth_16uc1(depth),
    )


def entity(index: int, label: str = "bottle") -> Entity:
    mask = np.zeros((480, 640), dtype=bool)
    mask[100 + index : 150 + index, 200:240] = True
    points = np.random.default_rng(index).normal(0, 0.05, (64, 3)).astype(np.float32)
    return Entity(
        index=index,
        label=label,
        score=0.9,
        mask=encode_mask(mask),
        bbox=[200, 100 + index, 240, 150 + index],
        centroid=[1.0 + index, 0.5, 0.9],
        extent=[0.07, 0.07, 0.25],
        points=points.tobytes(),
        attributes={"colour": "blue"},
    )


def detections(n_entities: int = 3, seq: int = 0) -> Detections:
    entities = [entity(i, "bottle" if i else "table") for i in range(n_entities)]
    relations = [Relation(subject=i, predicate="on", object=0, score=0.8) for i in range(1, n_entities)]
    return Detections(
        robot="r1",
        seq=seq,
        stamp_ns=1_700_000_000_000_000_000 + seq,
        camera=CAMERA,
        T_map_camera=POSE,
        model="test",
        entities=entities,
        relations=relations,
        timings_ms={"inference": 12.5},
        depth_coarse=DepthCoarse(factor=8, width=80, height=60, data=np.ones((60, 80), np.float16).tobytes()),
    )


def map_object(i: int = 0) -> MapObject:
    return MapObject(
        id=f"bottle-{i}",
        label="bottle",
        room="kitchen",
        position=[1.0, 2.0, 0.9],
        std=[0.01, 0.01, 0.005],
        extent=[0.07, 0.07, 0.25],
        confidence=0.9,
        state="present",
        first_seen_ns=1,
        last_seen_ns=2,
        observations=5,
        attributes={"colour": "blue"},
    )


def map_snapshot() -> MapSnapshot:
    return MapSnapshot(
        revision=7,
        stamp_ns=3,
        rooms=[
            Room(
                id="kitchen",
                name="kitchen",
                polygon=[[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]],
                connected=["hall"],
            )
        ],
        objects=[map_object(0), map_object(1)],
        relations=[MapRelation(subject="bottle-0", predicate="on", object="table-0", confidence=0.7)],
    )


def examples() -> list[Message]:
    """One valid message of every wire type."""
    return [
        rgbd_frame(),
        RobotState(robot="r1", stamp_ns=5, T_map_base=POSE, holding="cup", busy=True),
        detections(),
        MapEvent(revision=8, kind="object_moved", payload=map_object(), from_position=[0.0, 0.0, 0.9]),
        map_snapshot(),
        ActionGoal(goal_id="g1", action="pick", target=Target(x=1.0, y=2.0, z=0.9), label="bottle"),
        ActionFeedback(goal_id="g1", stamp_ns=9, progress=0.5, phase="moving"),
        ActionResult(goal_id="g1", status="failed", reason="no_object_at_target", message="nothing there"),
        ActionCancel(goal_id="g1"),
        GroundTruth(
            stamp_ns=10,
            objects=[
                TruthObject(id="o1", label="cup", position=[1.0, 2.0, 0.9], extent=[0.1, 0.1, 0.1], room="kitchen")
            ],
            T_map_base=POSE,
        ),
    ]


def map_relation_payload() -> MapRelation:
    return MapRelation(subject="bottle-0", predicate="on", object="table-0", confidence=0.7)


def detections_builtins(n_entities: int = 3) -> dict[str, Any]:
    """A valid Detections as msgpack builtins (dicts, lists, bytes), to edit into samples a receiver must refuse."""
    decoded: dict[str, Any] = msgspec.msgpack.decode(encode(detections(n_entities)))
    return decoded
