"""Clarification: when the target is not found, the task asks the user, naming what it saw instead; never a grasp."""

from __future__ import annotations

from collections.abc import Callable

from services.planner.executor_config import ExecutorConfig
from services.planner.explainer import Explanation
from services.planner.gripper import Gripper
from services.planner.grounding import Referent
from services.planner.inbox import Inbox
from services.planner.map_reader import MapReader
from services.planner.mapview import MapView, is_furniture
from services.planner.ports import MapUnavailable
from services.planner.rules import referents
from services.planner.search import looked_at
from services.planner.task_memory import TaskMemory
from services.planner.tasks import TaskBook, TaskRecord
from shared.messages import MapObject


def target_referent(instruction: str, view: MapView) -> Referent | None:
    """The object the instruction asks for (its first object phrase, first reading), or None."""
    readings = referents(instruction, view)
    ref = readings[0][0] if readings and readings[0] else None
    return ref if ref is not None and ref.kind == "object" and ref.label is not None else None


def candidates(view: MapView, ref: Referent, since_ns: int | None, held: str | None, limit: int) -> list[MapObject]:
    """Objects the user may have meant when none fits ``ref``: of its class in another colour (anywhere: it
    may have been moved), or in its colour under another class, first seen since the task began
    (``since_ns``) or in the instruction's room (the detector keeps colour and confuses shape). Not
    furniture, not held, not marked missing. Those first seen during the task first, then those in the
    instruction's room, then the newest; at most ``limit``."""
    if limit <= 0:
        return []
    since = since_ns if since_ns is not None else view.now_ns + 1

    def fits(o: MapObject) -> bool:
        if o.label == ref.label:
            return True
        coloured = ref.colour is not None and o.attributes.get("colour") == ref.colour
        return coloured and (o.first_seen_ns >= since or (ref.room is not None and o.room == ref.room))

    found = [
        o
        for o in view.objects.values()
        if not is_furniture(o) and o.id != held and o.state not in ("held", "missing") and fits(o)
    ]
    found.sort(key=lambda o: (o.first_seen_ns < since, o.room != ref.room, -o.first_seen_ns, o.id))
    return found[:limit]


def question(what: str, looked: int, described: list[str]) -> str:
    """What the robot asks: "I did not find the blue bottle; I looked in 2 places. I found a blue mug on the
    kitchen counter and a purple bottle in the living room; which one?" (``looked``: places searched;
    ``described``: the candidates as MapView.describe names them)."""
    where = f"; I looked in {looked} place{'s' if looked != 1 else ''}" if looked else ""
    if not described:
        return f"I did not find the {what}{where}. Where is it now?"
    phrases = [_indefinite(d) for d in described]
    listed = phrases[0] if len(phrases) == 1 else f"{', '.join(phrases[:-1])} and {phrases[-1]}"
    return f"I did not find the {what}{where}. I found {listed}; which one?"


def _indefinite(described: str) -> str:
    """ "the blue mug on ..." -> "a blue mug on ..." (an "orange ..." -> "an orange ...")."""
    rest = described.removeprefix("the ")
    return f"{'an' if rest[:1] in 'aeiou' else 'a'} {rest}"


class Clarifier:
    """Ends a task's run by asking the user; the task waits in ``needs_clarification`` for the answer."""

    def __init__(
        self,
        book: TaskBook,
        inbox: Inbox,
        gripper: Gripper,
        memory: TaskMemory,
        maps: MapReader,
        config: ExecutorConfig,
        clock: Callable[[], int],
    ) -> None:
        self.book = book
        self.inbox = inbox
        self.gripper = gripper
        self.memory = memory
        self.maps = maps
        self.config = config
        self._clock = clock

    def ask(self, task_id: str, text: str) -> None:
        """Put ``text`` to the user (a planner's "which one?")."""
        self.book.transition(task_id, "needs_clarification", text, question=text)

    def not_found(self, task: TaskRecord) -> None:
        """The searches (if any) found nothing the instruction names: explain where the task looked and ask
        the user, offering what the map holds that may be it (``ask_candidates`` at most)."""
        looked = looked_at(task)
        try:
            view: MapView | None = self.maps.view()
        except MapUnavailable:
            view = None
        ref = None if view is None else target_referent(task.instruction, view)
        seen: list[MapObject] = []
        if view is not None and ref is not None:
            view, _ = self.memory.without_absent(task.id, view, self.config.moved_tolerance_m)
            held = self.gripper.sync(view, self.inbox.robot_state())
            seen = candidates(view, ref, self.memory.started_map_ns.get(task.id), held, self.config.ask_candidates)
        what = ref.phrase() if ref is not None else "object"
        when = "it was not in the map when the task was given" if task.plans == 1 else "after it left the map"
        text = f"Looked for the {what} at {len(looked)} places ({', '.join(looked)}) {when}; no object fits."
        if view is not None and seen:
            text += f" The map holds instead: {'; '.join(f'{view.describe(o.id)} ({o.id})' for o in seen)}."
        described = [view.describe(o.id) for o in seen] if view is not None else []
        asked = question(what, len(looked), described)
        explanation = Explanation(
            reason="not_found",
            text=text,
            suggestion="Ask the user which one it is, or where it is now.",
            hint="ask",
            objects=[o.id for o in seen],
            stamp_ns=self._clock(),
        )
        self.book.add_explanation(task.id, explanation)
        self.ask(task.id, asked)
