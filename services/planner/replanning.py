"""Replanning: after a failed step, explain it, remember what it showed, and plan again or search."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from services.planner.clarification import Clarifier
from services.planner.executor_config import ExecutorConfig
from services.planner.explainer import Explainer, Failure
from services.planner.gripper import Gripper
from services.planner.inbox import Inbox
from services.planner.map_reader import MapReader
from services.planner.mapview import MapView, Point2
from services.planner.planning import TaskPlanner
from services.planner.ports import MapUnavailable
from services.planner.request import PlanRequest
from services.planner.rules import referents
from services.planner.search import looked_at, search_places, search_steps
from services.planner.task_memory import TaskMemory
from services.planner.tasks import TERMINAL, StepRecord, TaskBook, TaskRecord
from shared.messages import MapObject

POSE_FAILURES = frozenset({"no_path", "out_of_reach", "user_not_reachable"})  # the base pose was the problem
LOST_REASONS = frozenset({"target_vanished", "target_moved", "no_object_at_target"})  # the target is not there


class Replanner:
    """Plans a task again from the current map and robot state; blocks on the map and the planner backend."""

    def __init__(
        self,
        book: TaskBook,
        planner: TaskPlanner,
        explainer: Explainer,
        inbox: Inbox,
        gripper: Gripper,
        memory: TaskMemory,
        maps: MapReader,
        clarifier: Clarifier,
        config: ExecutorConfig,
        clock: Callable[[], int],
        landmarks: Mapping[str, MapObject],
    ) -> None:
        self.book = book
        self.planner = planner
        self.explainer = explainer
        self.inbox = inbox
        self.gripper = gripper
        self.memory = memory
        self.maps = maps
        self.clarifier = clarifier
        self.config = config
        self._clock = clock
        self.landmarks = landmarks

    def _robot_xy(self) -> Point2 | None:
        state = self.inbox.robot_state()
        return None if state is None else (state.T_map_base[3], state.T_map_base[7])

    def _held(self, view: MapView) -> str | None:
        return self.gripper.sync(view, self.inbox.robot_state())

    # ------------------------------------------------------------------ after a failure
    def replan(self, task_id: str, failure: Failure) -> bool:
        """Explain the failure and plan again from the current state; False when the task ended (or asks)."""
        task = self.book.get(task_id)
        if task is None:
            return False
        step = failure.step or next((s.to_step() for s in reversed(task.steps) if s.status == "failed"), None)
        failure = Failure(failure.reason, failure.message, step, failure.goal, failure.stamp_ns)
        try:
            view = self.maps.view()
        except MapUnavailable as e:
            end(self.book, task, f"{failure.reason}; and the map is unavailable: {e}")
            return False
        explanation = self.explainer.explain(failure, view, self.inbox.events(), self.inbox.robot_state())
        self.book.add_explanation(task_id, explanation)
        self._remember_failed_pose(task, failure)
        self._remember_absent(task, failure, view)
        if explanation.hint == "give_up":
            end(self.book, task, explanation.text)
            return False
        if task.replans >= self.config.max_replans:
            end(self.book, task, f"gave up after {self.config.max_replans} replans: {explanation.text}")
            return False
        if task.state != "replanning":
            task = self.book.transition(task_id, "replanning", f"replanning after {failure.reason}")
        held = self._held(view)
        feedback = tuple(f"{e.text} {e.suggestion}" for e in task.explanations)
        full = view
        view, prompt = self.believed(task_id, view)
        look = (
            frozenset(o for o in explanation.objects if o in view.objects)
            if explanation.hint == "look_again"
            else frozenset()
        )
        avoid = frozenset({step.target}) if explanation.hint == "other_support" and step is not None else frozenset()
        last = next((s.target for s in reversed(task.steps) if s.target in view.objects), None)
        lost = failure.reason in LOST_REASONS
        gone = self._lost(task, failure, full) if lost else None
        places = self._places_left(task, gone, full) if lost else []
        request = PlanRequest(
            instruction=task.instruction,
            view=view,
            holding=held,
            robot_xy=self._robot_xy(),
            last_object=last,
            feedback=feedback,
            look_again=look,
            avoid=avoid,
            map_prompt=prompt,
            tracked=tracked(task),
            new_since_ns=self.memory.started_map_ns.get(task_id) if lost else None,
            similar_colours=False,  # another colour is another object: the user is asked instead
        )
        outcome = self.planner.plan(request)
        if outcome.status == "failed" and places:
            self._start_search(task, gone, full, places)
            return True
        if outcome.status == "failed" and lost:
            self.clarifier.not_found(self.book.get(task_id) or task)
            return False
        if outcome.status == "ok" and outcome.plan is not None:
            self.book.add_plan(task_id, outcome.plan.steps)
            self.book.transition(task_id, "running", f"plan {task.plans + 1} after {failure.reason}")
            return True
        if outcome.status == "clarify":
            self.clarifier.ask(task_id, outcome.question or "")
            return False
        self.book.transition(task_id, "failed", outcome.error or "replanning failed", error=outcome.error)
        return False

    def refresh(self, task: TaskRecord) -> bool:
        """A queued plan made before another task ran (or before a restart) may assume a stale gripper or
        map: plan again from now. False when the task ended (failed or needs clarification) instead."""
        try:
            view = self.maps.view()
        except MapUnavailable as e:
            self.book.transition(task.id, "failed", f"the map is unavailable: {e}", error=str(e))
            return False
        request = PlanRequest(
            instruction=task.instruction,
            view=view,
            holding=self._held(view),
            robot_xy=self._robot_xy(),
            answers=tuple(task.answers),
            map_prompt=self.maps.prompt(),
        )
        outcome = self.planner.plan(request)
        if outcome.status == "ok" and outcome.plan is not None:
            if outcome.plan.steps != task.plan:
                self.book.add_plan(task.id, outcome.plan.steps)
            return True
        if outcome.status == "clarify":
            self.clarifier.ask(task.id, outcome.question or "")
            return False
        error = outcome.error or "replanning failed"
        self.book.transition(task.id, "failed", f"the situation changed while queued: {error}", error=error)
        return False

    def _remember_failed_pose(self, task: TaskRecord, failure: Failure) -> None:
        """After no_path / out_of_reach / user_not_reachable, the next approach to that target avoids the
        base pose that failed (the GOTO's goal, or the GOTO before the failed PICK, PLACE or HANDOVER)."""
        if failure.reason not in POSE_FAILURES or failure.step is None:
            return
        target = failure.step.target
        gotos = [s for s in task.steps if s.skill == "GOTO" and s.target == target and s.goal and s.goal.target]
        if gotos and gotos[-1].goal is not None and gotos[-1].goal.target is not None:
            t = gotos[-1].goal.target
            self.memory.avoid.setdefault(target, []).append((t.x, t.y))

    def _remember_absent(self, task: TaskRecord, failure: Failure, view: MapView) -> None:
        """A PICK that found nothing right after a LOOK_AT of the same object is the robot's own evidence
        that the object is not where the map still puts it (the map sheds a confirmed object only after
        several misses); so is one at an object the map itself marks missing, or a second empty grasp
        at it in this task. Until the map moves it or sees it again, replanning treats it as gone."""
        if failure.reason != "no_object_at_target" or failure.step is None or failure.step.skill != "PICK":
            return
        target = failure.step.target
        steps = task.current_steps()
        at = next((i for i, s in enumerate(steps) if s.status == "failed" and s.target == target), None)
        before = steps[at - 1] if at else None  # the step before the failed PICK in this plan
        looked = before is not None and before.skill == "LOOK_AT" and before.status == "succeeded"
        obj = view.objects.get(target)
        if obj is None:
            return
        missed = obj.state == "missing"
        twice = (
            sum(s.skill == "PICK" and s.target == target and s.reason == "no_object_at_target" for s in task.steps) >= 2
        )
        if not (looked or missed or twice):
            return
        why = "after a look" if looked else "and the map has missed it" if missed else "twice"
        self.memory.absent.setdefault(task.id, {})[obj.id] = (list(obj.position), obj.last_seen_ns)
        self.book.log(task.id, "log", f"{obj.id} was not there {why}: planning without it until the map "
                      "sees it again")  # fmt: skip

    def believed(self, task_id: str, view: MapView) -> tuple[MapView, str | None]:
        """The map as this task should plan on it: without the objects a grasp found absent (while the map
        has neither seen nor moved them since), and the mapstore's prompt text only when nothing was left
        out of it."""
        view, left_out = self.memory.without_absent(task_id, view, self.config.moved_tolerance_m)
        return view, None if left_out else self.maps.prompt()

    # ------------------------------------------------------------------------- search
    def _lost(self, task: TaskRecord, failure: Failure, view: MapView) -> MapObject | None:
        """The object the failed step lost, as the map has it now or as its last event had it."""
        lost_id = failure.step.target if failure.step is not None else tracked(task)
        last_known = (e.payload for e in reversed(self.inbox.events()) if isinstance(e.payload, MapObject))
        return view.objects.get(lost_id or "") or next((o for o in last_known if o.id == lost_id), None)

    def _places_left(self, task: TaskRecord, lost: MapObject | None, view: MapView) -> list[MapObject]:
        """Where a search for the lost target would look now, its last room first (services/planner/search.py):
        none once the task has made ``max_searches``. A later search leaves out the places an earlier one
        looked at, except the one nearest where the target was last believed: an earlier search ended there
        on a sighting that the approach or the grasp then lost."""
        if len(task.search_plans) >= self.config.max_searches:
            return []
        xy = (lost.position[0], lost.position[1]) if lost is not None else None
        places = self.search_places(view, xy, lost.room if lost is not None else None)
        looked = set(looked_at(task))
        if not looked:
            return places
        seen = [p for p in places if p.id in looked]
        again = min(seen, key=lambda p: math.dist(p.position, lost.position)).id if seen and lost else None
        return [p for p in places if p.id not in looked or p.id == again]

    def _start_search(self, task: TaskRecord, lost: MapObject | None, view: MapView, places: list[MapObject]) -> None:
        """``lost`` is gone and nothing in the map fits the instruction: look at ``places`` in order."""
        what = view.name(lost) if lost is not None else "target"
        again = " again" if task.search_plans else ""
        self.book.add_plan(task.id, search_steps(places), search=True)
        where = ", ".join(view.place_phrase(p.position, view.room_of(p)) for p in places)
        self.book.transition(task.id, "running", f"plan {task.plans + 1}: searching{again} for the {what} at {where}")

    def search_places(self, view: MapView, xy: Point2 | None, room: str | None) -> list[MapObject]:
        """The places a search looks at, in order, from ``xy`` in ``room`` (none with searching off)."""
        if self.config.search_places <= 0:
            return []
        return search_places(view, list(self.landmarks.values()), xy, room, self.config.search_places)

    def plan_if_found(self, task_id: str) -> bool:
        """During a search, after each look: plan the instruction again; a plan ends the search (True).
        Only an object of the instruction's own colour ends it: another colour is asked about at the end."""
        task = self.book.get(task_id)
        if task is None:
            return False
        try:
            view = self.maps.view()
        except MapUnavailable:
            return False
        held = self._held(view)
        view, prompt = self.believed(task_id, view)
        seen = candidates_key(task.instruction, view, held)
        if seen is not None:
            if self.memory.search_asked.get(task_id) == seen:
                return False  # nothing the instruction could name has changed since the last look planned
            self.memory.search_asked[task_id] = seen
        request = PlanRequest(
            instruction=task.instruction,
            view=view,
            holding=held,
            robot_xy=self._robot_xy(),
            answers=tuple(task.answers),
            map_prompt=prompt,
            tracked=tracked(task),
            new_since_ns=self.memory.started_map_ns.get(task_id),
            similar_colours=False,
        )
        outcome = self.planner.plan(request)
        if outcome.status != "ok" or outcome.plan is None:
            return False
        self.book.log(task_id, "log", "search: the map now holds a match; planning the task again")
        self.book.add_plan(task_id, outcome.plan.steps)
        return True

    def skip_place(self, task_id: str, step: StepRecord, reason: str) -> None:
        """One place of a search is out of reach (or gone from the map): its remaining steps are skipped."""

        def skip(t: TaskRecord) -> str:
            for s in t.current_steps():
                if s.target == step.target and s.status == "pending":
                    s.status = "skipped"
            return f"search: skipping {step.target} ({reason})"

        self.book.update(task_id, skip)


def end(book: TaskBook, task: TaskRecord, error: str) -> None:
    """Fail ``task`` with ``error`` unless it has already ended."""
    task = book.get(task.id) or task
    if task.state not in TERMINAL:
        book.transition(task.id, "failed", error, error=error)


def tracked(task: TaskRecord) -> str | None:
    """The object the task acts on: the target of its latest PICK step."""
    return next((s.target for s in reversed(task.steps) if s.skill == "PICK"), None)


def candidates_key(instruction: str, view: MapView, holding: str | None) -> frozenset[tuple[object, ...]] | None:
    """What a plan of ``instruction`` can depend on while a search runs: each object of a kind the
    instruction names, with its state, colour, room and support (and what the gripper holds). A search
    plans the instruction again after every look; when this is unchanged, the answer is too, and an LLM
    backend is not asked again for nothing. None when the rules grammar cannot parse the instruction
    (then every look plans)."""
    labels = {ref.label for readings in referents(instruction, view) for ref in readings if ref.kind == "object"}
    labels.discard(None)
    if not labels:
        return None
    out: set[tuple[object, ...]] = {("holding", holding)}
    for o in view.objects.values():
        if o.label in labels:
            support = view.support_of(o.id)
            where = tuple(round(v, 1) for v in o.position)  # "the cup near the sink" depends on it
            out.add((o.id, o.state, o.attributes.get("colour"), o.room, support.id if support else None, where))
    return frozenset(out)
