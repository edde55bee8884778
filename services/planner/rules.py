"""The ``rules`` backend: an instruction read into clauses, each grounded in the map, deterministically (pure)."""

from __future__ import annotations

import math
from dataclasses import replace

from services.planner.clauses import BARE, Clause, is_beside, parse_clause, parse_command, place_splits, undoable
from services.planner.grounding import (
    AmbiguityError,
    GroundingError,
    Referent,
    SubstituteOffer,
    accepted,
    ground,
    ground_many,
    ground_support,
    matches,
    nearest,
    no_match_message,
    parse_referent,
)
from services.planner.language import read
from services.planner.mapview import MapView, is_furniture
from services.planner.phrasing import cannot_carry, listed
from services.planner.request import PlanRequest, Rejection
from services.planner.skills import USER, Plan, Step
from shared.messages import MapObject
from shared.vocabulary import Synonyms

# The verb an offer asks with, per clause kind ("Shall I bring that one?").
ACTS = {"deliver": "bring", "pick": "take", "place": "take", "put_down": "take", "look": "look at", "goto": "go to"}
USES_IT = ("deliver", "pick", "place", "put_down", "handover")
PLURAL_PRONOUNS = {"them", "they", "those", "these"}
WHOLE_FIRST = {"get", "fetch", "retrieve"}  # verbs whose "X in/on Y" names X where it is, before a destination
WHOLE_AFTER = {"bring", "take", "carry", "want"}  # ... and verbs whose "X on Y" may name X alone, after one

__all__ = ["Clause", "RulesBackend", "parse_clause", "parse_command", "referents"]


class _State:
    """Symbolic robot state while a plan is built: where the robot is, what it holds, what "it" is,
    and what the reply should say (skipped clauses, words it could not place)."""

    def __init__(self, request: PlanRequest) -> None:
        self.at: str | None = None  # unknown pose within the start room: the first GOTO always drives
        self.holding = request.holding
        self.last = request.last_object
        self.placed: dict[str, str] = {}  # object -> the support this plan puts it on
        self.last_place: str | None = None  # what "there" means
        self.group: list[str] = []  # what "them" refers to
        self.steps: list[Step] = []
        self.notes: list[str] = []

    def goto(self, target: str) -> None:
        if self.at != target:
            self.steps.append(Step(skill="GOTO", target=target))
            self.at = target

    def add(self, step: Step) -> None:
        self.steps.append(step)

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)


class RulesBackend:
    """Deterministic offline planner; retries cannot change its answer, so it raises instead.
    ``synonyms``: a deployment's names for its labels (default: the view's, shared/synonyms.toml)."""

    name = "rules"

    def __init__(self, synonyms: Synonyms | None = None) -> None:
        self.synonyms = synonyms

    def propose(self, request: PlanRequest, rejections: list[Rejection]) -> Plan:
        """A plan for the instruction; raises GroundingError (no match), AmbiguityError (ask which) or
        SubstituteOffer (ask whether what comes close will do). ``reasoning`` says what was skipped."""
        view = request.view if self.synonyms is None else request.view.using(self.synonyms)
        state = _State(request)
        clauses = parse_command(request.instruction, view)
        if all(c.kind == "skip" for c in clauses):
            raise GroundingError(f"do not know how to {clauses[0].obj!r} (try pick, bring, put … on …, go to, look at)")
        for i, clause in enumerate(clauses):
            if clause.kind == "skip":
                why = "no skill of the robot does that" if undoable(clause) else "I don't know how to do that"
                state.note(f"skipped {clause.obj!r}: {why}")
                continue
            then = clauses[i + 1] if i + 1 < len(clauses) else None
            self._apply(clause, state, request, view, then)
        bare = [c for c in clauses if c.kind == "mention" and c.dest == BARE]
        if not state.steps and bare and state.last is not None:
            self._apply(Clause("deliver", obj="it"), state, request, view, None)  # "the red cup, please."
        if not state.steps:
            raise GroundingError(f"{request.instruction!r} asks for nothing to do: the robot is already there")
        corrected = read(request.instruction, view).corrected
        state.notes.extend(f"read {typed!r} as {word!r}" for typed, word in corrected)
        reasoning = f"rules: {len(state.steps)} steps" + "".join(f"; {n}" for n in state.notes)
        return Plan(steps=state.steps, reasoning=reasoning)

    def _apply(self, clause: Clause, state: _State, request: PlanRequest, view: MapView, then: Clause | None) -> None:
        act = ACTS.get(clause.kind, "use")
        if clause.kind == "goto":
            self._goto(clause.dest or "", state, request, view)
        elif clause.kind == "mention":
            for obj in self._objects(clause.obj or "", state, request, view, act, allow_furniture=True):
                state.last = obj
        elif clause.kind == "look":
            objs = self._objects(clause.obj or "", state, request, view, act, allow_furniture=True)
            if then is not None and then.kind in USES_IT and _pronoun(then):
                return  # "find the cup and bring it to me": the next clause goes to it and takes it
            for obj in objs:
                state.goto(obj)
                state.add(Step(skill="LOOK_AT", target=obj))
        elif clause.kind == "pick":
            objs = self._objects(clause.obj or "", state, request, view, act)
            if len(objs) > 1:
                raise GroundingError(f"the robot holds one thing at a time; {len(objs)} asked for")
            self._pick(objs[0], state, view)
        elif clause.kind == "deliver":
            for obj in self._objects(clause.obj or "", state, request, view, act):
                self._pick(obj, state, view)
                self._hand(obj, state)
        elif clause.kind == "handover":
            if state.holding is None:
                raise GroundingError("nothing to hand over: the gripper is empty")
            self._hand(state.holding, state)
        elif clause.kind == "put_down":
            for obj in self._objects(clause.obj or "", state, request, view, act):
                self._pick(obj, state, view)
                self._place(obj, self._nearest_support(obj, request, view), state)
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
            state.goto(self._resolve(ref, state, request, view, allow_furniture=True, act="go to"))

    def _objects(
        self, phrase: str, state: _State, request: PlanRequest, view: MapView, act: str, allow_furniture: bool = False
    ) -> list[str]:
        """The object ids a phrase names: one, "two cups", or "them" (the last group named)."""
        ref = parse_referent(phrase, view)
        if ref.kind == "it" and ref.text in PLURAL_PRONOUNS and state.group:
            return list(state.group)
        if ref.count > 1:
            found = ground_many(ref, view, request.robot_xy)
            for obj in found:
                if is_furniture(obj) and not allow_furniture:
                    raise GroundingError(cannot_carry(view, obj))
            state.group = [o.id for o in found]
            state.last = found[-1].id
            return list(state.group)
        return [self._resolve(ref, state, request, view, allow_furniture, act)]

    def _resolve(
        self,
        ref: Referent,
        state: _State,
        request: PlanRequest,
        view: MapView,
        allow_furniture: bool = False,
        act: str = "use",
    ) -> str:
        if ref.kind == "it":
            it = state.holding or state.last
            if it is None or it not in view.objects:
                raise GroundingError(f"cannot tell what {ref.text!r} refers to: nothing was named before")
            return it
        if ref.kind != "object":
            raise GroundingError(f"{ref.text!r} is not an object to act on")
        if not allow_furniture and ref.label is not None and view.synonyms.is_furniture(ref.label):
            raise GroundingError(
                f"a {ref.label} can't be carried: it is furniture, and the robot carries small objects"
            )
        held = state.holding
        if held is not None and held in view.objects and _fits(ref, held, view):
            return held  # "bring me the cup" while holding a cup means that cup
        tracked = request.tracked
        if (
            tracked in view.objects
            and view.objects[tracked].state != "missing"
            and view.label(view.objects[tracked]) == ref.label
        ):
            obj = view.objects[tracked]  # the object this task acts on, wherever it is now
        else:
            obj = self._ground(ref, request, view, act)
        if is_furniture(obj) and not allow_furniture:
            raise GroundingError(cannot_carry(view, obj))
        if ref.unknown:
            self._unknown_words(ref, obj, request, view, act)
            state.note(f"I don't know {listed([repr(w) for w in ref.unknown], 'and')}; you said yes to {obj.id}")
        state.last = obj.id
        return obj.id

    def _unknown_words(self, ref: Referent, obj: MapObject, request: PlanRequest, view: MapView, act: str) -> None:
        """A phrase with words the planner cannot place ("the sparkly cup") is acted on only after a yes:
        the word might have named another object."""
        verdict = accepted([obj], request.answers, view)
        unknown = listed([repr(w) for w in ref.unknown], "or")
        if verdict == [obj]:
            return
        if verdict == []:
            raise GroundingError(f"I don't know {unknown} in {ref.phrase()!r}, and {obj.id} was not it")
        raise SubstituteOffer(
            f"I don't know {unknown} in {ref.phrase()!r}; offering {obj.id}",
            f"I don't know {unknown}. Shall I {act} {view.describe(obj.id)}?",
            [obj.id],
        )

    def _ground(self, ref: Referent, request: PlanRequest, view: MapView, act: str) -> MapObject:
        """The exact match; else a new object of the exact kind where a lost one may have gone; else (when the
        request allows it) what comes close, offered as a question."""
        try:
            return ground(ref, view, request.robot_xy, request.answers, offer=False)
        except AmbiguityError:
            raise
        except GroundingError as e:
            missing = e
        if request.chosen is not None and request.chosen in view.objects:
            return view.objects[request.chosen]  # the user's answer named it
        since = request.new_since_ns
        if since is not None and (ref.room is not None or ref.support is not None or ref.near is not None):
            # The object left the place the instruction names: one of its kind and colour that the map first
            # saw after that may be it (one it knew before is another object), nearest first.
            anywhere = replace(ref, room=None, support=None, near=None)
            known = {o.id for o in view.objects.values() if o.state == "missing" or o.first_seen_ns < since}
            new = matches(anywhere, view.without(known))
            if new:
                return nearest(new, request.robot_xy)
            raise GroundingError(f"{no_match_message(ref, view)}, and no such object has appeared since it was lost")
        if request.similar_colours:
            return ground(ref, view, request.robot_xy, request.answers, offer=True, act=act)
        raise missing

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

    def _hand(self, obj: str, state: _State) -> None:
        state.goto(USER)
        state.add(Step(skill="HANDOVER", target=USER, object=obj))
        state.holding = None

    def _place(self, obj: str, support: str, state: _State) -> None:
        state.placed[obj] = support
        state.last_place = support
        state.goto(support)
        state.add(Step(skill="PLACE", target=support, object=obj))
        state.holding = None
        state.last = obj

    def _place_clause(self, rest: str, verb: str, state: _State, request: PlanRequest, view: MapView) -> None:
        """ "put X on Y": try each split of the rest, "to" first; "bring X on the table" may mean X alone."""
        first_error: GroundingError | None = None
        ambiguous: AmbiguityError | None = None
        if verb in WHOLE_FIRST:  # "get the cup in the kitchen": that cup, brought
            try:
                whole = self._objects(rest, state, request, view, ACTS["deliver"])
            except AmbiguityError as e:
                ambiguous = e
            except GroundingError as e:
                first_error = e
            else:
                for obj in whole:
                    self._pick(obj, state, view)
                    self._hand(obj, state)
                return
        for obj_phrase, dest_phrase, prep in place_splits(rest):
            if dest_phrase == "there" and state.last_place is not None:
                objs = self._objects(obj_phrase, state, request, view, "take")
                for obj in objs:  # "it should be in the study; take it there": once is enough
                    if state.placed.get(obj) != state.last_place:
                        self._pick(obj, state, view)
                        self._place(obj, state.last_place, state)
                return
            try:
                dest_ref = parse_referent(dest_phrase, view)
                objs = self._objects(obj_phrase, state, request, view, "take")
                if dest_ref.kind == "user":
                    for obj in objs:
                        self._pick(obj, state, view)
                        self._hand(obj, state)
                    return
                support = ground_support(
                    dest_ref, view, request.robot_xy, request.avoid, request.answers, beside=is_beside(prep)
                ).id
            except AmbiguityError as e:
                ambiguous = ambiguous or e
                continue
            except GroundingError as e:
                first_error = first_error or e
                continue
            for obj in objs:
                self._pick(obj, state, view)
                self._place(obj, support, state)
            return
        if verb in WHOLE_AFTER:
            try:
                whole = self._objects(rest, state, request, view, ACTS["deliver"])
            except GroundingError as e:
                first_error = first_error or e
            else:
                for obj in whole:
                    self._pick(obj, state, view)
                    if verb != "take":
                        self._hand(obj, state)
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


def _pronoun(clause: Clause) -> bool:
    """Whether a clause's object is "it", "them", "that one"."""
    words = (clause.obj or "").split()
    return bool(words) and words[0] in ("it", "them", "that", "this", "those", "these", "they")


def _fits(ref: Referent, obj_id: str, view: MapView) -> bool:
    obj = view.objects[obj_id]
    return view.label(obj) == ref.label and (ref.colour is None or obj.attributes.get("colour") == ref.colour)


def referents(instruction: str, view: MapView) -> list[list[Referent]]:
    """The object phrases of an instruction the rules grammar can parse, each as its alternative
    readings ("put the cup on the table on the desk" splits two ways); empty when it cannot parse."""
    try:
        clauses = parse_command(instruction, view)
    except GroundingError:
        return []
    out: list[list[Referent]] = []
    for clause in clauses:
        if clause.kind == "skip":
            continue
        if clause.kind == "place":
            phrases = [s[0] for s in place_splits(clause.obj or "")]
            if clause.dest in WHOLE_FIRST | WHOLE_AFTER:
                phrases.append(clause.obj or "")
        else:
            phrases = [clause.obj or clause.dest or ""]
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
