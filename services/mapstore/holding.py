"""The gripper's object: a newly held label becomes that object ``held``; released, it is placed at the gripper."""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray

from services.mapstore.events import Publisher
from services.mapstore.identity import Identity
from services.mapstore.tracks import Track, TrackTable
from shared.geometry import pose_from_list
from shared.messages import MapEvent, RobotState

F64 = NDArray[np.float64]
log = logging.getLogger(__name__)


class Holding:
    """Follows RobotState's ``holding``: ``label`` is what the robot last said it holds, the table's
    ``held_key`` the track it holds."""

    def __init__(self, table: TrackTable, publisher: Publisher, identity: Identity) -> None:
        self.settings = table.settings
        self.table = table
        self.publisher = publisher
        self.identity = identity
        self.label: str | None = None

    def apply(self, state: RobotState) -> list[MapEvent]:
        """Fold one RobotState in; returns the object events it produced."""
        s = self.settings
        now = state.stamp_ns
        T = pose_from_list(state.T_map_base)
        gripper = T[:3, :3] @ np.asarray(s.gripper_offset_base_m) + T[:3, 3]
        events: list[MapEvent] = []
        held = self.table.held()
        if state.holding != self.label:
            if held is not None:
                self.table.move(held, gripper)
                held.state = "present"
                held.logodds = s.logodds_max
                held.last_seen_ns = now
                self.table.bank.reset(held.slot, gripper, np.full(3, s.place_sigma_m))
                from_pos, from_room = held.held_from, held.held_from_room
                held.held_from = held.held_from_room = None
                events += self.publisher.publish(
                    held, now, kind="object_moved", from_position=from_pos, from_room=from_room
                )
                log.info("%s placed at %s", held.id, np.round(gripper, 3).tolist())
            self.table.held_key = None
            self.label = state.holding
            if state.holding is not None:
                pick = self._pick_candidate(state.holding, gripper)
                if pick is None:
                    log.warning("robot holds a %s the map has no object for near the gripper", state.holding)
                else:
                    self.table.held_key = pick.key
                    if pick.published is not None:
                        pick.held_from = list(pick.published.position)
                        pick.held_from_room = pick.published.room
                    pick.state = "held"
                    self.identity.left_its_place(pick)
                    self.table.move(pick, gripper)
                    pick.last_seen_ns = now
                    events += self.publisher.publish(pick, now, kind="object_updated")
        elif held is not None:
            self.table.move(held, gripper)
            pub = held.published
            if pub is None or np.linalg.norm(gripper - np.asarray(pub.position)) >= s.held_publish_min_move_m:
                events += self.publisher.publish(held, now, kind="object_updated")
        return events

    def _pick_candidate(self, label: str, gripper: F64) -> Track | None:
        """The nearest confirmed, not held object of ``label`` within ``grasp_radius_m`` of the gripper."""
        best: Track | None = None
        best_d = self.settings.grasp_radius_m
        for t in self.table.tracks.values():
            if t.id is None or t.label != label or t.state == "held":
                continue
            d = float(np.linalg.norm(self.table.mean(t) - gripper))
            if d <= best_d:
                best, best_d = t, d
        return best
