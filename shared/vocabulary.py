"""The label, predicate and colour vocabularies the simulator, the model and the map share."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path

# Small objects a person moves and the robot can pick.
OBJECT_CLASSES: tuple[str, ...] = (
    "bottle",
    "cup",
    "mug",
    "bowl",
    "plate",
    "apple",
    "banana",
    "book",
    "phone",
    "remote",
    "box",
    "plant",
)

# Furniture: static, offers support surfaces.
FURNITURE_CLASSES: tuple[str, ...] = (
    "table",
    "counter",
    "shelf",
    "desk",
    "sofa",
    "bed",
    "chair",
    "cabinet",
)

# Amorphous background regions of the panoptic segmentation.
STUFF_CLASSES: tuple[str, ...] = ("floor", "wall")

THING_CLASSES: tuple[str, ...] = OBJECT_CLASSES + FURNITURE_CLASSES
CLASSES: tuple[str, ...] = THING_CLASSES + STUFF_CLASSES

# Directed subject -> object predicates, computed from geometry in the simulator.
PREDICATES: tuple[str, ...] = ("on", "next to", "in front of", "inside")

# Colour attribute names, in the order of the perception service's hue bins.
COLOURS: tuple[str, ...] = (
    "red",
    "orange",
    "yellow",
    "green",
    "blue",
    "purple",
    "pink",
    "brown",
    "black",
    "white",
    "grey",
)


# --------------------------------------------------------------------------- names people use

SYNONYMS_FILE = Path(__file__).with_name("synonyms.toml")


@dataclass(frozen=True)
class Synonyms:
    """What people call the labels a map holds, read from ``synonyms.toml`` files.

    ``names`` maps every known name (lower case, singular, words separated by one space) to its
    canonical label; ``close`` holds the labels offered, as a question, when a label is absent."""

    names: Mapping[str, str]
    close: Mapping[str, frozenset[str]]
    furniture: frozenset[str]
    surfaces: frozenset[str]
    colours: Mapping[str, str]
    plurals: Mapping[str, str]

    def canonical(self, label: str) -> str:
        """The canonical form of a label or name ("Refrigerator" -> "fridge", "cups" -> "cup");
        a name the files do not list is returned normalised and singular, so open labels still compare."""
        name = " ".join(label.lower().replace("_", " ").replace("-", " ").split())
        if name in self.names:
            return self.names[name]
        words = name.split()
        if words:
            single = " ".join([*words[:-1], self.singular(words[-1])])
            return self.names.get(single, single)
        return name

    def same(self, a: str, b: str) -> bool:
        """Whether two labels or names denote the same class."""
        return self.canonical(a) == self.canonical(b)

    def singular(self, word: str) -> str:
        """``cups`` -> ``cup``, ``shelves`` -> ``shelf``; short words and ``-ss`` words are kept."""
        if word in self.plurals:
            return self.plurals[word]
        if word in self.names or word in self.colours:
            return word
        if word.endswith("ies") and len(word) > 4:
            return word[:-3] + "y"
        if word.endswith(("ches", "shes", "xes", "sses")):
            return word[:-2]
        if word.endswith("s") and not word.endswith(("ss", "us", "is")) and len(word) > 3:
            return word[:-1]
        return word

    def is_furniture(self, label: str) -> bool:
        """Furniture cannot be carried: the shared FURNITURE_CLASSES plus the files' ``[furniture]``."""
        return self.canonical(label) in self.furniture

    def close_labels(self, label: str) -> frozenset[str]:
        return self.close.get(self.canonical(label), frozenset())


def _names(word: str) -> str:
    return " ".join(word.lower().replace("-", " ").split())


def load_synonyms(*extra: Path) -> Synonyms:
    """The shipped ``synonyms.toml`` merged with a deployment's files (later files add names and may
    rename; a malformed file raises ValueError naming it)."""
    names: dict[str, str] = {label: label for label in THING_CLASSES}
    close: dict[str, set[str]] = {}
    furniture: set[str] = set(FURNITURE_CLASSES)
    surfaces: set[str] = set()
    colours: dict[str, str] = {c: c for c in COLOURS}
    plurals: dict[str, str] = {}
    for path in (SYNONYMS_FILE, *extra):
        try:
            data = tomllib.loads(Path(path).read_text())
            for label, others in data.get("synonyms", {}).items():
                canonical = _names(label)
                names[canonical] = canonical
                names.update({_names(o): canonical for o in others})
            for label, others in data.get("close", {}).items():
                close.setdefault(_names(label), set()).update(_names(o) for o in others)
            furniture.update(_names(x) for x in data.get("furniture", {}).get("labels", []))
            surfaces.update(_names(x) for x in data.get("surfaces", {}).get("labels", []))
            colours.update({_names(k): _names(v) for k, v in data.get("colours", {}).items()})
            plurals.update({_names(k): _names(v) for k, v in data.get("plurals", {}).items()})
        except (OSError, tomllib.TOMLDecodeError, AttributeError, TypeError) as e:
            raise ValueError(f"{path}: not a synonyms file ({e})") from e
    return Synonyms(
        names=names,
        close={k: frozenset(v) for k, v in close.items()},
        furniture=frozenset(furniture),
        surfaces=frozenset(surfaces),
        colours=colours,
        plurals=plurals,
    )


@cache
def shipped_synonyms() -> Synonyms:
    """The shipped file alone, read once."""
    return load_synonyms()


def canonical_label(label: str, synonyms: Synonyms | None = None) -> str:
    """The canonical label of a detector's, map's or person's name for a thing ("telephone" -> "phone");
    the map store and detector label maps use it so a label compares equal all the way to the plan."""
    return (synonyms or shipped_synonyms()).canonical(label)
