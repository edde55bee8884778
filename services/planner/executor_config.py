"""Bounds on task execution (seconds, metres), shared by the executor's parts."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ExecutorConfig:
    """Bounds on execution (seconds, metres)."""

    max_replans: int = 3
    moved_tolerance_m: float = 0.10
    result_grace_s: float = 10.0
    reconcile_s: float = 5.0  # after a restart, how long to wait for the robot to say where it is
    look_settle_s: float = 2.0  # after LOOK_AT, the longest wait for the map to see what the camera sees
    look_frames: int = 3  # ... which ends once this many Detections arrived after the look (0: wait the full time)
    history_len: int = 2000  # map events kept for the explainer
    search_places: int = 60  # looks a search for a lost target makes at most (0: never search)
    # searches a task makes at most: a later one looks where the earlier ones did not, and again where the
    # target was last believed (a search that ended on a candidate the grasp then found absent)
    max_searches: int = 2
    # objects the question after a fruitless search offers the user at most (services/planner/clarification.py;
    # 0: it asks where the object is, naming none)
    ask_candidates: int = 2
    # after each look of a search, a second view with the head turned this much (left, down; 0, 0: none)
    glance_deg: tuple[float, float] = (8.0, 6.0)
    camera_height_m: float = 1.4  # the robot's camera above the floor (the glance's tilt is about it)
    map_wait_s: float = 30.0  # how long a step waits for an unreachable map (a mapstore restarting) before failing
