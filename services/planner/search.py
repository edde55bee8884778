"""Search for an object that left the map: where to look, in what order (pure).

When a task's target vanished (or was not where the map said) and no object in the map fits the
instruction any more, the executor runs a *search plan*: GOTO + LOOK_AT of the surfaces people put
things on (tables, counters, shelves, desks, cabinets, and chairs, sofas and beds: the world file's
furniture when the planner has one, else the map's). The room the object was last believed in
comes first; from there the tour goes to the nearest place not yet visited, finishing a room before
it leaves it. After every LOOK_AT the executor tries to plan the instruction again; the search ends
as soon as the map holds a matching object, or when every place has been looked at (the task then asks
the user, naming what it saw instead: services/planner/clarification.py). When the object it ended on is
lost again, the executor may search once more, leaving out the places already looked at
(services/planner/replanning.py, ``max_searches``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

from services.planner.mapview import MapView, Point2
from services.planner.skills import Step
from services.planner.tasks import TaskRecord
from shared.messages import MapObject

# where people put things down: the work surfaces first in a tie, but a cup left on a chair counts too
SEARCHED_LABELS = frozenset({"table", "counter", "shelf", "desk", "cabinet", "chair", "sofa", "bed"})
ROOM_CHANGE_M = 3.0  # a place in another room counts this much farther: a room is finished before the next


def search_places(
    view: MapView,
    landmarks: Sequence[MapObject],
    last_xy: Point2 | None,
    last_room: str | None,
    limit: int,
) -> list[MapObject]:
    """Up to ``limit`` surfaces to look at, in visiting order: ``last_room``'s first, then a
    nearest-next tour from ``last_xy``. The known ``landmarks`` (furniture of the world file, when the
    planner has one) are used, else the map's own furniture (a weak detector's furniture includes
    shelves that are not there, and each would cost a look)."""
    if any(lm.label in SEARCHED_LABELS for lm in landmarks):
        places = [lm for lm in landmarks if lm.label in SEARCHED_LABELS]
    else:
        places = [f for f in view.furniture() if f.label in SEARCHED_LABELS]
    places.sort(key=lambda f: f.id)  # ties break the same way every time
    rooms = {f.id: view.room_of(f) for f in places}
    first = [f for f in places if last_room is not None and rooms[f.id] == last_room]
    rest = [f for f in places if last_room is None or rooms[f.id] != last_room]
    tour = _nearest_next(first, last_xy, last_room, rooms)
    here = (tour[-1].position[0], tour[-1].position[1]) if tour else last_xy
    tour += _nearest_next(rest, here, rooms[tour[-1].id] if tour else last_room, rooms)
    return tour[:limit]


def _nearest_next(
    places: list[MapObject], start: Point2 | None, room: str | None, rooms: dict[str, str | None]
) -> list[MapObject]:
    """Greedy tour: from ``start`` (in ``room``), always the nearest remaining place, another room
    (``rooms``: place id -> room) counting ``ROOM_CHANGE_M`` farther. Without a start, the first
    place (by id) begins the tour."""
    left = list(places)
    tour: list[MapObject] = []
    while left:
        if start is None:
            nxt = left[0]
        else:
            costs = [_cost(f, start, room, rooms) for f in left]
            nxt = left[costs.index(min(costs))]
        left.remove(nxt)
        tour.append(nxt)
        start, room = (nxt.position[0], nxt.position[1]), rooms[nxt.id]
    return tour


def _cost(place: MapObject, here: Point2, room: str | None, rooms: dict[str, str | None]) -> float:
    other = 0.0 if room is None or rooms[place.id] == room else ROOM_CHANGE_M
    return math.dist(place.position[:2], here) + other


def search_steps(places: Iterable[MapObject]) -> list[Step]:
    """GOTO + LOOK_AT for each place, in order; only the LOOK_AT for another look at the same footprint
    (a shelf's higher boards: services/planner/worldmap.py's landmarks)."""
    steps: list[Step] = []
    here: list[float] | None = None
    for f in places:
        if f.position[:2] != here:
            steps.append(Step(skill="GOTO", target=f.id))
        steps.append(Step(skill="LOOK_AT", target=f.id))
        here = f.position[:2]
    return steps


def looked_at(task: TaskRecord) -> list[str]:
    """The places the task's searches have looked at, in order, each once."""
    steps = [s for s in task.steps if s.plan in task.search_plans and s.skill == "LOOK_AT" and s.status == "succeeded"]
    return list(dict.fromkeys(s.target for s in steps))
