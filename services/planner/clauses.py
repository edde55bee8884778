"""Imperative clauses ("put the cup next to the sofa") matched to the command forms the rules backend plans (pure)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from services.planner.grounding import DETERMINERS, NUMBERS, GroundingError
from services.planner.language import UNDOABLE, read
from services.planner.mapview import MapView

ClauseKind = Literal["deliver", "place", "pick", "goto", "look", "handover", "put_down", "mention", "skip"]

DEST_PREPS = ("to", "onto", "into", "on", "in", "inside", "at")
NEAR_DESTS = (("next", "to"), ("in", "front", "of"), ("close", "to"), ("beside",), ("near",), ("by",))
_PICK = r"(?:pick up|pick|grab|grasp|lift|collect|take|retrieve|fetch)"
_DELIVER = r"(?:bring|fetch|get|give|hand|pass|take|carry|deliver|retrieve|return|grab)"
_PLACE = (
    r"(?P<verb>put|place|set|move|take|bring|carry|drop|leave|return|stack|fetch|store|lay|deliver|relocate|"
    r"transfer|get|want)"
)
_GO = r"(?:go|move|navigate|drive|head|walk|come|return|travel|proceed|get|make your way|enter|visit)"
_LOOK = (
    r"(?:look at|look for|look around for|have a look at|take a look at|find|locate|check on|check|inspect|"
    r"search for|where is|where are|show me|spot|look|see|notice)"
)
_USER = r"(?:me|us|the user|myself)"


BARE = "bare"  # a mention said as a bare noun phrase


@dataclass(frozen=True)
class Clause:
    """One imperative: what to do, with which object phrase and which destination phrase
    (for ``place``, ``obj`` holds the unsplit rest and ``dest`` the verb; for ``skip``, ``obj`` the clause)."""

    kind: ClauseKind
    obj: str | None = None
    dest: str | None = None


def normalise(text: str, view: MapView) -> str:
    """The instruction's clauses as the grammar reads them, joined by ", "."""
    return ", ".join(read(text, view).clauses)


def parse_command(text: str, view: MapView) -> list[Clause]:
    """Split an instruction into clauses; one no skill can do is a ``skip`` clause; raises GroundingError
    for an empty instruction."""
    clauses: list[Clause] = []
    for part in read(text, view).clauses:
        first = part.split()[0]
        last = clauses[-1] if clauses else None
        if last is not None and (first in DETERMINERS or first in NUMBERS) and last.kind in ("deliver", "pick", "look"):
            clauses.append(Clause(last.kind, obj=part))  # "bring me the box and the apple"
            continue
        if last is not None and last.kind == "place" and (first in DETERMINERS or first in NUMBERS):
            verb = last.dest or "put"
            dest = _place_dest(last.obj or "")
            if dest is not None:
                clauses.append(Clause("place", obj=f"{part} {dest}", dest=verb))  # "put the cup and the plate on..."
                continue
        clauses.append(parse_clause(part))
    if not clauses:
        raise GroundingError("an empty instruction")
    return clauses


def _place_dest(rest: str) -> str | None:
    """The destination part of a place clause ("on the table" of "the cup on the table"), the last split."""
    splits = place_splits(rest)
    if not splits:
        return None
    _, dest, prep = splits[-1]
    return f"{prep} {dest}"


def parse_clause(c: str) -> Clause:
    """One clause matched to the first command form it fits; ``skip`` when none fits."""
    patterns: list[tuple[str, ClauseKind, str]] = [
        (r"^mention (?P<obj>.+)$", "mention", ""),
        (rf"^(?P<obj>(?:the|a|an|my|your|our) .+?) (?:back |over )?(?:to|for) {_USER}$", "deliver", ""),
        (rf"^{_GO} (?:back )?(?:over )?(?:to )?(?:me|here|us|the user|where i am)$", "goto", "me"),
        (r"^come (?:back|over|along)$", "goto", "me"),
        (rf"^{_DELIVER} (?:me|us) (?:over |back |here )?(?P<obj>.+?)(?: back| here| over)?$", "deliver", ""),
        (
            r"^(?:i want|i would like|i need) (?P<rest>.+ (?:on|onto|in|into|inside|next to|beside|near|by) .+)$",
            "place",
            "want",
        ),
        (
            r"^(?:i need|i want|i would like|i would love|can i have|could i have|could i get|can i get|may i have|"
            r"i could use|i will have|i will take|i am looking for|i would like to have|i am going to need|"
            r"i will need|i would need|i will want) (?P<obj>.+?)(?: back)?$",
            "deliver",
            "",
        ),
        (rf"^(?:give|hand|pass) (?P<obj>.+?) (?:over|back)(?: to {_USER})?$", "deliver", ""),
        (rf"^{_DELIVER} (?P<obj>.+?) (?:back |over |here )?(?:to|for) {_USER}$", "deliver", ""),
        (rf"^{_DELIVER} (?P<obj>.+?) (?:back|over) here$", "deliver", ""),
        (rf"^{_DELIVER} (?P<obj>.+?) here$", "deliver", ""),
        (r"^(?:bring|carry) (?P<obj>.+?) (?:over|back|along)$", "deliver", ""),
        (r"^(?:put|set|place|drop|leave|lay) (?P<obj>.+?) (?:down|away)$", "put_down", ""),
        (r"^(?:put|set|place|drop|lay) (?:down|away) (?P<obj>.+)$", "put_down", ""),
        (r"^(?:hand over|handover|hand it over|give it back|hand it back|give it to me)$", "handover", ""),
        (rf"^{_LOOK} (?P<obj>.+)$", "look", ""),
        (rf"^{_GO} (?:back |on |over )*(?:to|into|towards|toward|over to|in|inside) (?P<dest>.+)$", "goto", ""),
        (r"^(?:enter|visit) (?P<dest>.+)$", "goto", ""),
        (
            rf"^{_PLACE} (?P<rest>.+ (?:{'|'.join(DEST_PREPS)}|next to|beside|near|by|close to|in front of) .+)$",
            "place",
            "",
        ),
        (r"^(?:bring|fetch|retrieve|deliver|get) (?P<obj>.+)$", "deliver", ""),
        (r"^pick (?P<obj>.+) up$", "pick", ""),
        (rf"^{_PICK} (?P<obj>.+?)(?: up)?$", "pick", ""),
    ]
    for pattern, kind, fixed in patterns:
        m = re.match(pattern, c)
        if m is None:
            continue
        groups = m.groupdict()
        if kind == "place":
            verb = fixed or groups["verb"]
            rest = re.sub(r" for (?:me|us)$", "", groups["rest"])  # "put the cup on the table for me"
            return Clause("place", obj=rest, dest=verb)  # split later, against the map
        if fixed == "me":
            return Clause("goto", dest="me")
        return Clause(kind, obj=groups.get("obj"), dest=groups.get("dest"))
    if c.split()[0] in DETERMINERS - {"that", "this", "one"}:
        return Clause("mention", obj=c, dest=BARE)  # "the red cup, please": what "it" is, or what is wanted
    return Clause("skip", obj=c)


def undoable(clause: Clause) -> bool:
    """A skipped clause led by a verb of something no skill does ("sit down", "read it")."""
    return clause.kind == "skip" and (clause.obj or " ").split()[0] in UNDOABLE


def place_splits(rest: str) -> list[tuple[str, str, str]]:
    """Candidate (object, destination, preposition) splits of "the cup on the table in the kitchen":
    "to" first, then "next to"-like placements, then the rest, each left to right."""
    words = rest.split()
    found: list[tuple[int, int, str]] = []  # (start, end, preposition)
    for i in range(1, len(words) - 1):
        for near in NEAR_DESTS:
            if tuple(words[i : i + len(near)]) == near and i + len(near) < len(words):
                found.append((i, i + len(near), " ".join(near)))
        if words[i] in DEST_PREPS and not (words[i] == "to" and words[i - 1] in ("next", "close")):
            if words[i] == "in" and words[i + 1 : i + 3] == ["front", "of"]:
                continue
            found.append((i, i + 1, words[i]))
    rank = {"to": 0, "onto": 0, "into": 0}
    ordered = sorted(
        found, key=lambda f: rank.get(f[2], 1 if len(f[2].split()) > 1 or f[2] in ("beside", "near", "by") else 2)
    )
    return [(" ".join(words[:s]), " ".join(words[e:]), p) for s, e, p in ordered]


def is_beside(preposition: str) -> bool:
    """A placement beside its anchor ("next to the sofa") rather than on or in it."""
    return preposition in {" ".join(n) for n in NEAR_DESTS}
