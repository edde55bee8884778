"""Search for an object that left the map: where to look, nearest plausible place first (pure).

When a task's target vanished (or was not where the map said) and no object in the map fits the
instruction any more, the executor runs a *search plan*: GOTO + LOOK_AT of the support surfaces
(tables, counters, shelves, desks, cabinets: the world file's when the planner has one, else the
map's), those of the room the object was last believed in first, then the other rooms, each group
nearest first. After every LOOK_AT it tries to plan the instruction again; the search ends as soon
as the map holds a matching object, or when every place has been looked at (the task then fails and
says where it looked).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

from services.planner.mapview import MapView, Point2
from services.planner.skills import Step
from shared.messages import MapObject

SEARCHED_LABELS = frozenset({"table", "counter", "shelf", "desk", "cabinet"})  # where people put things


def search_places(
    view: MapView,
    landmarks: Sequence[MapObject],
    last_xy: Point2 | None,
    last_room: str | None,
    limit: int,
) -> list[MapObject]:
    """Up to ``limit`` support surfaces to look at, ``last_room`` first: the known ``landmarks``
    (furniture of the world file, when the planner has one), else the map's own furniture (a weak
    detector's furniture includes shelves that are not there, and each would cost a look)."""
    if any(lm.label in SEARCHED_LABELS for lm in landmarks):
        places = [lm for lm in landmarks if lm.label in SEARCHED_LABELS]
    else:
        places = [f for f in view.furniture() if f.label in SEARCHED_LABELS]
    origin = last_xy

    def order(f: MapObject) -> tuple[int, float, str]:
        other_room = 0 if last_room is not None and view.room_of(f) == last_room else 1
        dist = 0.0 if origin is None else math.dist(f.position[:2], origin)
        return other_room, dist, f.id

    return sorted(places, key=order)[:limit]


def search_steps(places: Iterable[MapObject]) -> list[Step]:
    """GOTO + LOOK_AT for each place, in order."""
    steps: list[Step] = []
    for f in places:
        steps += [Step(skill="GOTO", target=f.id), Step(skill="LOOK_AT", target=f.id)]
    return steps
