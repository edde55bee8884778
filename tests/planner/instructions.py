"""An instruction set from a grammar of paraphrases over a world's own facts, each with its expected outcome.

Template families fill slots (an object phrase, a furniture phrase, a room) in a noun-phrase style
(plain, relative clause, reduced relative, room adjective), with fillers, lead-ins and typos from a
seeded generator. The expected plan comes from the world file, never from the planner. Families
are split: ``TUNING`` (here) and ``HELD_OUT`` (tests/planner/heldout.py, written apart from the
grammar work); bench/planner.py reports the held-out half per kind.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from shared.vocabulary import COLOURS
from shared.world import ObjectSpec, World, load_world

KINDS = ("fetch", "place", "move", "goto", "multi", "pronoun", "ambiguous", "impossible", "absent", "noisy")
SURFACES = ("table", "counter", "desk", "shelf", "cabinet")


@dataclass(frozen=True)
class Expect:
    """What a correct answer is: ``steps`` (skill, target) in order as a subsequence of the plan ("@room":
    any object in that room, "#label": any object of that label, each a different one); or ``status``
    "clarify" / "failed" with ``says`` in the question or error. ``allowed``: the ids a plan may pick."""

    status: str = "ok"
    steps: tuple[tuple[str, str], ...] = ()
    says: tuple[str, ...] = ()
    allowed: frozenset[str] = frozenset()


@dataclass(frozen=True)
class Case:
    world: str
    instruction: str
    kind: str
    family: str
    expect: Expect = field(default_factory=Expect)


@dataclass(frozen=True)
class Facts:
    """A world's objects and furniture as a person would name them."""

    world: World
    rooms: dict[str, str]  # room id -> name as said ("ward a")
    room_of: dict[str, str | None]  # object or furniture id -> room id
    support_label: dict[str, str | None]  # object id -> the label of what it stands on

    @classmethod
    def of(cls, name: str) -> Facts:
        world = load_world(name)
        rooms = {r.id: r.name.lower() for r in world.room_specs}
        room_of: dict[str, str | None] = {f.id: world.room_of(f.position) for f in world.furniture}
        room_of.update({o.id: world.room_of(world.object_base(o)[:2]) for o in world.objects})
        furniture = world.furniture_by_id()
        support = {o.id: (furniture[o.on].label if o.on in furniture else None) for o in world.objects}
        return cls(world, rooms, room_of, support)

    def same_label(self, obj: ObjectSpec) -> list[ObjectSpec]:
        return [o for o in self.world.objects if o.label == obj.label and o.id != obj.id]

    def keys(self, obj: ObjectSpec) -> tuple[str, ...] | None:
        """The fewest facts (of label, colour, room, support) that tell ``obj`` from its namesakes."""
        mine = self._facts(obj)
        others = [self._facts(o) for o in self.same_label(obj)]
        for keys in (
            ("label",),
            ("label", "colour"),
            ("label", "room"),
            ("label", "support"),
            ("label", "colour", "room"),
        ):
            if all(any(f[k] != mine[k] for k in keys) for f in others):
                return keys
        return None

    def _facts(self, o: ObjectSpec) -> dict[str, str | None]:
        return {"label": o.label, "colour": o.colour, "room": self.room_of[o.id], "support": self.support_label[o.id]}

    def furniture_phrase(self, fid: str) -> str | None:
        """ "the sofa", "the table in the kitchen" when that tells it apart, else None."""
        f = self.world.furniture_by_id()[fid]
        same = [g for g in self.world.furniture if g.label == f.label]
        if len(same) == 1:
            return f"the {f.label}"
        room = self.room_of[fid]
        if room is not None and [g.id for g in same if self.room_of[g.id] == room] == [fid]:
            return f"the {f.label} in the {self.rooms[room]}"
        return None


def noun_phrase(facts: Facts, obj: ObjectSpec, style: str, keys: tuple[str, ...]) -> str:
    """``obj`` named by ``keys`` in a style: plain ("the blue bottle in the kitchen"), relative ("the
    bottle that is on the table"), reduced ("the bottle sitting on the table"), adjective ("the kitchen
    bottle"), indefinite ("a bottle" when it is the only one)."""
    colour = obj.colour if "colour" in keys else None
    room = facts.rooms[r] if "room" in keys and (r := facts.room_of[obj.id]) else None
    support = facts.support_label[obj.id] if "support" in keys else None
    head = f"{colour} {obj.label}" if colour else obj.label
    if style == "relative":
        if support:
            return f"the {head} that is on the {support}"
        if room:
            return f"the {head} which is in the {room}"
        if colour:
            return f"the {obj.label} that is {colour}"
        return f"the {head}"
    if style == "reduced":
        if support:
            return f"the {head} sitting on the {support}"
        if room:
            return f"the {head} located in the {room}"
        return f"the {head}"
    if style == "adjective" and room and not support:
        return f"the {room} {head}"
    if style == "indefinite" and keys == ("label",):
        return f"a {obj.label}"
    words = [f"the {head}"]
    if room:
        words.append(f"in the {room}")
    if support:
        words.append(f"on the {support}")
    return " ".join(words)


# ---------------------------------------------------------------------------- noise

FILLERS = ("um", "uh", "er", "like,", "you know,", "hmm", "so", "okay so", "well")
LEAD_INS = ("could you", "can you please", "would you", "please", "hey robot,", "i want you to", "go ahead and")


def typo(word: str, rng: random.Random) -> str:
    """One keyboard slip in a word of 4 letters or more: a letter dropped, doubled, swapped or replaced."""
    if len(word) < 4:
        return word
    i = rng.randrange(1, len(word) - 1)
    op = rng.choice(("drop", "double", "swap", "replace"))
    if op == "drop":
        return word[:i] + word[i + 1 :]
    if op == "double":
        return word[:i] + word[i] + word[i:]
    if op == "swap":
        return word[: i - 1] + word[i] + word[i - 1] + word[i + 1 :]
    near = {"a": "s", "e": "r", "i": "o", "o": "p", "u": "y", "t": "r", "l": "k", "n": "m", "r": "t", "s": "a"}
    return word[:i] + near.get(word[i], "e") + word[i + 1 :]


def noisy(text: str, rng: random.Random, protect: frozenset[str] = frozenset()) -> str:
    """A filler at a random place and one typo in a word of 4+ letters other than ``protect``."""
    words = text.split()
    candidates = [i for i, w in enumerate(words) if len(w) >= 4 and w.isalpha() and w not in protect]
    if candidates:
        i = rng.choice(candidates)
        words[i] = typo(words[i], rng)
    words.insert(rng.randrange(0, len(words)), rng.choice(FILLERS))
    return " ".join(words)


# ---------------------------------------------------------------------------- families

# A template's shape says what plan it asks for: fetch (PICK o, HANDOVER), place (PICK o, PLACE fp),
# beside (PICK o, PLACE the support of the anchor object), move (PICK o, PLACE in room), goto_fetch
# (GOTO room, PICK o, HANDOVER), place_come (PICK o, PLACE fp, GOTO user), fetch_place (PICK o,
# HANDOVER, PICK o2, PLACE fp), goto (GOTO room); the probe kinds fill their own slots.
Template = tuple[str, str]  # (text, shape)
Family = tuple[str, str, tuple[Template, ...]]  # (name, kind, templates)

TUNING: tuple[Family, ...] = (
    (
        "fetch_bring",
        "fetch",
        (("bring me {np}", "fetch"), ("could you bring me {np}", "fetch"), ("please fetch {np} for me", "fetch")),
    ),
    (
        "fetch_need",
        "fetch",
        (("i need {np}", "fetch"), ("can i have {np}?", "fetch"), ("i would like {np}, please", "fetch")),
    ),
    (
        "fetch_lead",
        "fetch",
        (("okay so, could you get me {np}?", "fetch"), ("er, could you maybe hand me {np}", "fetch")),
    ),
    ("fetch_go_and", "fetch", (("go and get {np} for me", "fetch"), ("go and fetch {np}", "fetch"))),
    ("fetch_find", "fetch", (("find {np} and bring it to me", "fetch"), ("look for {np} and bring it here", "fetch"))),
    ("fetch_not", "fetch", (("bring me the {label}, not the {not} one", "fetch_not"),)),
    (
        "place_put",
        "place",
        (("put {np} on {fp}", "place"), ("place {np} onto {fp}", "place"), ("could you set {np} on {fp}", "place")),
    ),
    ("place_move", "place", (("move {np} to {fp}", "place"), ("please put {np} back on {fp}", "place"))),
    ("place_beside", "place", (("put {np} next to {anchor}", "beside"), ("place {np} beside {anchor}", "beside"))),
    (
        "move_take",
        "move",
        (
            ("take {np} to the {room}", "move"),
            ("carry {np} into the {room}", "move"),
            ("bring {np} to the {room}", "move"),
        ),
    ),
    (
        "goto_go",
        "goto",
        (("go to the {room}", "goto"), ("please navigate to the {room}", "goto"), ("head over to the {room}", "goto")),
    ),
    ("goto_i", "goto", (("i go to the {room}", "goto"), ("walk to the {room}", "goto"))),
    (
        "multi_and",
        "multi",
        (("go to the {room} and bring me {np}", "goto_fetch"), ("put {np} on {fp} and then come to me", "place_come")),
    ),
    (
        "multi_sentences",
        "multi",
        (
            ("walk to the {room}. bring me {np}.", "goto_fetch"),
            ("first go to the {room}, then fetch {np}", "goto_fetch"),
            ("bring me {np} and put {np2} on {fp}", "fetch_place"),
        ),
    ),
    (
        "pronoun_there",
        "pronoun",
        (("there is {np_a}. bring it to me.", "fetch"), ("there's {np_a}. take it to the {room}.", "move")),
    ),
    (
        "pronoun_pick",
        "pronoun",
        (("pick up {np}. put it on {fp}.", "place"), ("grab {np} and put it on {fp}", "place")),
    ),
    ("ambiguous_the", "ambiguous", (("bring me the {label}", "clarify"), ("could you fetch the {label}?", "clarify"))),
    ("impossible_carry", "impossible", (("pick up {fp}", "carry"), ("bring me {fp}", "carry"))),
    ("impossible_into", "impossible", (("put {np} in the {other}", "into"),)),
    (
        "absent_colour",
        "absent",
        (("bring me the {absent} {label}", "absent"), ("fetch the {absent} {label}, please", "absent")),
    ),
    (
        "noisy_fetch",
        "noisy",
        (("bring me {np}", "fetch"), ("could you get me {np}", "fetch"), ("i need {np}", "fetch")),
    ),
    ("noisy_place", "noisy", (("put {np} on {fp}", "place"),)),
)

STYLES = ("plain", "relative", "reduced", "adjective")


def cases(name: str, families: tuple[Family, ...], seed: int = 0) -> Iterator[Case]:
    """Every instruction of ``families`` over the world ``name``, with its expected outcome."""
    facts = Facts.of(name)
    rng = random.Random(f"{name}/{seed}/{','.join(f[0] for f in families)}")
    protect = frozenset(w for r in facts.rooms.values() for w in r.split())
    for family, kind, templates in families:
        for template, shape in templates:
            for text, expect in _FILLS.get(shape, _objects)(facts, template, shape):
                if kind == "noisy":
                    text = noisy(text, rng, protect)
                yield Case(name, text, kind, family, expect)


def _surfaces(facts: Facts) -> list[str]:
    return [f.id for f in facts.world.furniture if f.label in SURFACES and facts.furniture_phrase(f.id)]


def _objects(facts: Facts, template: str, shape: str) -> Iterator[tuple[str, Expect]]:
    """One case per object per noun-phrase style, the other slots chosen from the world by turns."""
    surfaces = _surfaces(facts)
    furnished = {facts.room_of[f] for f in surfaces}
    carried = [o for o in facts.world.objects if facts.keys(o) is not None]
    for i, obj in enumerate(carried):
        keys = facts.keys(obj)
        assert keys is not None
        here = facts.room_of[obj.id]
        dests = [f for f in surfaces if f != obj.on]
        rooms = [r for r in facts.rooms if r != here and r in furnished]
        anchors = [o for o in carried if o.on is not None and o.on != obj.on and o.label != obj.label]
        for k, style in enumerate(STYLES):
            np_ = noun_phrase(facts, obj, style, keys)
            fp = dests[(i + k) % len(dests)]
            room = rooms[(i + k) % len(rooms)]
            anchor = anchors[(i + k) % len(anchors)]
            second = carried[(i + k + 1) % len(carried)]
            np2_keys = facts.keys(second)
            assert np2_keys is not None
            np_a = np_.replace("the ", "a ", 1)
            slots = {
                "{np_a}": np_a,
                "{np2}": noun_phrase(facts, second, "plain", np2_keys),
                "{np}": np_,
                "{fp}": facts.furniture_phrase(fp) or "",
                "{room}": facts.rooms[room],
                "{anchor}": noun_phrase(facts, anchor, "plain", facts.keys(anchor) or ("label",)),
            }
            text = template
            for slot, value in slots.items():
                text = text.replace(slot, value)
            steps = {
                "fetch": (("PICK", obj.id), ("HANDOVER", "user")),
                "place": (("PICK", obj.id), ("PLACE", fp)),
                "beside": (("PICK", obj.id), ("PLACE", anchor.on or "")),
                "move": (("PICK", obj.id), ("PLACE", f"@{room}")),
                "goto_fetch": (("GOTO", room), ("PICK", obj.id), ("HANDOVER", "user")),
                "place_come": (("PICK", obj.id), ("PLACE", fp), ("GOTO", "user")),
                "fetch_place": (("PICK", obj.id), ("HANDOVER", "user"), ("PICK", second.id), ("PLACE", fp)),
            }[shape]
            if shape == "fetch_place" and (second.id == obj.id or second.on == fp):
                continue
            yield (
                text,
                Expect(steps=steps, allowed=frozenset({obj.id, second.id} if shape == "fetch_place" else {obj.id})),
            )


def _negated(facts: Facts, template: str, shape: str) -> Iterator[tuple[str, Expect]]:
    """ "the book, not the red one" where the label has exactly two colours: the other one."""
    for label in sorted({o.label for o in facts.world.objects}):
        same = [o for o in facts.world.objects if o.label == label]
        if len(same) != 2 or same[0].colour == same[1].colour:
            continue
        for ruled_out, wanted in ((same[0], same[1]), (same[1], same[0])):
            text = template.replace("{label}", label).replace("{not}", ruled_out.colour)
            yield text, Expect(steps=(("PICK", wanted.id), ("HANDOVER", "user")), allowed=frozenset({wanted.id}))


def _rooms(facts: Facts, template: str, shape: str) -> Iterator[tuple[str, Expect]]:
    for rid, rname in facts.rooms.items():
        yield template.replace("{room}", rname), Expect(steps=(("GOTO", rid),))


def _labels(facts: Facts, template: str, shape: str) -> Iterator[tuple[str, Expect]]:
    """ "the bottle" among several: a question that names each so they can be told apart."""
    for label in sorted({o.label for o in facts.world.objects}):
        if len([o for o in facts.world.objects if o.label == label]) > 1:
            yield template.replace("{label}", label), Expect(status="clarify", says=(f"Which {label}",))


def _absent(facts: Facts, template: str, shape: str) -> Iterator[tuple[str, Expect]]:
    """A colour no object of the label has: a question offering what there is, never a silent swap."""
    for label in sorted({o.label for o in facts.world.objects}):
        have = {o.colour for o in facts.world.objects if o.label == label}
        for absent in [c for c in COLOURS if c not in have][:4]:
            text = template.replace("{absent}", absent).replace("{label}", label)
            yield text, Expect(status="clarify", says=(f"There is no {absent} {label}",))


def _carry(facts: Facts, template: str, shape: str) -> Iterator[tuple[str, Expect]]:
    """Furniture to carry: refused, saying why."""
    for f in facts.world.furniture:
        fp = facts.furniture_phrase(f.id)
        if fp:
            yield template.replace("{fp}", fp), Expect(status="failed", says=("can't be carried",))


def _into(facts: Facts, template: str, shape: str) -> Iterator[tuple[str, Expect]]:
    """An object as a destination: refused, saying why."""
    carried = [o for o in facts.world.objects if facts.keys(o) is not None]
    singles = [o for o in carried if facts.keys(o) == ("label",)]
    for i, obj in enumerate(carried):
        others = [o for o in singles if o.label != obj.label]
        keys = facts.keys(obj)
        if not others or keys not in (("label",), ("label", "colour")):
            continue  # "put the cup on the table in the bowl" reads two ways
        other = others[i % len(others)]
        text = template.replace("{np}", noun_phrase(facts, obj, "plain", keys)).replace("{other}", other.label)
        yield text, Expect(status="failed", says=("can't have things put on it",))


_FILLS: dict[str, Callable[[Facts, str, str], Iterator[tuple[str, Expect]]]] = {
    "fetch_not": _negated,
    "goto": _rooms,
    "clarify": _labels,
    "absent": _absent,
    "carry": _carry,
    "into": _into,
}
