"""Referring expressions ("the blue bottle on the kitchen table") parsed and grounded in a map (pure).

Grounding never swaps the object: when nothing fits exactly, what comes close (the same thing in
another room, a similar colour, a close label) is offered as a question and taken only after a yes."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

from services.planner.mapview import MapView, Point2, is_furniture
from services.planner.phrasing import cannot_hold, distinct, listed, plural
from shared.messages import MapObject
from shared.vocabulary import shipped_synonyms

DETERMINERS = {"the", "a", "an", "any", "some", "my", "that", "this", "your", "one", "our", "those", "these"}
INDEFINITE = {"a", "an", "any", "some", "one"}
NUMBERS = {"two": 2, "three": 3, "four": 4, "both": 2, "2": 2, "3": 3, "4": 4, "couple": 2, "pair": 2}
BIG = {"big", "bigger", "biggest", "large", "larger", "largest", "huge", "tall", "taller", "tallest"}
SMALL = {"small", "smaller", "smallest", "little", "tiny", "short", "shorter", "shortest"}
# Modifiers the map cannot check: understood, ignored (an ambiguity they would have settled still asks).
UNCHECKED = {
    "favourite", "favorite", "plastic", "glass", "ceramic", "wooden", "metal", "dirty", "clean", "empty", "full",
    "old", "new", "usual", "nice", "dark", "light", "bright", "pale", "same", "other", "own", "whole", "open",
    "closed", "paper", "coloured", "colored", "of", "kind", "sort", "with", "left", "right",
}  # fmt: skip
SUPPORT_PREPS = {"on", "onto", "atop", "off", "upon", "under"}
CONTAINER_PREPS = {"in", "inside", "into", "within", "at", "from"}
NEAR_PHRASES = (("next", "to"), ("close", "to"), ("in", "front", "of"), ("near",), ("beside",), ("by",), ("nearby",))
NEGATIONS = (("but", "not"), ("and", "not"), ("not",), ("except",), ("other", "than"), ("apart", "from"))
USER_WORDS = {"me", "myself", "us", "here"}
PRONOUNS = {"it", "that", "this", "them", "one", "they", "those", "these"}
ROOM_WORDS = {"room", "kitchen", "bathroom", "bedroom", "office", "hall", "corridor", "ward", "garage", "cellar"}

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
    return NotInMapError(message, ref) if _graspable(ref) else GroundingError(message)


def _graspable(ref: Referent) -> bool:
    return ref.kind == "object" and ref.label is not None and not shipped_synonyms().is_furniture(ref.label)


class AmbiguityError(GroundingError):
    """A definite referent matches several objects; ``question`` asks the user which."""

    def __init__(self, message: str, question: str, candidates: list[str]) -> None:
        super().__init__(message)
        self.question = question
        self.candidates = candidates


class SubstituteOffer(AmbiguityError):
    """Nothing fits the referent exactly; ``question`` offers ``candidates`` instead ("Shall I bring that?").
    The same instruction planned again with a yes (or an answer naming one) takes it. ``searchable`` is the
    referent when the offers describe something else (another colour, a close label) and the exact object
    could be carried: it may lie where the map has not looked, so the planner searches before asking."""

    def __init__(self, message: str, question: str, candidates: list[str], searchable: Referent | None = None) -> None:
        super().__init__(message, question, candidates)
        self.searchable = searchable


@dataclass(frozen=True)
class Referent:
    """A parsed noun phrase. ``room`` is a room id; ``support``/``near`` are nested referents;
    ``exclude`` what the phrase rules out ("the cup, not the red one"); ``unknown`` its words the
    planner could not place; ``count`` how many objects it asks for ("two cups")."""

    text: str
    kind: Literal["object", "room", "user", "it"]
    label: str | None = None
    colour: str | None = None
    size: Literal["big", "small"] | None = None
    room: str | None = None
    support: Referent | None = None
    near: Referent | None = None
    definite: bool = True
    exclude: Referent | None = None
    count: int = 1
    unknown: tuple[str, ...] = ()

    def phrase(self) -> str:
        """The phrase without its determiner, as quoted in error messages ("green bottle")."""
        return self.text


def tokenize(text: str) -> list[str]:
    """Lower-case word tokens; hyphens split ("living-room" -> living, room)."""
    return _TOKEN.findall(text.lower().replace("-", " ").replace("’", "'"))


def match_label(view: MapView, words: list[str], end: int) -> tuple[str, int] | None:
    """A label ending at ``words[end - 1]`` (longest name first): a name of synonyms.toml or any label the
    map holds, singular or plural; returns (canonical label, start)."""
    syn = view.synonyms
    held = view.labels()
    for n in (3, 2, 1):
        if end - n < 0:
            continue
        chunk = words[end - n : end]
        for cand in (" ".join(chunk), " ".join([*chunk[:-1], syn.singular(chunk[-1])])):
            if cand in syn.names:
                return syn.names[cand], end - n
            if cand in held:
                return cand, end - n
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


def _split_negation(words: list[str]) -> tuple[list[str], list[str]]:
    """ "cup but not the red one" -> (cup, the red one)."""
    for i in range(1, len(words)):
        for neg in NEGATIONS:
            if tuple(words[i : i + len(neg)]) == neg and i + len(neg) < len(words):
                return words[:i], words[i + len(neg) :]
    return words, []


def parse_referent(text: str, view: MapView) -> Referent:
    """Parse one noun phrase against the map's room names and labels; raises GroundingError naming what
    is unknown."""
    words = tokenize(text)
    if not words:
        raise GroundingError("an empty object phrase")
    if words[0] in USER_WORDS or words in (["the", "user"], ["you"]):
        return Referent(text="you", kind="user")
    if len(words) == 1 and words[0] in PRONOUNS:
        return Referent(text=words[0], kind="it")
    words, negated = _split_negation(words)
    definite = words[0] not in INDEFINITE
    count = 1
    while words and (words[0] in DETERMINERS or words[0] in NUMBERS or words[0] in ("of", "all")):
        count = NUMBERS.get(words[0], count)
        words = words[1:]
    head, qualifier, rest = _split_qualifier(words)
    phrase = " ".join(head)
    ref = _parse_head(head, phrase, definite, view)
    if qualifier is not None and rest:
        if ref.kind == "room":  # "the kitchen in the study": no room lies in another
            raise GroundingError(f"{phrase!r} is a room; it cannot be {_preposition(qualifier)} {' '.join(rest)!r}")
        inner = parse_referent(" ".join(rest), view)
        if qualifier == "near":
            ref = replace(ref, near=inner)
        elif inner.kind == "room":
            ref = replace(ref, room=inner.room)
        elif inner.kind == "object":
            ref = replace(ref, support=inner)
        else:
            raise GroundingError(f"cannot use {' '.join(rest)!r} to locate {phrase!r}")
        said = f"{phrase} {_preposition(qualifier)} the {inner.text}"
        ref = replace(ref, text=said, unknown=ref.unknown + inner.unknown)
    if count > 1:
        ref = replace(ref, count=count, definite=False)
    if negated and ref.kind == "object":
        label = ref.label or "object"
        said = " ".join(label if w in ("one", "ones") else w for w in negated)
        if not any(match_label(view, tokenize(said), i + 1) for i in range(len(tokenize(said)))):
            said = f"{said} {label}"
        ref = replace(ref, exclude=parse_referent(said, view), text=f"{ref.text} but not {' '.join(negated)}")
    return ref


def _preposition(qualifier: str) -> str:
    return {"near": "next to", "support": "on", "container": "in"}[qualifier]


def _parse_head(head: list[str], phrase: str, definite: bool, view: MapView) -> Referent:
    if not head:
        raise GroundingError("an object phrase without a noun")
    whole_room = _match_room(view, head, 0)
    if whole_room is not None and whole_room[1] == len(head):
        return Referent(text=phrase, kind="room", room=whole_room[0], definite=definite)
    label_at = match_label(view, head, len(head))
    if label_at is None:
        if head[-1] in ROOM_WORDS:
            rooms = ", ".join(r.name for r in view.rooms.values())
            raise GroundingError(f"no room named {phrase!r} in the map (rooms: {rooms})")
        raise GroundingError(
            f"I don't know {head[-1]!r}: no room named {phrase!r} in the map and no object class in it "
            f"(the map holds: {', '.join(sorted(view.labels()))})"
        )
    label, start = label_at
    colour: str | None = None
    size: Literal["big", "small"] | None = None
    room: str | None = None
    unknown: list[str] = []
    colours = view.synonyms.colours
    i = 0
    while i < start:
        w = head[i]
        room_at = _match_room(view, head, i)
        if room_at is not None and room_at[1] <= start:
            room, i = room_at[0], room_at[1]
            continue
        if w in colours:
            colour = colours[w]
        elif w in BIG:
            size = "big"
        elif w in SMALL:
            size = "small"
        elif w not in UNCHECKED and not w.endswith("ish"):
            unknown.append(w)
        i += 1
    return Referent(
        text=phrase,
        kind="object",
        label=label,
        colour=colour,
        size=size,
        room=room,
        definite=definite,
        unknown=tuple(unknown),
    )


# --------------------------------------------------------------------------- resolution


# Colours a camera confuses under changing light (a white bottle in a dim bedroom reads grey, a red
# apple in shade brown): such an object is offered first when none reads the colour named.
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
    """Every map object the referent fits exactly (label through synonyms, colour, place; present ones
    preferred over missing ones), sorted by id."""
    if ref.kind != "object":
        return []
    found = [o for o in view.objects.values() if view.label(o) == ref.label]
    if ref.colour is not None:
        found = [o for o in found if o.attributes.get("colour") == ref.colour]
    return _in_place(ref, found, view)


def _in_place(ref: Referent, found: list[MapObject], view: MapView) -> list[MapObject]:
    """``found`` narrowed by the referent's room, support, neighbour, exclusion and size."""
    if ref.room is not None:
        found = [o for o in found if view.room_of(o) == ref.room]
    if ref.support is not None:
        supports = {s.id for s in matches(ref.support, view)}
        found = [o for o in found if _on_or_in(view, o, supports)]
    if ref.near is not None:
        near = matches(ref.near, view)
        found = [o for o in found if _is_near(view, o, near)]
    if ref.exclude is not None:
        excluded = {o.id for o in matches(ref.exclude, view)}
        found = [o for o in found if o.id not in excluded]
    present = [o for o in found if o.state != "missing"]
    found = present or found
    if ref.size is not None and len(found) > 1:
        volume = [math.prod(o.extent) for o in found]
        pick = max if ref.size == "big" else min
        found = [found[volume.index(pick(volume))]]
    return sorted(found, key=lambda o: o.id)


def _on_or_in(view: MapView, obj: MapObject, supports: set[str]) -> bool:
    """Whether ``obj`` stands on (or inside) one of ``supports``: by relation, else by geometry."""
    if any(r.predicate in ("on", "inside") and r.object in supports for r in view.relations_of(obj.id)):
        return True
    support = view.support_of(obj.id)
    return support is not None and support.id in supports


def _is_near(view: MapView, obj: MapObject, near: list[MapObject]) -> bool:
    ids = {n.id for n in near}
    if any(r.predicate in ("next to", "in front of") and r.object in ids for r in view.relations_of(obj.id)):
        return True
    if any(r.predicate == "next to" and r.object == obj.id for n in near for r in view.relations_of(n.id)):
        return True
    return any(math.dist(obj.position[:2], n.position[:2]) < 1.0 for n in near if n.id != obj.id)


# --------------------------------------------------------------------------- offers instead of guesses

OfferReason = Literal["elsewhere", "similar_colour", "other_colour", "close_label"]
MAX_OFFERS = 3
AFFIRMATIVE = {"yes", "yeah", "yep", "yup", "sure", "ok", "okay", "please", "fine", "alright", "right", "correct"}
NEGATIVE = {"no", "nope", "nah", "neither", "none", "don't", "dont", "not", "never"}
ORDINALS = {"first": 0, "second": 1, "third": 2, "fourth": 3, "fifth": 4, "last": -1}


def substitutes(ref: Referent, view: MapView) -> tuple[OfferReason, list[MapObject]] | None:
    """What comes closest to a referent nothing fits, in order: the same thing in another place, the
    label in a similar colour (SIMILAR_COLOURS) in the place, in another colour in the place, anywhere;
    then a close label (synonyms.toml ``[close]``). None when nothing comes close."""
    if ref.kind != "object" or ref.label is None:
        return None
    placed = ref.room is not None or ref.support is not None or ref.near is not None
    anywhere = replace(ref, room=None, support=None, near=None)
    if placed and (found := matches(anywhere, view)):
        return "elsewhere", found
    if ref.colour is not None:
        similar = SIMILAR_COLOURS.get(ref.colour, frozenset())
        uncoloured = replace(ref, colour=None)
        in_place = matches(uncoloured, view)
        close = [o for o in in_place if o.attributes.get("colour") in similar]
        if close:
            return "similar_colour", close
        if in_place:
            return "other_colour", in_place
        if placed and (found := matches(replace(anywhere, colour=None), view)):
            return "other_colour", found
    for label in sorted(view.synonyms.close_labels(ref.label)):
        other = replace(ref, label=label)
        for cand in (other, replace(other, colour=None), replace(other, room=None, support=None, near=None)):
            if found := matches(cand, view):
                return "close_label", found
    return None


def offer_question(ref: Referent, reason: OfferReason, offered: Sequence[MapObject], view: MapView, act: str) -> str:
    """ "There is no green cup; there is a white cup on the kitchen counter. Shall I bring that?" and
    "The red book is in the living room, not the study. Shall I bring that one?"."""
    names = distinct(view, offered)
    shall = f"Shall I {act} that one?" if len(offered) == 1 else f"Shall I {act} one of them, and which?"
    if reason == "elsewhere" and len(offered) == 1:
        where = view.describe(offered[0].id).split(" ", 3)[-1]
        said = _place_words(ref, view)
        return f"The {_noun_phrase(ref)} is {where}, not {said}. {shall}"
    there = f"there is {_indefinite(names[0])}" if len(names) == 1 else f"there are {listed(names, 'and')}"
    return f"There is no {ref.phrase()}; {there}. {shall}"


def _noun_phrase(ref: Referent) -> str:
    return f"{ref.colour} {ref.label}" if ref.colour else str(ref.label)


def _place_words(ref: Referent, view: MapView) -> str:
    if ref.support is not None:
        return f"on the {ref.support.phrase()}"
    if ref.near is not None:
        return f"next to the {ref.near.phrase()}"
    return f"in the {view.room_name(ref.room)}"


def _indefinite(phrase: str) -> str:
    """ "the white cup on the kitchen counter" -> "a white cup on the kitchen counter"."""
    rest = phrase.removeprefix("the ")
    return ("an " if rest[:1] in "aeiou" else "a ") + rest


def accepted(offered: list[MapObject], answers: Sequence[str], view: MapView) -> list[MapObject] | None:
    """What the user's newest telling answer makes of an offer: the offered objects it keeps (a yes to
    a single offer, an ordinal, or a phrase or id naming some), ``[]`` for a no, None when no answer tells."""
    ids = {o.id: o for o in offered}
    for answer in reversed(answers):
        words = tokenize(answer)
        named = [ids[w] for w in re.findall(r"[\w-]+", answer.lower()) if w in ids]
        if named:
            return named
        if words and words[0] in NEGATIVE:
            return []
        if words and words[0] in AFFIRMATIVE and len(offered) == 1:
            return offered
        if words and words[0] in AFFIRMATIVE:
            words = words[1:]
        ordinal = next((ORDINALS[w] for w in words if w in ORDINALS), None)
        if ordinal is not None and -len(offered) <= ordinal < len(offered):
            return [offered[ordinal]]  # "the first one": in the order the question named them
        if words:
            kept = narrow(None, offered, [" ".join(words)], view)
            if len(kept) < len(offered):
                return kept
    return None


# --------------------------------------------------------------------------- choosing among matches


def narrow(label: str | None, found: list[MapObject], answers: Sequence[str], view: MapView) -> list[MapObject]:
    """Candidates kept by the user's answers to a "which one?" question, newest answer first:
    an id ("bottle-2"), or a phrase ("the red one", "the one in the kitchen", "blue") read with the
    ambiguous noun. Answers that fit none of the candidates are ignored."""
    ids = {o.id: o for o in found}
    for answer in reversed(answers):
        named = [ids[w] for w in re.findall(r"[\w-]+", answer.lower()) if w in ids]
        if named:
            return named
        for noun in [label] if label is not None else sorted({view.label(o) for o in found}):
            words = [noun if w in ("one", "ones") else w for w in tokenize(answer)]
            if not any(match_label(view, words, i + 1) for i in range(len(words))):
                words.append(noun)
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


def ground(
    ref: Referent,
    view: MapView,
    robot_xy: Point2 | None = None,
    answers: Sequence[str] = (),
    offer: bool = True,
    act: str = "use",
) -> MapObject:
    """The one object a referent names (``answers``: the user's replies to earlier questions). When
    nothing fits and ``offer``, what comes close is offered (SubstituteOffer, ``act`` its verb: "bring")
    and taken only on a yes; raises GroundingError (no match) or AmbiguityError (which one?)."""
    found = matches(ref, view)
    if not found:
        return _offered(ref, view, robot_xy, answers, act) if offer else _missing(ref, view)
    found = candidates(ref, found, answers, view)
    if len(found) == 1:
        return found[0]
    if not ref.definite:
        return nearest(found, robot_xy)
    noun = ref.label or "object"
    raise AmbiguityError(
        f"{ref.phrase()!r} is ambiguous: {len(found)} {plural(noun)} match",
        f"Which {noun} do you mean: {listed(distinct(view, found))}?",
        [o.id for o in found],
    )


def ground_many(ref: Referent, view: MapView, robot_xy: Point2 | None = None) -> list[MapObject]:
    """The ``ref.count`` objects "two cups" names, nearest the robot first; raises GroundingError
    when the map holds fewer (none are offered in their place)."""
    found = matches(ref, view)
    if len(found) < ref.count:
        have = f"only {len(found)}" if found else "none"
        raise GroundingError(f"{ref.count} {plural(ref.label or 'object')} asked for, and the map holds {have}")
    ordered = sorted(found, key=lambda o: (0.0 if robot_xy is None else math.dist(o.position[:2], robot_xy), o.id))
    return ordered[: ref.count]


def nearest(found: Sequence[MapObject], robot_xy: Point2 | None) -> MapObject:
    if robot_xy is None:
        return found[0]
    return min(found, key=lambda o: (math.dist(o.position[:2], robot_xy), o.id))


def _missing(ref: Referent, view: MapView) -> MapObject:
    raise not_in_map(no_match_message(ref, view), ref)


def offers(ref: Referent, view: MapView, robot_xy: Point2 | None) -> tuple[OfferReason, list[MapObject]] | None:
    """The substitutes offered for a referent nothing fits: at most MAX_OFFERS, nearest the robot first."""
    close = substitutes(ref, view)
    if close is None:
        return None
    reason, found = close
    ordered = sorted(found, key=lambda o: (0.0 if robot_xy is None else math.dist(o.position[:2], robot_xy), o.id))
    return reason, ordered[:MAX_OFFERS]


def _offered(ref: Referent, view: MapView, robot_xy: Point2 | None, answers: Sequence[str], act: str) -> MapObject:
    close = offers(ref, view, robot_xy)
    if close is None:
        return _missing(ref, view)
    reason, offered = close
    verdict = accepted(offered, answers, view)
    if verdict is not None and len(verdict) == 1:
        return verdict[0]
    if verdict == []:
        raise not_in_map(
            f"{no_match_message(ref, view)}; the offer of {listed([o.id for o in offered])} was declined", ref
        )
    if verdict:
        offered = verdict
    exact_elsewhere = reason == "elsewhere"  # the object itself is mapped, only not where it was named: ask
    raise SubstituteOffer(
        f"{no_match_message(ref, view)}; offering {listed([o.id for o in offered])} ({reason.replace('_', ' ')})",
        offer_question(ref, reason, offered, view, act),
        [o.id for o in offered],
        searchable=None if exact_elsewhere or not _graspable(ref) else ref,
    )


def no_match_message(ref: Referent, view: MapView) -> str:
    """ "no object matching 'green bottle' in the map (bottles in the map: blue, red)"."""
    base = f"no object matching {ref.phrase()!r} in the map"
    same = [o for o in view.objects.values() if view.label(o) == ref.label]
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
    beside: bool = False,
) -> MapObject:
    """Ground a destination: a furniture referent, or a room (its surface nearest the room centre,
    skipping ``avoid``, supports that already failed). ``beside`` ("next to X", "in front of X"): the
    surface X stands on, or the surface nearest furniture X (itself when it has a top)."""
    surfaces_of = view.synonyms.surfaces
    if ref.kind == "room" and ref.room is not None:
        room = view.rooms[ref.room]
        in_room = [f for f in view.furniture() if view.room_of(f) == room.id and f.id not in avoid]
        if not in_room:
            raise GroundingError(f"no furniture to put things on in the {room.name}")
        cx = sum(p[0] for p in room.polygon) / len(room.polygon)
        cy = sum(p[1] for p in room.polygon) / len(room.polygon)
        surfaces = [f for f in in_room if view.label(f) in surfaces_of] or in_room
        return min(surfaces, key=lambda f: (math.dist(f.position[:2], (cx, cy)), f.id))
    obj = ground(ref, view, robot_xy, answers, act="put it there")
    if beside:
        support = obj if is_furniture(obj) and view.label(obj) in surfaces_of else view.support_of(obj.id)
        if support is not None and support.id not in avoid:
            return support
        near = [f for f in view.furniture() if view.label(f) in surfaces_of and f.id not in avoid and f.id != obj.id]
        if not near:
            raise GroundingError(f"nothing to put things on near {view.describe(obj.id)}")
        return min(near, key=lambda f: (math.dist(f.position[:2], obj.position[:2]), f.id))
    if not is_furniture(obj):
        raise GroundingError(cannot_hold(view, obj))
    return obj


def room_phrase_id(text: str, view: MapView) -> str | None:
    """The room id a phrase names ("the living room"), or None."""
    room = view.room_named(" ".join(w for w in tokenize(text) if w not in DETERMINERS))
    return None if room is None else room.id
