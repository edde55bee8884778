"""How the planner names map objects to a person: options told apart, offers and refusals in words (pure)."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

from services.planner.mapview import MapView, is_furniture
from shared.messages import MapObject


def plural(noun: str) -> str:
    return noun + "es" if noun.endswith(("s", "x", "ch", "sh")) else noun + "s"


def listed(options: Sequence[str], conjunction: str = "or") -> str:
    """ "a", "a or b", "a, b or c"."""
    if len(options) <= 1:
        return "".join(options)
    return ", ".join(options[:-1]) + f" {conjunction} {options[-1]}"


def distinct(view: MapView, objects: Sequence[MapObject]) -> list[str]:
    """A phrase for each object that a person can tell apart from the others' ("the office desk
    with the black phone on it", "the blue book next to the green plant", "the desk nearest you"),
    the id in brackets when nothing else differs: never "the office desk or the office desk"."""
    phrases = [view.describe(o.id) for o in objects]
    for _ in range(3):
        counts = Counter(phrases)
        clashing = [i for i, p in enumerate(phrases) if counts[p] > 1]
        if not clashing:
            return phrases
        group = [objects[i] for i in clashing]
        refine = _contents if all(is_furniture(o) for o in group) else _neighbour
        for i in clashing:
            extra = refine(view, objects[i], group)
            if extra:
                phrases[i] = f"{phrases[i]} {extra}"
        if len(set(phrases)) == len(phrases):
            return phrases
        counts = Counter(phrases)
        for i, o in enumerate(objects):
            if counts[phrases[i]] > 1:
                phrases[i] = f"{phrases[i]} ({o.id})"
    return phrases


def _contents(view: MapView, furniture: MapObject, group: Sequence[MapObject]) -> str:
    """ "with the black phone on it": an object on this furniture that is on none of the others."""
    others = {g.id for g in group if g.id != furniture.id}
    mine = [o for o in view.objects.values() if (s := view.support_of(o.id)) is not None and s.id == furniture.id]
    theirs = {
        view.name(o) for o in view.objects.values() if (s := view.support_of(o.id)) is not None and s.id in others
    }
    unique = sorted((view.name(o) for o in mine if view.name(o) not in theirs), key=len)
    if unique:
        return f"with the {unique[0]} on it"
    if not mine:
        return "with nothing on it"
    return _side(view, furniture, group)


def _neighbour(view: MapView, obj: MapObject, group: Sequence[MapObject]) -> str:
    """ "next to the green plant": the nearest other object within a metre, when the rivals have none so named."""
    near = sorted(
        (o for o in view.objects.values() if o.id != obj.id and not is_furniture(o) and o.label != obj.label),
        key=lambda o: math.dist(o.position[:2], obj.position[:2]),
    )
    for o in near[:3]:
        if math.dist(o.position[:2], obj.position[:2]) > 1.0:
            break
        rivals = [g for g in group if g.id != obj.id]
        if all(math.dist(o.position[:2], g.position[:2]) > math.dist(o.position[:2], obj.position[:2]) for g in rivals):
            return f"next to the {view.name(o)}"
    return _side(view, obj, group)


def _side(view: MapView, obj: MapObject, group: Sequence[MapObject]) -> str:
    """ "nearest you" / "farthest from you" for two rivals when the user's position is known."""
    if view.user_xy is None or len(group) != 2:
        return ""
    d = {g.id: math.dist(g.position[:2], view.user_xy) for g in group}
    if abs(max(d.values()) - min(d.values())) < 0.5:
        return ""
    return "nearest you" if d[obj.id] == min(d.values()) else "farther from you"


def cannot_carry(view: MapView, obj: MapObject) -> str:
    """Why a furniture request is impossible: "a table can't be carried (the kitchen table is furniture)"."""
    return f"a {obj.label} can't be carried: {view.describe(obj.id)} is furniture, and the robot carries small objects"


def cannot_hold(view: MapView, obj: MapObject) -> str:
    """Why a destination is impossible: "a bowl can't have things put on it"."""
    return (
        f"a {obj.label} can't have things put on it: {view.describe(obj.id)} is not furniture, and the robot"
        " puts things only on tables, counters, shelves and other furniture"
    )
