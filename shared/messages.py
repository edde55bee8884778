"""Wire messages: frozen msgspec Structs, msgpack-encoded, one schema version per type.

Every struct validates itself when decoded (``__post_init__``), so a receiver that holds
a message holds a well-formed one: poses are finite rigid transforms, buffers match the
camera size, vectors have their stated length (a Detections checks all its masks' runs at
once). New fields get defaults and go last; a field's type never changes (bump
``SCHEMA_VERSION`` instead).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

import msgspec
import numpy as np
from msgspec import Meta, Struct

from shared.camera import CameraInfo as CameraInfo  # re-exported: messages are where callers look for it
from shared.geometry import check_transform_list
from shared.limits import (
    MAX_ATTRIBUTES,
    MAX_ENTITIES,
    MAX_MASK_PIXELS,
    MAX_MASK_RUNS,
    MAX_POINTS,
    MAX_POINTS_BYTES,
    MAX_RELATIONS,
    MAX_TIMINGS,
    LimitExceeded,
)

Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]
Vec2 = Annotated[list[float], Meta(min_length=2, max_length=2)]
Pose = Annotated[list[float], Meta(min_length=16, max_length=16)]  # 4x4 row-major
BBox = Annotated[list[int], Meta(min_length=4, max_length=4)]  # x0, y0, x1, y1 pixels, exclusive max
NonNegInt = Annotated[int, Meta(ge=0)]
Probability = Annotated[float, Meta(ge=0.0, le=1.0)]

# Large binary fields decode as zero-copy views into the received payload (msgspec supports
# memoryview fields); senders may pass bytes. On the wire both are msgpack bin.
if TYPE_CHECKING:
    Blob = bytes | memoryview
else:
    Blob = memoryview

RgbEncoding = Literal["rgb8", "jpeg", "png"]
DepthEncoding = Literal["16UC1", "32FC1"]
ObjectState = Literal["present", "missing", "held"]
EventKind = Literal[
    "object_added",
    "object_updated",
    "object_moved",
    "object_removed",
    "relation_added",
    "relation_removed",
]
ActionKind = Literal["navigate", "pick", "place", "handover", "look_at"]
ActionStatus = Literal["succeeded", "failed", "aborted"]

BYTES_PER_PIXEL: dict[str, int] = {"rgb8": 3, "16UC1": 2, "32FC1": 4}


def _finite(name: str, values: list[float]) -> None:
    # the sum is finite when every value is (the common case, tested in one call); NaN or inf makes it not
    if not math.isfinite(sum(values)) and not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} holds a non-finite value")


class Message(Struct, frozen=True, forbid_unknown_fields=False):
    """Base of every wire message; subclasses set SCHEMA_VERSION."""

    SCHEMA_VERSION: ClassVar[int] = 1

    @classmethod
    def schema_name(cls) -> str:
        return f"timesight/{cls.__name__}@{cls.SCHEMA_VERSION}"

    @classmethod
    def encoding(cls) -> str:
        return f"application/msgpack;{cls.schema_name()}"


# ----------------------------------------------------------------------------- sensors


class RGBDFrame(Message, frozen=True):
    """One registered colour + depth capture and the camera pose at capture."""

    robot: str
    seq: NonNegInt
    stamp_ns: NonNegInt
    camera: CameraInfo
    T_map_camera: Pose
    rgb_encoding: RgbEncoding
    rgb: Blob
    depth_encoding: DepthEncoding
    depth: Blob
    depth_scale: Annotated[float, Meta(gt=0.0)] = 0.001  # metres per unit, 16UC1 only

    def __post_init__(self) -> None:
        check_transform_list(self.T_map_camera, "T_map_camera")
        pixels = self.camera.width * self.camera.height
        if self.rgb_encoding == "rgb8" and len(self.rgb) != pixels * 3:
            raise ValueError(
                f"rgb8 buffer has {len(self.rgb)} bytes, camera {self.camera.width}x"
                f"{self.camera.height} needs {pixels * 3}"
            )
        need = pixels * BYTES_PER_PIXEL[self.depth_encoding]
        if len(self.depth) != need:
            raise ValueError(
                f"{self.depth_encoding} depth buffer has {len(self.depth)} bytes, camera "
                f"{self.camera.width}x{self.camera.height} needs {need}"
            )


class RobotState(Message, frozen=True):
    """The robot's base pose and gripper, published by the bridge at a few Hz."""

    robot: str
    stamp_ns: NonNegInt
    T_map_base: Pose
    holding: str | None = None  # label of the held object
    busy: bool = False
    T_map_camera: Pose | None = None  # head camera, when the bridge knows it

    def __post_init__(self) -> None:
        check_transform_list(self.T_map_base, "T_map_base")
        if self.T_map_camera is not None:
            check_transform_list(self.T_map_camera, "T_map_camera")


# -------------------------------------------------------------------------- perception


class RLEMask(Struct, frozen=True):
    """Binary mask, row-major run lengths starting with a run of zeros (see shared.masks).

    The runs travel as uint32 little-endian bytes: a receiver decodes them as one zero-copy view, not one
    Python int per run. The Detections that carries a mask checks that its runs cover height x width.
    """

    height: Annotated[int, Meta(gt=0)]
    width: Annotated[int, Meta(gt=0)]
    runs: Annotated[Blob, Meta(max_length=MAX_MASK_RUNS * 4)]

    def __post_init__(self) -> None:
        if self.height * self.width > MAX_MASK_PIXELS:
            raise LimitExceeded(f"mask is {self.height}x{self.width}, more than the {MAX_MASK_PIXELS} pixels allowed")
        if not self.runs or len(self.runs) % 4:
            raise ValueError(f"mask runs hold {len(self.runs)} bytes, not one or more uint32")

    @property
    def counts(self) -> list[int]:
        """The run lengths as Python ints (``shared.masks.run_lengths`` gives them as an array)."""
        values: list[int] = np.frombuffer(self.runs, dtype="<u4").tolist()
        return values


class Entity(Struct, frozen=True):
    """One segmented thing in a frame, lifted to the map frame."""

    index: NonNegInt
    label: str
    score: Probability
    mask: RLEMask
    bbox: BBox
    centroid: Vec3  # map frame, metres
    extent: Vec3  # map-frame axis-aligned size, metres
    points: Annotated[Blob, Meta(max_length=MAX_POINTS_BYTES)] = b""  # float32 (K, 3) map frame, K <= MAX_POINTS
    attributes: Annotated[dict[str, str], Meta(max_length=MAX_ATTRIBUTES)] = {}

    def __post_init__(self) -> None:
        _finite("centroid", self.centroid)
        _finite("extent", self.extent)
        if len(self.points) % 12 or len(self.points) > MAX_POINTS_BYTES:
            raise ValueError(f"points holds {len(self.points)} bytes, not K<={MAX_POINTS} float32 xyz")


class Relation(Struct, frozen=True):
    subject: NonNegInt  # entity index
    predicate: str
    object: NonNegInt  # entity index
    score: Probability


class DepthCoarse(Struct, frozen=True):
    """Depth min-pooled by ``factor``: float16 metres, 0 = no reading, row-major."""

    factor: Annotated[int, Meta(gt=0)]
    width: Annotated[int, Meta(gt=0)]
    height: Annotated[int, Meta(gt=0)]
    data: Blob

    def __post_init__(self) -> None:
        if len(self.data) != self.width * self.height * 2:
            raise ValueError(
                f"depth_coarse holds {len(self.data)} bytes, {self.width}x{self.height} float16 "
                f"needs {self.width * self.height * 2}"
            )


class Detections(Message, frozen=True):
    """The scene graph of one processed frame; published also when it holds no entity."""

    SCHEMA_VERSION: ClassVar[int] = 2  # masks carry their runs as uint32 bytes (RLEMask.runs)

    robot: str
    seq: NonNegInt
    stamp_ns: NonNegInt
    camera: CameraInfo
    T_map_camera: Pose
    model: str
    entities: Annotated[list[Entity], Meta(max_length=MAX_ENTITIES)]
    relations: Annotated[list[Relation], Meta(max_length=MAX_RELATIONS)]
    timings_ms: Annotated[dict[str, float], Meta(max_length=MAX_TIMINGS)]
    depth_coarse: DepthCoarse

    def __post_init__(self) -> None:
        check_transform_list(self.T_map_camera, "T_map_camera")
        height, width = self.camera.height, self.camera.width
        indices = set()
        runs = []
        for e in self.entities:  # one pass: this runs for every Detections received
            if e.mask.height != height or e.mask.width != width:
                raise ValueError(
                    f"entity {e.index}'s mask is {e.mask.height}x{e.mask.width}, the camera image {height}x{width}"
                )
            indices.add(e.index)
            runs.append(e.mask.runs)
        if len(indices) != len(self.entities):
            raise ValueError("entity indices are not unique")
        if runs:  # every mask's runs sum to the image, in one numpy pass over all of them
            lengths = np.fromiter(map(len, runs), dtype=np.int64, count=len(runs)) // 4
            covered = np.add.reduceat(
                np.frombuffer(b"".join(runs), dtype="<u4"), np.cumsum(lengths) - lengths, dtype=np.int64
            )
            wrong = np.flatnonzero(covered != height * width)
            if wrong.size:
                e = self.entities[int(wrong[0])]
                raise ValueError(
                    f"entity {e.index}'s mask runs cover {int(covered[wrong[0]])} pixels, {height}x{width} needs "
                    f"{height * width}"
                )
        for r in self.relations:
            if r.subject not in indices or r.object not in indices:
                raise ValueError(f"relation {r.subject} {r.predicate} {r.object} names a missing entity")


# --------------------------------------------------------------------------------- map


class Room(Struct, frozen=True):
    id: str
    name: str
    polygon: list[Vec2]  # map-frame x, y vertices
    connected: list[str] = []  # ids of rooms a door leads to


class MapObject(Struct, frozen=True, tag_field="type", tag="object"):
    id: str  # stable across updates and moves
    label: str
    room: str | None
    position: Vec3  # map frame, metres
    std: Vec3  # per-axis standard deviation, metres
    extent: Vec3
    confidence: Probability
    state: ObjectState
    first_seen_ns: NonNegInt
    last_seen_ns: NonNegInt
    observations: NonNegInt
    attributes: dict[str, str] = {}


class MapRelation(Struct, frozen=True, tag_field="type", tag="relation"):
    subject: str  # object id
    predicate: str
    object: str  # object id or room id
    confidence: Probability


class MapSnapshot(Message, frozen=True):
    """The whole map at one revision (also the JSON of ``GET /map``)."""

    revision: NonNegInt
    stamp_ns: NonNegInt
    rooms: list[Room]
    objects: list[MapObject]
    relations: list[MapRelation]


class MapEvent(Message, frozen=True):
    """One change to the map; ``revision`` is the map revision it produced."""

    revision: NonNegInt
    kind: EventKind
    payload: MapObject | MapRelation
    stamp_ns: NonNegInt = 0
    from_position: Vec3 | None = None  # object_moved: where it was
    from_room: str | None = None

    def __post_init__(self) -> None:
        wants_object = self.kind.startswith("object_")
        if wants_object != isinstance(self.payload, MapObject):
            raise ValueError(f"a {self.kind} event carries a {type(self.payload).__name__}")


# ----------------------------------------------------------------------------- actions


class Target(Struct, frozen=True):
    """Map-frame goal geometry; yaw in radians about z where it applies."""

    x: float
    y: float
    z: float = 0.0
    yaw: float | None = None

    def __post_init__(self) -> None:
        _finite("target", [self.x, self.y, self.z, 0.0 if self.yaw is None else self.yaw])


class ActionGoal(Message, frozen=True):
    goal_id: str
    action: ActionKind
    target: Target | None = None
    label: str | None = None  # what the robot should find at the target
    stamp_ns: NonNegInt = 0
    timeout_s: Annotated[float, Meta(gt=0.0)] = 120.0


class ActionFeedback(Message, frozen=True):
    goal_id: str
    stamp_ns: NonNegInt
    progress: Probability  # 0..1
    phase: str = ""  # e.g. "moving", "grasping"
    T_map_base: Pose | None = None


class ActionResult(Message, frozen=True):
    goal_id: str
    status: ActionStatus
    reason: str = ""  # machine code, e.g. "no_object_at_target"
    message: str = ""  # human text
    stamp_ns: NonNegInt = 0


class ActionCancel(Message, frozen=True):
    goal_id: str
    stamp_ns: NonNegInt = 0


# -------------------------------------------------------------------------- simulation


class TruthObject(Struct, frozen=True):
    id: str
    label: str
    position: Vec3
    extent: Vec3
    room: str | None
    held: bool = False
    attributes: dict[str, str] = {}


class GroundTruth(Message, frozen=True):
    """What the simulator knows; evaluation only, never an input to the stack."""

    stamp_ns: NonNegInt
    objects: list[TruthObject]
    T_map_base: Pose
    robot: str = ""


WIRE_TYPES: tuple[type[Message], ...] = (
    RGBDFrame,
    RobotState,
    Detections,
    MapEvent,
    MapSnapshot,
    ActionGoal,
    ActionFeedback,
    ActionResult,
    ActionCancel,
    GroundTruth,
)


def encode(msg: Message) -> bytes:
    return _ENCODER.encode(msg)


_ENCODER = msgspec.msgpack.Encoder()
