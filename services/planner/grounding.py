"""Referring expressions ("the blue bottle on the kitchen table") parsed and grounded in a map (pure)."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

from services.planner.mapview import MapView, Point2, is_furniture
from shared.messages import MapObject
from shared.vocabulary import COLOURS, OBJECT_CLASSES, THING_CLASSES

DETERMINERS = {"the", "a", "an", "any", "some", "my", "that", "this", "your", "one", "our"}
INDEFINITE = {"a", "an", "any", "some", "one"}
BIG = {"big", "bigger", "biggest", "large", "larger", "largest", "huge", "tall", "taller", "tallest"}
SMALL = {"small", "smaller", "smallest", "little", "tiny", "short", "shorter", "shortest"}
COLOUR_SYNONYMS = {"gray": "grey", "violet": "purple", "navy": "blue", "golden": "yellow", "dark": ""}
LABEL_SYNONYMS: dict[str, str] = {
    "water bottle": "bottle",
    "flask": "bottle",
    "glass": "cup",
    "tumbler": "cup",
    "coffee mug": "mug",
    "dish": "plate",
    "cellphone": "phone",
    "cell phone": "phone",
    "mobile": "phone",
    "mobile phone": "phone",
    "smartphone": "phone",
    "remote control": "remote",
    "tv remote": "remote",
    "controller": "remote",
    "carton": "box",
    "package": "box",
    "parcel": "box",
    "potted plant": "plant",
    "flower": "plant",
    "novel": "book",
    "bookshelf": "shelf",
    "bookcase": "shelf",
    "shelves": "shelf",
    "couch": "sofa",
    "cupboard": "cabinet",
    "worktop": "counter",
    "countertop": "counter",
    "dining table": "table",
    "coffee table": "table",
    "nightstand": "cabinet",
}
SUPPORT_PREPS = {"on", "onto", "atop", "off"}
CONTAINER_PREPS = {"in", "inside", "into", "within", "at", "from"}
NEAR_PHRASES = (("next", "to"), ("close", "to"), ("near",), ("beside",), ("by",))
USER_WORDS = {"me", "myself", "us", "here"}
PRONOUNS = {"it", "that", "this", "them", "one"}

_TOKEN = re.compile(r"[a-z0-9']+")


class GroundingError(ValueError):
    """An instruction names something the map does not hold; the message says what did not match."""


class NotInMapError(GroundingError):
    """No object of the map fits ``ref``, an object the robot could carry: it may be somewhere not yet seen
    (the planner then searches for it; services/planner/search.py)."""

    def __init__(self, message: str, ref: Referent) -> None:
        super().__init__(message)
        self.ref = ref


def not_in_map(message: str, ref: Referent) -> GroundingError:
    """The error for a referent that matches nothing: NotInMapError for a graspable object, else plain."""
    return NotInMapError(message, ref) if ref.label in OBJECT_CLASSES else GroundingError(message)


class AmbiguityError(GroundingError):
    """A definite referent matches several objects; ``question`` asks the user which."""

    def __init__(self, message: str, question: str, candidates: list[str]) -> None:
        super().__init__(message)
        self.question = question
        self.candidates = candidates


@dataclass(frozen=True)
class Referent:
    """A parsed noun phrase. ``room`` is a room id; ``support``/``near`` are nested referents."""

    text: str
    kind: Literal["object", "room", "user", "it"]
    label: str | None = None
    colour: str | None = None
    size: Literal["big", "small"] | None = None
    room: str | None = None
    support: Referent | None = None
    near: Referent | None = None
    definite: bool = True

    def phrase(self) -> str:
        """The phrase without its determiner, as quoted in error messages ("green bottle")."""
        return self.text


def tokenize(text: str) -> list[str]:
    """Lower-case word tokens; hyphens split ("living-room" -> living, room)."""
    return _TOKEN.findall(text.lower().replace("-", " ").replace("’", "'"))


def _singular(word: str) -> str:
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith(("ches", "shes", "xes", "sses")):
        return word[:-2]
    if word.endswith("s") and not word.endswith("ss") and len(word) > 3:
        return word[:-1]
    return word


def _match_label(words: list[str], end: int) -> tuple[str, int] | None:
    """A class label ending at ``words[end - 1]`` (two-word synonyms first); returns (label, start)."""
    for n in (2, 1):
        if end - n < 0:
            continue
        chunk = " ".join(words[end - n : end])
        for cand in (chunk, " ".join([*words[end - n : end - 1], _singular(words[end - 1])])):
            if cand in THING_CLASSES:
                return cand, end - n
            if cand in LABEL_SYNONYMS:
                return LABEL_SYNONYMS[cand], end - n
    return None


def _match_room(view: MapView, words: list[str], start: int) -> tuple[str, int] | None:
    """A room name starting at ``words[start]``; returns (room id, end)."""
    for name in view.room_names():
        parts = name.split()
        if words[start : start + len(parts)] == parts:
            room = view.room_named(name)
            if room is not None:
                return room.id, start + len(parts)
    return None


def _split_qualifier(words: list[str]) -> tuple[list[str], str | None, list[str]]:
    """Head words, the first relational preposition ("support", "container", "near"), and the rest."""
    for i, w in enumerate(words):
        if i == 0:
            continue
        for near in NEAR_PHRASES:
            if tuple(words[i : i + len(near)]) == near:
                return words[:i], "near", words[i + len(near) :]
        if w in SUPPORT_PREPS:
            return words[:i], "support", words[i + 1 :]
        if w in CONTAINER_PREPS:
            return words[:i], "container", words[i + 1 :]
    return words, None, []


def parse_referent(text: str, view: MapView) -> Referent:
    """Parse one noun phrase against the map's room names; raises GroundingError naming what is unknown."""
    words = tokenize(text)
    if not words:
        raise GroundingError("an empty object phrase")
    if words[0] in USER_WORDS or words in (["the", "user"], ["you"]):
        return Referent(text="you", kind="user")
    if len(words) == 1 and words[0] in PRONOUNS:
        return Referent(text=words[0], kind="it")
    definite = words[0] not in INDEFINITE
    while words and words[0] in DETERMINERS:
        words = words[1:]
    head, qualifier, rest = _split_qualifier(words)
    phrase = " ".join(head)
    ref = _parse_head(head, phrase, definite, view)
    if qualifier is not None and rest:
        inner = parse_referent(" ".join(rest), view)
        if qualifier == "near":
            ref = replace(ref, near=inner)
        elif inner.kind == "room":
            ref = replace(ref, room=inner.room)
        elif inner.kind == "object":
            ref = replace(ref, support=inner)
        else:
            raise GroundingError(f"cannot use {' '.join(rest)!r} to locate {phrase!r}")
        ref = replace(ref, text=f"{phrase} {_preposition(qualifier)} {inner.text}")
    return ref


def _preposition(qualifier: str) -> str:
    return {"near": "next to", "support": "on", "container": "in"}[qualifier]


def _parse_head(head: list[str], phrase: str, definite: bool, view: MapView) -> Referent:
    if not head:
        raise GroundingError("an object phrase without a noun")
    whole_room = _match_room(view, head, 0)
    if whole_room is not None and whole_room[1] == len(head):
        return Referent(text=phrase, kind="room", room=whole_room[0], definite=definite)
    if head[-1] == "room" or head[-1] in {"kitchen", "bathroom", "bedroom", "office", "hall", "corridor", "ward"}:
        raise GroundingError(f"no room named {phrase!r} in the map")
    label_at = _match_label(head, len(head))
    if label_at is None:
        raise GroundingError(
            f"no room named {phrase!r} in the map and no object class in it (known: {', '.join(THING_CLASSES)})"
        )
    label, start = label_at
    colour: str | None = None
    size: Literal["big", "small"] | None = None
    room: str | None = None
    i = 0
    while i < start:
        w = head[i]
        room_at = _match_room(view, head, i)
        if room_at is not None and room_at[1] <= start:
            room, i = room_at[0], room_at[1]
            continue
        w = COLOUR_SYNONYMS.get(w, w)
        if w in COLOURS:
            colour = w
        elif w in BIG:
            size = "big"
        elif w in SMALL:
            size = "small"
        # any other modifier ("favourite", "plastic") cannot be checked against the map: it is ignored,
        # and an ambiguity it would have settled still asks
        i += 1
    return Referent(text=phrase, kind="object", label=label, colour=colour, size=size, room=room, definite=definite)


# --------------------------------------------------------------------------- resolution


# Colours a camera confuses under changing light (a white bottle in a dim bedroom reads grey, a red
# apple in shade brown): "the white bottle" may be a grey-read one when no object reads white.
SIMILAR_COLOURS: dict[str, frozenset[str]] = {
    "white": frozenset({"grey"}),
    "grey": frozenset({"white", "black"}),
    "black": frozenset({"grey"}),
    "red": frozenset({"brown", "orange", "pink"}),
    "orange": frozenset({"red", "brown", "yellow"}),
    "yellow": frozenset({"orange"}),
    "brown": frozenset({"red", "orange"}),
    "pink": frozenset({"red", "purple"}),
    "purple": frozenset({"pink", "blue"}),
    "blue": frozenset({"purple"}),
}


def matches(ref: Referent, view: MapView) -> list[MapObject]:
    """Every map object the referent fits (present ones preferred over missing ones), sorted by id. A
    colour fits exactly; only when no object of the label does in the named place, a similar colour
    (``SIMILAR_COLOURS``) fits too."""
    if ref.kind != "object":
        return []
    found = [o for o in view.objects.values() if o.label == ref.label]
    if ref.colour is None:
        return _in_place(ref, found, view)
    exact = _in_place(ref, [o for o in found if o.attributes.get("colour") == ref.colour], view)
    similar = SIMILAR_COLOURS.get(ref.colour, frozenset())
    if exact or not similar:
        return exact
    return _in_place(ref, [o for o in found if o.attributes.get("colour") in similar], view)


def _in_place(ref: Referent, found: list[MapObject], view: MapView) -> list[MapObject]:
    """``found`` narrowed by the referent's room, support, neighbour and size."""
    if ref.room is not None:
        found = [o for o in found if view.room_of(o) == ref.room]
    if ref.support is not None:
        supports = {s.id for s in matches(ref.support, view)}
        found = [o for o in found if _on_or_in(view, o, supports)]
    if ref.near is not None:
        near = matches(ref.near, view)
        found = [o for o in found if _is_near(view, o, near)]
    present = [o for o in found if o.state != "missing"]
    found = present or found
    if ref.size is not None and len(found) > 1:
        volume = [math.prod(o.extent) for o in found]
        pick = max if ref.size == "big" else min
        found = [found[volume.index(pick(volume))]]
    return sorted(found, key=lambda o: o.id)


def plural(noun: str) -> str:
    return noun + "es" if noun.endswith(("s", "x", "ch", "sh")) else noun + "s"


def _on_or_in(view: MapView, obj: MapObject, supports: set[str]) -> bool:
    """Whether ``obj`` stands on (or inside) one of ``supports``: by relation, else by geometry."""
    if any(r.predicate in ("on", "inside") and r.object in supports for r in view.relations_of(obj.id)):
        return True
    support = view.support_of(obj.id)
    return support is not None and support.id in supports


def _is_near(view: MapView, obj: MapObject, near: list[MapObject]) -> bool:
    ids = {n.id for n in near}
    if any(r.predicate == "next to" and r.object in ids for r in view.relations_of(obj.id)):
        return True
    if any(r.predicate == "next to" and r.object == obj.id for n in near for r in view.relations_of(n.id)):
        return True
    return any(math.dist(obj.position[:2], n.position[:2]) < 1.0 for n in near if n.id != obj.id)


def narrow(label: str | None, found: list[MapObject], answers: Sequence[str], view: MapView) -> list[MapObject]:
    """Candidates kept by the user's answers to a "which one?" question, newest answer first:
    an id ("bottle-2"), or a phrase ("the red one", "the one in the kitchen", "blue") read with the
    ambiguous noun. Answers that fit none of the candidates are ignored."""
    ids = {o.id: o for o in found}
    for answer in reversed(answers):
        named = [ids[w] for w in re.findall(r"[\w-]+", answer) if w in ids]
        if named:
            return named
        words = [(label or "object") if w in ("one", "ones") else w for w in tokenize(answer)]
        if label is not None and not any(_match_label(words, i + 1) for i in range(len(words))):
            words.append(label)
        try:
            kept = {o.id for o in matches(parse_referent(" ".join(["the", *words]), view), view)}
        except GroundingError:
            continue
        narrowed = [o for o in found if o.id in kept]
        if narrowed:
            return narrowed
    return found


WELL_SEEN_SHARE = 0.25  # a match seen less than this share as often as the best-seen one is not a rival


def well_seen(found: list[MapObject]) -> list[MapObject]:
    """The matches of "the X" that are real rivals: a duplicate or a misread seen a few times does
    not make the object the map has seen dozens of times ambiguous (a weak detector makes such
    phantoms); two objects seen about as often still are."""
    most = max(o.observations for o in found)
    return [o for o in found if o.observations >= WELL_SEEN_SHARE * most]


def candidates(ref: Referent, found: list[MapObject], answers: Sequence[str], view: MapView) -> list[MapObject]:
    """The matches ``found`` of ``ref`` that remain after the user's answers and, for "the X", after
    dropping matches that are no real rival of the best-seen one."""
    if len(found) > 1 and answers:
        found = narrow(ref.label, found, answers, view)
    if len(found) > 1 and ref.definite:
        found = well_seen(found)
    return found


def ground(ref: Referent, view: MapView, robot_xy: Point2 | None = None, answers: Sequence[str] = ()) -> MapObject:
    """The one object a referent names (``answers``: the user's replies to earlier questions);
    raises GroundingError (no match) or AmbiguityError."""
    found = matches(ref, view)
    if not found:
        raise not_in_map(no_match_message(ref, view), ref)
    found = candidates(ref, found, answers, view)
    if len(found) == 1:
        return found[0]
    if not ref.definite:
        if robot_xy is None:
            return found[0]
        return min(found, key=lambda o: (math.dist(o.position[:2], robot_xy), o.id))
    options = [view.describe(o.id) for o in found]
    listed = ", ".join(options[:-1]) + f" or {options[-1]}"
    noun = ref.label or "object"
    raise AmbiguityError(
        f"{ref.phrase()!r} is ambiguous: {len(found)} {plural(noun)} match",
        f"Which {noun} do you mean: {listed}?",
        [o.id for o in found],
    )


def no_match_message(ref: Referent, view: MapView) -> str:
    """ "no object matching 'green bottle' in the map (bottles in the map: blue, red)"."""
    base = f"no object matching {ref.phrase()!r} in the map"
    same = [o for o in view.objects.values() if o.label == ref.label]
    if not same:
        return base
    colours = sorted({o.attributes.get("colour", "uncoloured") for o in same})
    rooms = sorted({view.room_name(view.room_of(o)) for o in same})
    return f"{base} ({len(same)} {ref.label}(s) known: colours {', '.join(colours)}; rooms {', '.join(rooms)})"


def ground_support(
    ref: Referent,
    view: MapView,
    robot_xy: Point2 | None,
    avoid: frozenset[str] = frozenset(),
    answers: Sequence[str] = (),
) -> MapObject:
    """Ground a destination: a furniture referent, or a room (its furniture nearest the room centre,
    skipping ``avoid``, supports that already failed)."""
    if ref.kind == "room" and ref.room is not None:
        room = view.rooms[ref.room]
        in_room = [f for f in view.furniture() if view.room_of(f) == room.id and f.id not in avoid]
        if not in_room:
            raise GroundingError(f"no furniture to put things on in the {room.name}")
        cx = sum(p[0] for p in room.polygon) / len(room.polygon)
        cy = sum(p[1] for p in room.polygon) / len(room.polygon)
        surfaces = [f for f in in_room if f.label in ("table", "counter", "desk", "shelf", "cabinet")] or in_room
        return min(surfaces, key=lambda f: (math.dist(f.position[:2], (cx, cy)), f.id))
    obj = ground(ref, view, robot_xy, answers)
    if not is_furniture(obj):
        raise GroundingError(f"{view.describe(obj.id)} is not a surface to put things on")
    return obj


def room_phrase_id(text: str, view: MapView) -> str | None:
    """The room id a phrase names ("the living room"), or None."""
    room = view.room_named(" ".join(w for w in tokenize(text) if w not in DETERMINERS))
    return None if room is None else room.id
