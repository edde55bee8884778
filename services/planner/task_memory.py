"""What the executor remembers about tasks between their steps: approaches, failed poses, absent objects."""

from __future__ import annotations

from dataclasses import dataclass, field

from services.planner.mapview import MapView, Point2
from services.planner.monitoring import displacement


@dataclass
class TaskMemory:
    """``approached`` and ``avoid`` hold for the task being run (cleared when the next one starts); the rest
    is kept per task id until the task can never run again (a task that asks a question keeps it)."""

    approached: dict[str, list[float]] = field(default_factory=dict)  # target id -> its position at the GOTO
    avoid: dict[str, list[Point2]] = field(default_factory=dict)  # target id -> base positions that failed for it
    started_map_ns: dict[str, int] = field(default_factory=dict)  # map time of a task's first step
    # task id -> object id -> (position, last_seen_ns) where a grasp found nothing
    absent: dict[str, dict[str, tuple[list[float], int]]] = field(default_factory=dict)
    # task id -> what the map said of the instruction's kinds of object when a search's look last planned
    search_asked: dict[str, frozenset[tuple[object, ...]]] = field(default_factory=dict)

    def new_run(self) -> None:
        self.approached.clear()
        self.avoid.clear()

    def forget(self, task_id: str) -> None:
        self.started_map_ns.pop(task_id, None)
        self.absent.pop(task_id, None)
        self.search_asked.pop(task_id, None)

    def without_absent(self, task_id: str, view: MapView, tolerance_m: float) -> tuple[MapView, bool]:
        """``view`` without the objects a grasp of this task found absent, while the map has neither seen
        them again nor moved them; and whether any was left out."""
        gone: set[str] = set()
        for oid, (position, seen_ns) in self.absent.get(task_id, {}).items():
            obj = view.objects.get(oid)
            if obj is not None and obj.last_seen_ns <= seen_ns and displacement(obj, position) <= tolerance_m:
                gone.add(oid)
        return (view.without(gone), True) if gone else (view, False)
