"""What a task-planner backend is asked (instruction, map, robot situation) and how it can fail (pure)."""

from __future__ import annotations

from dataclasses import dataclass, field

from services.planner.mapview import MapView, Point2


@dataclass(frozen=True)
class PlanRequest:
    """One planning call. ``holding`` is the map id of the object in the gripper; ``feedback`` holds
    the explainer's explanations and suggestions from earlier failures of the same task, oldest first."""

    instruction: str
    view: MapView
    holding: str | None = None
    robot_xy: Point2 | None = None  # map frame, metres
    last_object: str | None = None  # what "it" refers to from an earlier step or task
    feedback: tuple[str, ...] = ()
    look_again: frozenset[str] = field(default_factory=frozenset)  # ids to LOOK_AT before acting on them
    avoid: frozenset[str] = field(default_factory=frozenset)  # supports not to choose again (they failed)
    answers: tuple[str, ...] = ()  # the user's replies to the task's clarification questions, oldest first
    map_prompt: str | None = None  # the mapstore's own prompt text (GET /map?format=prompt), when it has one
    # When replanning: the object the task was acting on (the same physical object even after it moved,
    # so "the blue bottle from the kitchen" stays that bottle, even if its colour reads differently now);
    # and, once it left its place, the map time from which a newly seen object of its kind may be it
    # (the place in the instruction, "from the kitchen", is then dropped for such objects only).
    tracked: str | None = None
    new_since_ns: int | None = None
    # Whether an object of a similar colour (grounding.SIMILAR_COLOURS: a red cup read pink) may stand in
    # for the instruction's, when none of the exact colour fits. A search for a lost object first asks
    # for the exact colour: another cup of a similar colour is more often another cup.
    similar_colours: bool = True
    # The object the user picked from the candidates the task's question named after a fruitless search: it
    # stands for the instruction's object phrase that nothing in the map fits.
    chosen: str | None = None

    @property
    def start_room(self) -> str | None:
        return None if self.robot_xy is None else self.view.room_at(self.robot_xy)


class BackendError(RuntimeError):
    """The backend could not be asked (unreachable, refused, timed out after its retries)."""


class BackendOutputError(ValueError):
    """The backend answered with something that is not a plan; ``raw`` is what it said."""

    def __init__(self, message: str, raw: str) -> None:
        super().__init__(message)
        self.raw = raw


@dataclass(frozen=True)
class Rejection:
    """A previous attempt and why it was refused, fed back to the backend."""

    raw: str
    problems: tuple[str, ...]
