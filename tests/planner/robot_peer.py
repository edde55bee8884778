"""A scripted robot on the bus for the planner's integration tests (robotsim stands in at e2e).

It speaks the robot side of the action protocol over real Zenoh: takes ActionGoals, publishes
ActionFeedback, ActionResult and RobotState, and honours ActionCancel. Goals succeed and apply
their effect (navigate moves the base, pick fills the gripper, place/handover empty it) unless
the script says otherwise: ``fail`` queues failure reasons per action, ``hold`` keeps the first
goal of an action running until it is cancelled or :meth:`release` is called.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import defaultdict, deque
from pathlib import Path

from shared.bus import Bus
from shared.messages import ActionCancel, ActionFeedback, ActionGoal, ActionResult, RobotState
from shared.topics import ACTION_CANCEL, ACTION_FEEDBACK, ACTION_GOAL, ACTION_RESULT, STATE


def pose(x: float, y: float, yaw: float = 0.0) -> list[float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return [c, -s, 0.0, x, s, c, 0.0, y, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]


class ScriptedRobot:
    """Runs on its own Bus until :meth:`close`; every goal it got is in ``goals`` (and ``log_path``)."""

    def __init__(
        self,
        bus: Bus,
        start_xy: tuple[float, float] = (3.0, 1.0),
        fail: dict[str, list[str]] | None = None,
        hold: set[str] | None = None,
        log_path: Path | None = None,
        state_period_s: float = 0.05,
    ) -> None:
        self.bus = bus
        self.xy = start_xy
        self.yaw = 0.0
        self.holding: str | None = None
        self.busy = False
        self.fail: dict[str, deque[str]] = defaultdict(deque, {k: deque(v) for k, v in (fail or {}).items()})
        self.hold = set(hold or ())
        self.log_path = log_path
        self.goals: list[ActionGoal] = []
        self.cancels: list[str] = []
        self.got_goal = threading.Condition()
        self.idle = threading.Event()  # set while no goal runs
        self.idle.set()
        self._released = threading.Event()
        self._cancelled: dict[str, threading.Event] = defaultdict(threading.Event)
        self._stop = threading.Event()
        self._period = state_period_s
        self._results = bus.publisher(ACTION_RESULT)
        self._feedback = bus.publisher(ACTION_FEEDBACK)
        self._state = bus.publisher(STATE)
        self._inbox = bus.inbox(ACTION_GOAL)
        bus.subscribe(ACTION_CANCEL, self._on_cancel)
        self._threads = [
            threading.Thread(target=self._serve, daemon=True),
            threading.Thread(target=self._publish_state, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def release(self) -> None:
        """Let a held goal finish successfully."""
        self._released.set()

    def wait_goals(self, n: int, timeout_s: float = 20.0) -> list[ActionGoal]:
        deadline = time.monotonic() + timeout_s
        with self.got_goal:
            while len(self.goals) < n and time.monotonic() < deadline:
                self.got_goal.wait(0.1)
            return list(self.goals)

    def close(self) -> None:
        self._stop.set()
        self._released.set()
        for t in self._threads:
            t.join(5)

    # ---------------------------------------------------------------------------- inside
    def _on_cancel(self, msg: ActionCancel) -> None:
        self.cancels.append(msg.goal_id)
        self._cancelled[msg.goal_id].set()

    def _publish_state(self) -> None:
        while not self._stop.wait(self._period):
            self._state.put(
                RobotState(
                    robot=self.bus.robot,
                    stamp_ns=time.time_ns(),
                    T_map_base=pose(*self.xy, self.yaw),
                    holding=self.holding,
                    busy=self.busy,
                )
            )

    def _serve(self) -> None:
        while not self._stop.is_set():
            goal = self._inbox.get(timeout=0.1)
            if goal is None:
                continue
            self.idle.clear()
            with self.got_goal:
                self.goals.append(goal)
                self.got_goal.notify_all()
            if self.log_path is not None:
                with self.log_path.open("a") as f:
                    f.write(json.dumps({"goal_id": goal.goal_id, "action": goal.action}) + "\n")
            self._run(goal)

    def _run(self, goal: ActionGoal) -> None:
        self.busy = True
        self._feedback.put(ActionFeedback(goal_id=goal.goal_id, stamp_ns=time.time_ns(), progress=0.5, phase="moving"))
        if goal.action in self.hold:
            self.hold.discard(goal.action)
            cancelled = self._cancelled[goal.goal_id]
            while not (cancelled.is_set() or self._released.is_set()):
                cancelled.wait(0.05)
            if cancelled.is_set():
                self._finish(goal, "aborted", "cancelled", "cancelled by the planner")
                return
        if self.fail[goal.action]:
            self._finish(goal, "failed", self.fail[goal.action].popleft(), "scripted failure")
            return
        if goal.action == "navigate" and goal.target is not None:
            self.xy, self.yaw = (goal.target.x, goal.target.y), goal.target.yaw or 0.0
        elif goal.action == "pick":
            self.holding = goal.label
        elif goal.action in ("place", "handover"):
            self.holding = None
        self._finish(goal, "succeeded", "", "done")

    def _finish(self, goal: ActionGoal, status: str, reason: str, message: str) -> None:
        self.busy = False
        self.idle.set()
        self._results.put(
            ActionResult(goal_id=goal.goal_id, status=status, reason=reason, message=message, stamp_ns=time.time_ns())  # type: ignore[arg-type]
        )
