"""What the gripper holds, as the executor knows it: its own steps' effects, corrected by the robot's state."""

from __future__ import annotations

import math

from services.planner.inbox import Inbox
from services.planner.mapview import MapView
from shared.messages import RobotState

HELD_NEAR_M = 1.5  # an object of the held label this close to the base is taken to be the held one


class Gripper:
    """The map id of the held object. Read by the worker and the HTTP thread, under the inbox's lock."""

    def __init__(self, inbox: Inbox) -> None:
        self._inbox = inbox
        self._held: str | None = None  # map id of the object in the gripper, as last known
        self._held_seq = -1  # the inbox's state_seq when _held was last set by a step's effect

    def set(self, object_id: str | None) -> None:
        """A step's effect: PICK took ``object_id``, PLACE or HANDOVER (None) let it go."""
        with self._inbox.cond:
            self._held, self._held_seq = object_id, self._inbox.state_seq

    def sync(self, view: MapView, state: RobotState | None) -> str | None:
        """The held object's map id. The executor's own record stands until a RobotState received after it
        disagrees; otherwise the map's held object with the state's label."""
        with self._inbox.cond:
            fresh = state is not None and self._inbox.state_seq > self._held_seq
            if state is not None and fresh and state.holding is None:
                self._held = None
                return None
            mine = view.objects.get(self._held) if self._held else None
            if mine is not None and (not fresh or state is None or mine.label == state.holding):
                return self._held
            if not fresh and self._held_seq >= 0:
                return self._held  # our own effect, not yet contradicted (e.g. None after a handover)
            held = [o.id for o in view.objects.values() if o.state == "held"]
            if state is not None and state.holding:
                same = [h for h in held if view.objects[h].label == state.holding]
                if not same:  # the map has not marked it held: the one of that label nearest the gripper
                    x, y = state.T_map_base[3], state.T_map_base[7]
                    near = [o for o in view.objects.values() if o.label == state.holding]
                    near = [o for o in near if math.hypot(o.position[0] - x, o.position[1] - y) < HELD_NEAR_M]
                    same = (
                        [min(near, key=lambda o: math.hypot(o.position[0] - x, o.position[1] - y)).id] if near else []
                    )
                self._held = same[0] if same else None
            else:
                self._held = held[0] if held else None
            return self._held
