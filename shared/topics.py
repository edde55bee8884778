"""Key expressions, each declared once and paired with its payload type and QoS."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Generic, TypeVar

from shared.limits import MAX_DETECTIONS_BYTES, MAX_FRAME_BYTES, MAX_MAP_BYTES, MAX_SMALL_BYTES
from shared.messages import (
    ActionCancel,
    ActionFeedback,
    ActionGoal,
    ActionResult,
    Detections,
    GroundTruth,
    MapEvent,
    MapSnapshot,
    Message,
    RGBDFrame,
    RobotState,
)

M = TypeVar("M", bound=Message)

DEFAULT_PREFIX = "timesight"


class Delivery(Enum):
    """How a publisher behaves under congestion and how a subscriber queues."""

    LATEST = "latest"  # congestion DROP; subscribers keep only the newest samples
    BEST_EFFORT = "best_effort"  # congestion DROP; subscribers keep a short queue
    RELIABLE = "reliable"  # congestion BLOCK; subscribers never drop


@dataclass(frozen=True)
class _Keyed:
    """Something addressed as ``{prefix}/{robot}/<suffix>``."""

    suffix: str

    def key(self, robot: str, prefix: str = DEFAULT_PREFIX) -> str:
        check_chunk(robot, "robot id")
        return f"{prefix}/{robot}/{self.suffix}"

    @property
    def pattern(self) -> str:
        return f"{DEFAULT_PREFIX}/{{robot}}/{self.suffix}"


@dataclass(frozen=True)
class Topic(_Keyed, Generic[M]):
    """A pub/sub key ``{prefix}/{robot}/<suffix>`` carrying one message type, at most ``max_bytes`` a sample."""

    type: type[M]
    delivery: Delivery
    doc: str
    max_bytes: int = MAX_SMALL_BYTES


def check_chunk(value: str, what: str) -> None:
    """Refuse ids that would change the shape of a key expression."""
    if not value or any(c in value for c in "/*$?#") or value != value.strip():
        raise ValueError(f"{what} {value!r} must be a non-empty key chunk without / * $ ? # or spaces")


RGBD = Topic("sensors/rgbd", RGBDFrame, Delivery.LATEST, "camera frames, bridge to perception", MAX_FRAME_BYTES)
STATE = Topic("state", RobotState, Delivery.BEST_EFFORT, "robot base pose and gripper")
DETECTIONS = Topic(
    "perception/detections",
    Detections,
    Delivery.RELIABLE,
    "per-frame scene graph, perception to mapstore",
    MAX_DETECTIONS_BYTES,
)
MAP_EVENTS = Topic("map/events", MapEvent, Delivery.RELIABLE, "every map change, in revision order")
ACTION_GOAL = Topic("actions/goal", ActionGoal, Delivery.RELIABLE, "planner to robot")
ACTION_FEEDBACK = Topic("actions/feedback", ActionFeedback, Delivery.BEST_EFFORT, "robot to planner")
ACTION_RESULT = Topic("actions/result", ActionResult, Delivery.RELIABLE, "robot to planner")
ACTION_CANCEL = Topic("actions/cancel", ActionCancel, Delivery.RELIABLE, "planner to robot")
SIM_TRUTH = Topic("sim/truth", GroundTruth, Delivery.RELIABLE, "robotsim ground truth, evaluation only", MAX_MAP_BYTES)

TOPICS: tuple[Topic[Message], ...] = (
    RGBD,
    STATE,
    DETECTIONS,
    MAP_EVENTS,
    ACTION_GOAL,
    ACTION_FEEDBACK,
    ACTION_RESULT,
    ACTION_CANCEL,
    SIM_TRUTH,
)  # type: ignore[assignment]


@dataclass(frozen=True)
class Service(_Keyed, Generic[M]):
    """A queryable ``{prefix}/{robot}/<suffix>`` answering with one message type, at most ``max_bytes`` a reply."""

    reply_type: type[M]
    doc: str
    max_bytes: int = MAX_MAP_BYTES


MAP_QUERY = Service("map", MapSnapshot, "the current map; parameters room=, label=")

SERVICE_NAMES = ("router", "perception", "mapstore", "planner", "sim", "rosbridge")


def alive_key(robot: str, service: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Liveliness token key of one service instance."""
    check_chunk(robot, "robot id")
    check_chunk(service, "service name")
    return f"{prefix}/{robot}/alive/{service}"
