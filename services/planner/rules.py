"""The ``rules`` backend: common command forms parsed and grounded in the map, deterministically (pure)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from typing import Literal

from services.planner.grounding import (
    DETERMINERS,
    AmbiguityError,
    GroundingError,
    Referent,
    ground,
    ground_support,
    matches,
    no_match_message,
    not_in_map,
    parse_referent,
)
from services.planner.mapview import MapView, is_furniture
from services.planner.request import PlanRequest, Rejection
from services.planner.skills import USER, Plan, Step
from shared.messages import MapObject

ClauseKind = Literal["deliver", "place", "pick", "goto", "look", "handover", "put_down"]

_POLITE = re.compile(
    r"^(?:(?:hey|ok|okay|robot|please|kindly|now|and)[\s,]+|(?:could|can|would|will)\s+you\s+(?:please\s+)?)+"
)
_TRAILING = re.compile(r"\s+(?:please|now|thanks|thank you|right now|quickly)$")
_FILLER = re.compile(r"\s+(?:back|again|away|over)(?= (?:on|onto|in|into|to|inside|at)\b)")
_CLAUSE_SPLIT = re.compile(r"\s*(?:,\s*and then|,\s*then|\band then\b|\bthen\b|\band\b|,)\s*")
DEST_PREPS = ("to", "onto", "into", "on", "in", "inside", "at")
_PICK = r"(?:pick up|pick|grab|grasp|lift|collect|take|get)"
_DELIVER = r"(?:bring|fetch|get|give|hand|pass|take|carry)"
_PLACE = r"(?P<verb>put|place|set|move|take|bring|carry|drop|leave|return|stack|fetch)"
_GO = r"(?:go|move|navigate|drive|head|walk|come|return|travel)"
_LOOK = r"(?:look at|look for|find|locate|check on|check|inspect|search for|where is|where's|show me)"


@dataclass(frozen=True)
class Clause:
    """One imperative: what to do, with which object phrase and which destination phrase
    (for ``place``, ``obj`` holds the unsplit rest and ``dest`` the verb)."""

    kind: ClauseKind
    obj: str | None = None
    dest: str | None = None


def normalise(text: str) -> str:
    """Lower-case words separated by single spaces, commas kept, politeness stripped."""
    words = " ".join(re.sub(r"[^a-z0-9',\- ]+", " ", text.lower().replace("’", "'")).split())
    words = _FILLER.sub("", words.replace(" ,", ",").strip(" ,"))
    previous = None
    while previous != words:
        previous = words
        words = _POLITE.sub("", words)
        words = _TRAILING.sub("", words).strip(" ,")
    return words


def parse_command(text: str) -> list[Clause]:
    """Split an instruction into clauses; raises GroundingError when a clause fits no known form."""
    norm = normalise(text)
    if not norm:
        raise GroundingError("an empty instruction")
    clauses: list[Clause] = []
    for part in (normalise(p) for p in _CLAUSE_SPLIT.split(norm)):
        if not part:
            continue
        first = part.split()[0]
        if clauses and first in DETERMINERS and clauses[-1].kind in ("deliver", "pick", "look"):
            clauses.append(Clause(clauses[-1].kind, obj=part))  # "bring me the box and the apple"
            continue
        clauses.append(_parse_clause(part))
    return clauses


def _parse_clause(c: str) -> Clause:
    patterns: list[tuple[str, ClauseKind, str]] = [
        (rf"^{_GO} (?:back )?(?:to )?(?:me|here|us)$", "goto", "me"),
        (r"^come (?:back|over)$", "goto", "me"),
        (rf"^{_DELIVER} (?:me|us) (?P<obj>.+)$", "deliver", ""),
        (r"^(?:i need|i want|i'd like|i would like|can i have|could i have|may i have) (?P<obj>.+)$", "deliver", ""),
        (r"^(?:give|hand|pass) (?P<obj>.+?) (?:over|back)(?: to (?:me|us))?$", "deliver", ""),
        (rf"^{_DELIVER} (?P<obj>.+?) (?:to|for) (?:me|us)$", "deliver", ""),
        (rf"^{_DELIVER} (?P<obj>.+?) (?:back|over) here$", "deliver", ""),
        (r"^(?:put|set|place|drop|leave) (?P<obj>.+?) down$", "put_down", ""),
        (r"^(?:put|set|place|drop) down (?P<obj>.+)$", "put_down", ""),
        (r"^(?:hand over|handover|give it back|hand it back)$", "handover", ""),
        (rf"^{_LOOK} (?P<obj>.+)$", "look", ""),
        (rf"^{_GO} (?:back )?(?:to|into|towards|toward|over to) (?P<dest>.+)$", "goto", ""),
        (rf"^{_PLACE} (?P<rest>.+ (?:{'|'.join(DEST_PREPS)}) .+)$", "place", ""),
        (r"^(?:bring|fetch) (?P<obj>.+)$", "deliver", ""),
        (r"^pick (?P<obj>.+) up$", "pick", ""),
        (rf"^{_PICK} (?P<obj>.+?)(?: up)?$", "pick", ""),
    ]
    for pattern, kind, fixed in patterns:
        m = re.match(pattern, c)
        if m is None:
            continue
        groups = m.groupdict()
        if kind == "place":
            return Clause("place", obj=groups["rest"], dest=groups["verb"])  # split later, against the map
        if fixed == "me":
            return Clause("goto", dest="me")
        return Clause(kind, obj=groups.get("obj"), dest=groups.get("dest"))
    raise GroundingError(f"do not know how to {c!r} (try pick, bring, put … on …, go to, look at)")


def _place_splits(rest: str) -> list[tuple[str, str]]:
    """Candidate (object, destination) splits of "the cup on the table in the kitchen": "to" first."""
    words = rest.split()
    splits: list[tuple[int, str]] = [(i, w) for i, w in enumerate(words) if w in DEST_PREPS and 0 < i < len(words) - 1]
    ordered = sorted(splits, key=lambda s: s[1] not in ("to", "onto", "into"))  # stable: "to" splits first
    return [(" ".join(words[:i]), " ".join(words[i + 1 :])) for i, _ in ordered]


class _State:
    """Symbolic robot state while a plan is built: where the robot is, what it holds, what "it" is."""

    def __init__(self, request: PlanRequest) -> None:
        self.at: str | None = None  # unknown pose within the start room: the first GOTO always drives
        self.holding = request.holding
        self.last = request.last_object
        self.steps: list[Step] = []

    def goto(self, target: str) -> None:
        if self.at != target:
            self.steps.append(Step(skill="GOTO", target=target))
            self.at = target

    def add(self, step: Step) -> None:
        self.steps.append(step)


class RulesBackend:
    """Deterministic offline planner; retries cannot change its answer, so it raises instead."""

    name = "rules"

    def propose(self, request: PlanRequest, rejections: list[Rejection]) -> Plan:
        """A plan for the instruction; raises GroundingError (no match) or AmbiguityError (ask which)."""
        view = request.view
        state = _State(request)
        for clause in parse_command(request.instruction):
            self._apply(clause, state, request, view)
        if not state.steps:
            raise GroundingError(f"{request.instruction!r} asks for nothing to do: the robot is already there")
        return Plan(steps=state.steps, reasoning=f"rules: {len(state.steps)} steps")

    def _apply(self, clause: Clause, state: _State, request: PlanRequest, view: MapView) -> None:
        if clause.kind == "goto":
            self._goto(clause.dest or "", state, request, view)
        elif clause.kind == "look":
            obj = self._object(clause.obj or "", state, request, view, allow_furniture=True)
            state.goto(obj)
            state.add(Step(skill="LOOK_AT", target=obj))
        elif clause.kind == "pick":
            self._pick(self._object(clause.obj or "", state, request, view), state, view)
        elif clause.kind == "deliver":
            obj = self._object(clause.obj or "", state, request, view)
            self._pick(obj, state, view)
            state.goto(USER)
            state.add(Step(skill="HANDOVER", target=USER, object=obj))
            state.holding = None
        elif clause.kind == "handover":
            if state.holding is None:
                raise GroundingError("nothing to hand over: the gripper is empty")
            state.goto(USER)
            state.add(Step(skill="HANDOVER", target=USER, object=state.holding))
            state.holding = None
        elif clause.kind == "put_down":
            obj = self._object(clause.obj or "", state, request, view)
            self._pick(obj, state, view)
            support = self._nearest_support(obj, request, view)
            self._place(obj, support, state)
        else:
            self._place_clause(clause.obj or "", clause.dest or "put", state, request, view)

    # ------------------------------------------------------------------------- pieces
    def _goto(self, dest: str, state: _State, request: PlanRequest, view: MapView) -> None:
        ref = parse_referent(dest, view)
        if ref.kind == "user":
            state.goto(USER)
        elif ref.kind == "room" and ref.room is not None:
            state.goto(ref.room)
        else:
            state.goto(self._resolve(ref, state, request, view, allow_furniture=True))

    def _object(
        self, phrase: str, state: _State, request: PlanRequest, view: MapView, allow_furniture: bool = False
    ) -> str:
        return self._resolve(parse_referent(phrase, view), state, request, view, allow_furniture)

    def _resolve(self, ref: Referent, state: _State, request: PlanRequest, view: MapView, allow_furniture: bool) -> str:
        if ref.kind == "it":
            it = state.holding or state.last
            if it is None or it not in view.objects:
                raise GroundingError(f"cannot tell what {ref.text!r} refers to: nothing was named before")
            return it
        if ref.kind != "object":
            raise GroundingError(f"{ref.text!r} is not an object to act on")
        held = state.holding
        if held is not None and held in view.objects and _fits(ref, held, view):
            return held  # "bring me the cup" while holding a cup means that cup
        tracked = request.tracked
        if (
            tracked in view.objects
            and view.objects[tracked].state != "missing"
            and view.objects[tracked].label == ref.label
        ):
            obj = view.objects[tracked]  # the object this task acts on, wherever it is now
        else:
            obj = self._ground(ref, request, view)
        if is_furniture(obj) and not allow_furniture:
            raise GroundingError(f"{view.describe(obj.id)} is furniture; the robot cannot carry it")
        state.last = obj.id
        return obj.id

    def _ground(self, ref: Referent, request: PlanRequest, view: MapView) -> MapObject:
        try:
            obj = ground(ref, view, request.robot_xy, request.answers)
            if request.similar_colours or _colour_fits(ref, obj):
                return obj
            raise not_in_map(f"{no_match_message(ref, view)} in exactly that colour", ref)
        except AmbiguityError:
            raise
        except GroundingError:
            since = request.new_since_ns
            if since is None or (ref.room is None and ref.support is None and ref.near is None):
                raise
        # The object left the place the instruction names: one of its kind that the map first saw after
        # that may be it (one it knew before is another object), nearest first.
        # (matched among the new ones alone: a known one of the exact colour elsewhere, another object, does
        # not hide a new one of a similar colour)
        anywhere = replace(ref, room=None, support=None, near=None)
        known = {o.id for o in view.objects.values() if o.state == "missing" or o.first_seen_ns < since}
        new = matches(anywhere, view.without(known))
        if not request.similar_colours:
            new = [o for o in new if _colour_fits(ref, o)]
        if not new:
            raise GroundingError(f"{no_match_message(ref, view)}, and no such object has appeared since it was lost")
        xy = request.robot_xy
        return min(new, key=lambda o: (0.0 if xy is None else math.dist(o.position[:2], xy), o.id))

    def _pick(self, obj: str, state: _State, view: MapView) -> None:
        if state.holding == obj:
            return
        if state.holding is not None:
            raise GroundingError(
                f"the gripper already holds {view.describe(state.holding)}; put it down or hand it over first"
            )
        state.goto(obj)
        state.add(Step(skill="PICK", target=obj))
        state.holding = obj
        state.last = obj

    def _place(self, obj: str, support: str, state: _State) -> None:
        state.goto(support)
        state.add(Step(skill="PLACE", target=support, object=obj))
        state.holding = None
        state.last = obj

    def _place_clause(self, rest: str, verb: str, state: _State, request: PlanRequest, view: MapView) -> None:
        """ "put X on Y": try each split of the rest, "to" first; "bring X on the table" may mean X alone."""
        first_error: GroundingError | None = None
        ambiguous: AmbiguityError | None = None
        for obj_phrase, dest_phrase in _place_splits(rest):
            try:
                dest_ref = parse_referent(dest_phrase, view)
                if dest_ref.kind == "user":
                    obj = self._object(obj_phrase, state, request, view)
                    self._pick(obj, state, view)
                    state.goto(USER)
                    state.add(Step(skill="HANDOVER", target=USER, object=obj))
                    state.holding = None
                    return
                obj = self._object(obj_phrase, state, request, view)
                support = ground_support(dest_ref, view, request.robot_xy, request.avoid, request.answers).id
            except AmbiguityError as e:
                ambiguous = ambiguous or e
                continue
            except GroundingError as e:
                first_error = first_error or e
                continue
            self._pick(obj, state, view)
            self._place(obj, support, state)
            return
        if verb in ("bring", "fetch", "take", "carry"):
            try:
                whole = self._object(rest, state, request, view)
            except GroundingError as e:
                first_error = first_error or e
            else:
                self._pick(whole, state, view)
                if verb != "take":
                    state.goto(USER)
                    state.add(Step(skill="HANDOVER", target=USER, object=whole))
                    state.holding = None
                return
        raise ambiguous or first_error or GroundingError(f"cannot tell what to put where in {rest!r}")

    def _nearest_support(self, obj: str, request: PlanRequest, view: MapView) -> str:
        xy = request.robot_xy or (view.objects[obj].position[0], view.objects[obj].position[1])
        room = view.room_at(xy)
        usable = [f for f in view.furniture() if f.id not in request.avoid]
        candidates = [f for f in usable if room is None or view.room_of(f) == room] or usable
        if not candidates:
            raise GroundingError("no furniture in the map to put it down on")
        return min(candidates, key=lambda f: (math.dist(f.position[:2], xy), f.id)).id


def _fits(ref: Referent, obj_id: str, view: MapView) -> bool:
    obj = view.objects[obj_id]
    return obj.label == ref.label and (ref.colour is None or obj.attributes.get("colour") == ref.colour)


def referents(instruction: str, view: MapView) -> list[list[Referent]]:
    """The object phrases of an instruction the rules grammar can parse, each as its alternative
    readings ("put the cup on the table on the desk" splits two ways); empty when it cannot parse."""
    try:
        clauses = parse_command(instruction)
    except GroundingError:
        return []
    out: list[list[Referent]] = []
    for clause in clauses:
        if clause.kind == "place":
            phrases = [s[0] for s in _place_splits(clause.obj or "")]
            if clause.dest in ("bring", "fetch", "take", "carry"):
                phrases.append(clause.obj or "")
        else:
            phrases = [clause.obj or ""]
        readings: list[Referent] = []
        for phrase in phrases:
            try:
                ref = parse_referent(phrase, view) if phrase else None
            except GroundingError:
                continue
            if ref is not None and ref.kind == "object":
                readings.append(ref)
        if readings:
            out.append(readings)
    return out


def _colour_fits(ref: Referent, obj: MapObject) -> bool:
    """The object reads the referent's colour exactly (or the referent names none)."""
    return ref.colour is None or obj.attributes.get("colour") == ref.colour
