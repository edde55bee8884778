"""What reaches the executor from outside (results, feedback, robot state, map events, frames), behind one lock."""

from __future__ import annotations

import threading
from collections import deque

from services.planner.monitoring import Watch, alert_for
from shared.messages import ActionFeedback, ActionResult, Detections, MapEvent, MapObject, RobotState


class Inbox:
    """Zenoh and HTTP threads only record here and wake the worker (:meth:`post` never blocks long);
    the worker reads and waits under ``cond``."""

    def __init__(self, history_len: int) -> None:
        self.cond = threading.Condition()
        self.results: dict[str, ActionResult] = {}  # goal id -> the robot's result, until the worker takes it
        self.state: RobotState | None = None
        self.state_seq = 0  # RobotStates received
        self.feedback: ActionFeedback | None = None
        self.history: deque[MapEvent] = deque(maxlen=history_len)  # map events kept for the explainer
        self.events_seen = 0  # MapEvents received
        self.last_event_of: dict[str, int] = {}  # object id -> events_seen at its latest event
        self.frames_seen = 0  # Detections received (perception's processed frames)
        self.watch: Watch | None = None  # the running step's target, checked against every map event
        self.look_mark = 0  # events_seen when the running goal was sent

    def post(self, item: ActionResult | ActionFeedback | RobotState | MapEvent | Detections) -> None:
        with self.cond:
            if isinstance(item, Detections):
                self.frames_seen += 1
            elif isinstance(item, ActionResult):
                self.results[item.goal_id] = item
            elif isinstance(item, RobotState):
                self.state = item
                self.state_seq += 1
            elif isinstance(item, MapEvent):
                self.history.append(item)
                self.events_seen += 1
                if isinstance(item.payload, MapObject):
                    self.last_event_of[item.payload.id] = self.events_seen
                if self.watch is not None and self.watch.alert is None:
                    held = self.state.holding if self.state is not None else None
                    self.watch.alert = alert_for(self.watch, item, held)
            elif isinstance(item, ActionFeedback):
                self.feedback = item
            self.cond.notify_all()

    def robot_state(self) -> RobotState | None:
        with self.cond:
            return self.state

    def events(self) -> list[MapEvent]:
        with self.cond:
            return list(self.history)

    def take_result(self, goal_id: str, wait_s: float) -> ActionResult | None:
        """The result of ``goal_id`` if it has arrived, else None after waiting up to ``wait_s`` for any news."""
        with self.cond:
            result = self.results.pop(goal_id, None)
            if result is None:
                self.cond.wait(wait_s)
            return result
