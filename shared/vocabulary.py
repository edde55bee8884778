"""The label, predicate and colour vocabularies the simulator, the model and the map share."""

from __future__ import annotations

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
