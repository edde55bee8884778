"""How people talk, read into the short imperative clauses the rules grammar knows (pure).

Fillers, politeness and lead-ins go; contractions open; typos of a word the map or the grammar knows
are read as that word (rapidfuzz, Damerau-Levenshtein); several sentences, first-person narratives,
"go and ...", "before/after" and relative clauses become imperative clauses in the order they are
to be done; "there is a plate on the sofa" becomes a ``mention`` the next "it" refers to."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from weakref import WeakKeyDictionary

from rapidfuzz import process
from rapidfuzz.distance import DamerauLevenshtein

from services.planner.grounding import BIG, DETERMINERS, NUMBERS, PRONOUNS, SMALL, UNCHECKED, USER_WORDS
from services.planner.mapview import MapView


def _words(text: str) -> set[str]:
    return set(text.split())


# Base forms of the verbs clauses start with, from the forms people use ("brings", "bringing", "brought").
VERBS: dict[str, str] = {}
for _base, _forms in {
    "bring": "brings bringing brought", "take": "takes taking took taken", "put": "puts putting",
    "get": "gets getting got", "pick": "picks picking picked", "go": "goes going went gone",
    "walk": "walks walking walked", "move": "moves moving moved", "place": "places placing placed",
    "grab": "grabs grabbing grabbed", "fetch": "fetches fetching fetched", "hand": "hands handing handed",
    "carry": "carries carrying carried", "look": "looks looking looked", "find": "finds finding found",
    "come": "comes coming came", "head": "heads heading headed", "give": "gives giving gave given",
    "set": "sets setting", "drop": "drops dropping dropped", "leave": "leaves leaving left",
    "return": "returns returning returned", "navigate": "navigates navigating navigated",
    "locate": "locates locating located", "check": "checks checking checked",
    "search": "searches searching searched", "collect": "collects collecting collected",
    "deliver": "delivers delivering delivered", "pass": "passes passing passed", "lift": "lifts lifting lifted",
    "grasp": "grasps grasping grasped", "drive": "drives driving drove", "inspect": "inspects inspecting",
    "retrieve": "retrieves retrieving retrieved", "stack": "stacks stacking", "store": "stores storing",
    "travel": "travels travelling traveling", "proceed": "proceeds proceeding", "enter": "enters entering",
    "visit": "visits visiting", "lay": "lays laying laid", "relocate": "relocates relocating",
    "transfer": "transfers transferring", "show": "shows showing showed", "need": "needs", "want": "wants",
    "put ": "pop pops popping popped stick sticks sticking stuck shove shoves shoving plonk plonks",
}.items():  # fmt: skip
    VERBS[_base.strip()] = _base.strip()
    VERBS.update(dict.fromkeys(_forms.split(), _base.strip()))

# Verbs of things no skill does: a clause led by one is skipped and said so.
UNDOABLE = _words(
    "sit stand read open close turn switch wait clean wash cook eat drink sleep watch call sing wipe pour throw "
    "push pull play write tell say answer lie use fill empty kick hug cut fold charge water feed wake knock ring "
    "unlock lock sweep mop dust vacuum boil heat warm cool fry bake chop peel stir dance jump run smile wave "
    "count listen speak talk think remember forget tidy arrange sort plug unplug flip rinse dry iron hang"
)

# Words the grammar reads; a word outside these and the map's own is corrected when it is close to one.
GRAMMAR = _words(
    """a an the and or but not no yes then first next finally after afterwards before once when while also
    lastly later now please kindly could can would will should shall may might must need needs want wants
    like i me my mine you your we us our it its them they their that this these those there here where which
    who what is are was were be been being am do does did done have has had to too of in into inside on onto
    upon at by for from with without near next beside besides behind front back over under off out up down
    away again around toward towards across through along top side close right left one ones some any all
    both each other another else than except apart just only really very quite so well okay ok hey hi hello
    robot buddy thanks thank cheers sorry um uh er erm hmm uhm mean know sure maybe perhaps possibly mind
    time task job help let lets see saw find found something thing things ahead try able possible appreciate
    wonder if whether give hand pass bring take put get go come look check stuff belong belongs sits sitting
    lies lying stands standing rests resting located kept placed stored somewhere anywhere everything
    nothing am going gonna wanna gotta quick quickly carefully gently soon straight directly immediately
    asap moment sec second later today tonight morning return room have had"""
)
# Everyday words of requests that are none of the above: kept as they are, never "corrected" into a verb.
GRAMMAR |= _words(
    """love adore enjoy fancy prefer really thank appreciate chance think guess suppose hope wish wonder
    afraid happy glad mind favour favor hurry rush careful busy tired thirsty hungry hand
    hands thing stuff ones place spot area floor wall home house lot bit little much many more less most least
    very good great fine nice lovely cheers anyway meanwhile already still even though although because since
    until unless instead rather somewhere someplace wherever whatever whichever whoever over under above below
    between among beyond inside outside near far away soon later able enough same such own ever never always
    usually often sometimes perhaps probably certainly definitely indeed yes sure right wrong true false should
    would could might must shall will can may dear darling mate pal friend sir madam everyone anyone someone
    nobody myself yourself itself ourselves see look watch notice spot hear feel smell taste make way kind
    chance ya thx pls"""
)
GRAMMAR |= set(VERBS) | UNDOABLE | UNCHECKED | BIG | SMALL | DETERMINERS | PRONOUNS | USER_WORDS | set(NUMBERS)

_CONTRACTIONS = {
    r"\bwhat's\b": "what is", r"\bthere's\b": "there is", r"\bit's\b": "it is", r"\bi'm\b": "i am",
    r"\bi'd\b": "i would", r"\bi'll\b": "i will", r"\bi've\b": "i have", r"\byou'll\b": "you will",
    r"\byou're\b": "you are", r"\byou've\b": "you have", r"\bcan't\b": "cannot", r"\bdon't\b": "do not",
    r"\bdoesn't\b": "does not", r"\bisn't\b": "is not", r"\baren't\b": "are not", r"\blet's\b": "let us",
    r"\bwhere's\b": "where is", r"\bthat's\b": "that is", r"\bwe'll\b": "we will", r"\bwon't\b": "will not",
    r"\bthey're\b": "they are", r"\bhere's\b": "here is", r"\bwanna\b": "want to", r"\bgonna\b": "going to",
    r"\b(?:i|we) (?:could|can) (?:really )?use\b": "i need", r"\b(?:over )?(?:my|our) way\b": "to me",
    r"\b(take|bring|put|carry|move) (it|them) (?:over )?there\b": r"\1 \2 to there",
    r"\bgimme\b": "give me", r"\blemme\b": "let me", r"\bpls\b": "please", r"\bplz\b": "please",
    r"\boff you go\b": "go", r"\bthx\b": "thanks", r"\bu\b": "you", r"\bya\b": "you", r"\br\b": "are",
    r"\bur\b": "your",
}  # fmt: skip
_FILLERS = re.compile(
    r",?\s*\b(?:um+|uh+|er+m?|hmm+|uhm|you know|i mean|basically|actually|honestly|literally|kind of|sort of|"
    r"maybe|perhaps|possibly|just|kindly|please|really|thanks|thank you|cheers|if you can|if you could|if possible|"
    r"if you do not mind|when you get a chance|when you have a (?:moment|minute|sec(?:ond)?)|real quick|"
    r"right now|right away|straight away|as soon as possible|asap|quickly|for a sec(?:ond)?|carefully|gently|"
    r"now|okay|ok|alright|all right|hey|hi|hello|robot|buddy|dear|so|well|oh|ah|like(?=,)|for me please)\b,?"
)
_LEAD_INS = re.compile(
    r"^(?:(?:could|can|would|will) you(?: possibly| please)?(?: mind)?|"
    r"be (?:a dear|(?:so )?kind(?: enough)?|so good)(?: as to| and| to)|"
    r"(?:would|do) you mind|i (?:want|need|would like|wish) you to|i would like to ask you to|"
    r"i (?:was wondering|wonder) if you could|is it possible (?:for you )?to|are you able to|"
    r"you (?:should|could|can|need to|have to|must|may)|go ahead and|try to|"
    r"any chance you could|do you think you could|let us|lets|your (?:task|job) is to|the (?:task|job) is to|time to|"
    r"i would appreciate it(?: if you (?:would|could))?|how about you|why do not you|do me a favou?r and|"
    r"help me (?:and|by)|mind|please)\b[\s,]*"
)
_SUBJECT = re.compile(
    r"^(?:i|we|you|the robot|it)\s+(?:(?:will|shall|should|must|can|could|would|then|first|now|also|"
    r"need to|have to|want to|am going to|are going to|is going to|am to|are to|just|next)\s+)*(?=(\w+))"
)
_GO_AND = re.compile(r"^(?:go|come|run|hurry|head)(?: over| back)?(?: and)?\s+(?=(\w+))")
_RELATIVE = re.compile(
    r"\b(?:that|which|who)\s+(?:(?:is|are|was|were)\s+(?:currently\s+|now\s+)?"
    r"(?:sitting|lying|standing|resting|kept|placed|located|stored|left|found|sat|lay)?\s*|"
    r"(?:sits|sit|stands|stand|lies|lie|rests|rest|lives|live|belongs|stays|stay|sat|stood)\s+|"
    r"(?:you|i|we)\s+(?:can\s+|will\s+|might\s+)?(?:see|find|left|put|placed|saw|noticed)\s+)"
    r"(?=(?:on|in|inside|at|next|beside|near|by|under|from|close)\b)"
)
_REDUCED = re.compile(
    r"(?<!\bi )(?<!\byou )(?<!\bwe )\b(?:sitting|lying|standing|resting|kept|placed|located|stored|left|"
    r"sat|over there|over|currently|which is|that is)\s+(?=(?:on|in|inside|at|next|beside|near|by|under)\b)"
)
_GO_AND_VERB = re.compile(
    r"\b(?:go|come|run|hurry|head)(?: over| back| ahead)? and (?=(?:"
    + "|".join(sorted(v for v in VERBS if VERBS[v] not in ("go", "come", "need", "want")))
    + r")\b)"
)
# "the cup goes on the table", "the box needs to go to the kitchen": a placement said of the object.
_PARTICLE = (
    r"\s+(?:back|again|away|over|down|up|through|across|along|right)"
    r"(?= (?:on|onto|in|into|to|inside|at|next to|beside|near|by|in front of)\b)"
)
_SO_IT_IS = re.compile(
    r"\bso (?:that )?(?:it|they) (?:is|are|ends up|end up|sits|stands)\s+(?=(?:on|in|next|beside|near)\b)"
)
_GOES = re.compile(
    r"^(?:(?:could|can|would|should|will|may) )?((?:the|my|a|an|this|that|your) .+?) "
    r"(?:goes|go|needs to go|need to go|should go|has to go|have to go|must go|can go|could go|belongs|belong|"
    r"should be|needs to be|has to be|must be|ought to go|is going|be put) "
    r"(on|onto|in|into|to|inside|next to|beside|near|by|in front of)\b"
)
_WANT_DONE = re.compile(  # "i'd like the mug moved to the kitchen"
    r"^(?:i would like|i want|i need|i would love) (.+?) (?:moved|taken|put|placed|brought|carried) "
    r"(to|into|onto|on|in|next to|beside|near)\b"
)
_ORDER_BEFORE = re.compile(r"^before (?:you )?(.+?),\s*(.+)$")
_ORDER_AFTER = re.compile(r"^(?:after|once|when) (?:you )?(?:have |are )?(?:done )?(.+?),\s*(.+)$")
_INFIX_BEFORE = re.compile(r"^(.+?),? (?:and )?before (?:you )?(.+)$")
_INFIX_AFTER = re.compile(r"^(.+?),? (?:but )?after (?:you )?(?:have )?(.+)$")
_SEPARATORS = re.compile(
    r"\s*(?:,\s*and then\b|,\s*then\b|\band then\b|\bthen\b|\bafter that\b|\bafterwards\b|\band also\b|"
    r"\bfollowed by\b|\bonce (?:you have |you are )?done(?: with that)?\b|\bwhen you are done\b|"
    r"\band finally\b|\bfinally\b|\blastly\b|\band\b|,\s*next\b|^next\b|,|\bfirst\b|\balso\b)\s*"
)
_EXISTENTIAL = re.compile(
    r"^(?:(?:i think|i believe|i guess|i am sure|probably|maybe) )?"
    r"(?:there (?:is|are|was|should be|might be|may be|must be|could be|ought to be)|here is|i (?:can )?see|"
    r"i saw|i noticed|i left|i have left|"
    r"you will find|you can find|you will see|you can see|i dropped) (?=(?:a|an|the|my|some|two|one)\b)"
)
_STATEMENT = re.compile(
    r"^((?:the|my|a|an|your|our|some) .+?) (?:is|are|was|sits|stands|lies) "
    r"((?:on|in|inside|next to|beside|near|by|under|at) .+)$"
)
_SENTENCES = re.compile(r"[.!?;:\n]+")
_NEGATED_ONE = re.compile(
    r",?\s*(?:but |and )?(?:any(?:thing)? but|any (?:except|other than)|(?:that|which) (?:is|are) not|not|"
    r"except(?: for)?|other than|apart from) "
    r"(?=(?:the|a|that|this)\b)"
)
_OTHER_ONE = re.compile(r"^not the ((?:\w+ )*?)(\w+), (?:but )?the other one\b")


@dataclass(frozen=True)
class Reading:
    """An instruction read: its clauses in the order to do them, and the typos read as known words."""

    clauses: tuple[str, ...]
    corrected: tuple[tuple[str, str], ...] = ()


def read(text: str, view: MapView) -> Reading:
    """The instruction as imperative clauses ("bring me the cup on the table", "mention a plate on the sofa");
    remembered per view, since a plan and its validation read the same instruction several times."""
    readings = _READINGS.setdefault(view, {})
    if text not in readings:
        readings[text] = _read(text, view)
    return readings[text]


def _read(text: str, view: MapView) -> Reading:
    text = re.sub(r"\s[-–—]+\s(?=(?:not|but|except|any)\b)", ", ", text.lower())  # "the cup - not the red one"
    text = re.sub(r"\s[-–—]+\s|—", ". ", text).replace("’", "'").replace("-", " ")  # a dash ends a sentence
    text = re.sub(r"[^a-z0-9',.!?;:\n ]+", " ", text)
    for pattern, full in _CONTRACTIONS.items():
        text = re.sub(pattern, full, text)
    text = _FILLERS.sub(_drop_filler, " " + _SO_IT_IS.sub("", text) + " ")  # before typos: no neighbours
    text, corrected = _correct(text, view)
    colours = "|".join(sorted(view.synonyms.colours, key=len, reverse=True))
    clauses: list[str] = []
    for sentence in _SENTENCES.split(text):
        clauses.extend(_clauses(sentence, colours))
    return Reading(tuple(c for c in clauses if c), tuple(corrected))


def _clauses(sentence: str, colours: str) -> list[str]:
    s = _tidy(_FILLERS.sub(_drop_filler, " " + _SO_IT_IS.sub("", sentence) + " "))
    s = _OTHER_ONE.sub(r"mention the \2 but not the \1\2", s)
    s = re.sub(rf"\b(\w+) (?:that|which) (?:is|are) not ({colours})\b", r"\1 but not the \2 one", s)
    s = re.sub(rf"\b(\w+) (?:that|which) (?:is|are|looks|seems) ({colours})\b", r"\2 \1", s)
    s = _NEGATED_ONE.sub(" but not ", s)
    s = _GO_AND_VERB.sub("", s)
    s = _RELATIVE.sub("", s)
    s = _REDUCED.sub("", s)
    s = re.sub(r"\bon top of\b|\bat the top of\b|\bontop of\b", "on", s)
    s = re.sub(_PARTICLE, "", s)
    s = _SO_IT_IS.sub("", s)
    s = _GOES.sub(r"put \1 \2 ", s)
    s = _WANT_DONE.sub(r"move \1 \2 ", s)
    s = _tidy(s)
    for pattern, swap in ((_ORDER_BEFORE, True), (_ORDER_AFTER, False)):
        m = pattern.match(_strip(s))
        if m is not None:
            first, second = (m.group(2), m.group(1)) if swap else (m.group(1), m.group(2))
            return _clauses(first, colours) + _clauses(second, colours)
    for pattern, swap in ((_INFIX_BEFORE, False), (_INFIX_AFTER, True)):
        m = pattern.match(_strip(s))
        if m is not None and m.group(2).split()[0] in {*VERBS, "i", "you", "going", "having"}:
            first, second = (m.group(2), m.group(1)) if swap else (m.group(1), m.group(2))
            return _clauses(first, colours) + _clauses(second, colours)
    out: list[str] = []
    for part in _SEPARATORS.split(s):
        clause = _imperative(_strip(part))
        if clause:
            out.append(clause)
    return out


def _tidy(s: str) -> str:
    return " ".join(s.replace(" ,", ",").split()).strip(" ,")


def _strip(s: str) -> str:
    """Fillers anywhere, lead-ins at the start, repeated until nothing changes."""
    previous = None
    s = _tidy(s)
    while previous != s:
        previous = s
        s = _tidy(_FILLERS.sub(_drop_filler, f" {s} "))
        s = _tidy(_LEAD_INS.sub("", s))
    return s


def _imperative(clause: str) -> str:
    """A clause as an imperative with its verb in the base form: "i walk to the kitchen" -> "walk to the
    kitchen", "would you mind bringing" -> "bring", "there is a plate" -> "mention a plate"."""
    if not clause:
        return ""
    m = _EXISTENTIAL.match(clause)
    if m is not None:
        return "mention " + clause[m.end() :]
    m = _STATEMENT.match(clause)
    if m is not None and not clause.startswith(("where", "which")):
        return f"mention {m.group(1)} {m.group(2)}"
    m = _SUBJECT.match(clause)
    if (
        m is not None
        and (m.group(1) in VERBS or m.group(1) in UNDOABLE)
        and VERBS.get(m.group(1)) not in ("need", "want")
    ):
        clause = clause[m.end() :]
    m = _GO_AND.match(clause)
    if m is not None and VERBS.get(m.group(1)) not in (None, "go", "come") and m.group(1) not in ("to", "back"):
        clause = clause[m.end() :]
    words = clause.split()
    if words and words[0] in VERBS and VERBS[words[0]] not in ("need", "want"):
        words[0] = VERBS[words[0]]
    return " ".join(words)


# --------------------------------------------------------------------------- typos


def _correct(text: str, view: MapView) -> tuple[str, list[tuple[str, str]]]:
    """Each word neither the grammar nor the map knows, read as the known word within one edit (two from 7
    letters on); ties are settled by the neighbours, fillers skipped (after "the" or a colour, or before a
    label, a word of the map)."""
    content, known = _vocabulary(view)
    corrected: list[tuple[str, str]] = []
    parts = re.split(r"([a-z']+)", text)  # words at odd indices
    words = parts[1::2]
    for k, word in enumerate(words):
        if word in content:
            words[k] = content[word]
            continue
        if word in known or view.synonyms.singular(word) in known or len(word) < 3:
            continue
        before = next((w for w in reversed(words[:k]) if w not in FILLER_WORDS), "")
        after = next((w for w in words[k + 1 :] if w not in FILLER_WORDS), "")
        names = view.synonyms.names
        mapword = (
            before in DETERMINERS
            or before in view.synonyms.colours
            or before in ("is", "are", "looks", "seems")
            or after in names
            or view.synonyms.singular(after) in names
        )
        best = _closest(word, known, 2 if len(word) >= 7 else 1, content, mapword, after in DETERMINERS)
        if best is not None:
            words[k] = content.get(best, best)
            corrected.append((word, words[k]))
    parts[1::2] = words
    return "".join(parts), corrected


def _closest(
    word: str, known: tuple[str, ...], max_edits: int, content: dict[str, str], mapword: bool, before_the: bool
) -> str | None:
    """The known word within ``max_edits``. Among equally close ones: the map's words when the neighbours say
    a map word stands here (``mapword``), else the grammar's; before "the", a preposition; then two letters
    swapped; then verbs; then any word but verbs of what no skill does; then a letter dropped or doubled; then
    a neighbouring key hit; then the same first letter; a tie left is none."""
    found = process.extract(word, known, scorer=DamerauLevenshtein.distance, score_cutoff=max_edits, limit=8)
    if not found:
        return None
    best = min(d for _, d, _ in found)
    tied = sorted({c for c, d, _ in found if d == best})
    keeps: tuple[Callable[[str], bool], ...] = (
        (lambda c: c in content) if mapword else (lambda c: c not in content),
        lambda c: c in PREPOSITIONS or not before_the,
        lambda c: sorted(c) == sorted(word),  # two letters swapped
        lambda c: c in VERBS,
        lambda c: c not in UNDOABLE,
        lambda c: abs(len(c) - len(word)) == 1,
        lambda c: _neighbour_key(c, word),
        lambda c: c == "onto" or c not in PREPOSITIONS,
        lambda c: c[0] == word[0],
    )
    for keep in keeps:
        if len({content.get(c, c) for c in tied}) > 1:
            tied = [c for c in tied if keep(c)] or tied
    return tied[0] if len({content.get(c, c) for c in tied}) == 1 else None


PREPOSITIONS = frozenset({"on", "onto", "in", "into", "to", "at", "by", "from", "near", "beside", "under", "upon"})


def _drop_filler(m: re.Match[str]) -> str:
    """A filler goes with the commas around it, but a comma only before it separated two clauses."""
    said = m.group(0).strip()
    return ", " if said.startswith(",") and not said.endswith(",") else " "


FILLER_WORDS = frozenset(
    {"um", "umm", "uh", "uhh", "er", "erm", "hmm", "uhm", "so", "well", "like", "okay", "ok", "oh", "ah"}
)
_QWERTY = ("qwertyuiop", "asdfghjkl", "zxcvbnm")
_KEY_AT = {ch: (r, c) for r, row in enumerate(_QWERTY) for c, ch in enumerate(row)}


def _neighbour_key(candidate: str, word: str) -> bool:
    """Whether ``word`` is ``candidate`` with one letter replaced by a key next to it ("coyld" for "could")."""
    if len(candidate) != len(word):
        return False
    diff = [(a, b) for a, b in zip(candidate, word, strict=True) if a != b]
    if len(diff) != 1 or diff[0][0] not in _KEY_AT or diff[0][1] not in _KEY_AT:
        return False
    (r1, c1), (r2, c2) = _KEY_AT[diff[0][0]], _KEY_AT[diff[0][1]]
    return abs(r1 - r2) <= 1 and abs(c1 - c2) <= 1


def _vocabulary(view: MapView) -> tuple[dict[str, str], tuple[str, ...]]:
    """The map's words (labels and their names, colours as the map holds them, rooms; "livingroom" ->
    "living room") and every known word; once per view."""
    found = _VOCABULARIES.get(view)
    if found is None:
        names = tuple(sorted(view.synonyms.names))
        rooms = tuple(sorted(view.room_names()))
        labels = tuple(sorted(view.labels()))
        found = _vocabulary_of(names, rooms, labels, tuple(sorted(view.synonyms.colours.items())))
        _VOCABULARIES[view] = found
    return found


_VOCABULARIES: WeakKeyDictionary[MapView, tuple[dict[str, str], tuple[str, ...]]] = WeakKeyDictionary()
_READINGS: WeakKeyDictionary[MapView, dict[str, Reading]] = WeakKeyDictionary()


@cache
def _vocabulary_of(
    names: tuple[str, ...], rooms: tuple[str, ...], labels: tuple[str, ...], colours: tuple[tuple[str, str], ...]
) -> tuple[dict[str, str], tuple[str, ...]]:
    content: dict[str, str] = {}
    for phrase in (*names, *rooms, *labels):
        for word in phrase.split():
            content.setdefault(word, word)
    content.update(dict(colours))
    content.update({room.replace(" ", ""): room for room in rooms if " " in room})
    known = tuple(sorted(GRAMMAR | set(content)))
    return content, known
