"""People who move things: a seeded process that moves, removes and adds objects at scenario rates."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from shared.vocabulary import COLOURS, OBJECT_CLASSES


@dataclass(frozen=True)
class DisturberRates:
    """Mean events per simulated minute, and how often a move picks the object a task is after."""

    move_per_min: float = 0.0
    remove_per_min: float = 0.0
    add_per_min: float = 0.0
    task_target_probability: float = 0.0  # a move takes the object nearest the latest pick/navigate target
    task_target_radius_m: float = 1.5
    start_after_s: float = 0.0
    min_objects: int = 3  # removals stop at this many objects
    unseen_only: bool = False  # moves and removals take only objects the robot's camera does not see
    stand_per_min: float = 0.0  # a person comes to stand in front of a piece of furniture ...
    stand_s: float = 20.0  # ... for this long


@dataclass(frozen=True)
class Disturbance:
    """One change a person makes: move (to a random support), remove, add (a random object), or stand in front
    of a piece of furniture for ``DisturberRates.stand_s`` (hiding what is on it from the camera)."""

    kind: Literal["move", "remove", "add", "stand"]
    object_id: str | None = None  # move, remove; stand: the furniture
    label: str | None = None  # add
    colour: str | None = None  # add
    targeted: bool = False  # the move took the object a task is after


class World(Protocol):
    """What the disturber needs to see of the simulation."""

    def movable_objects(self) -> list[tuple[str, tuple[float, float, float]]]: ...

    def current_task_target(self) -> tuple[float, float] | None: ...

    def in_view(self, point: tuple[float, float, float]) -> bool: ...

    def furniture_ids(self) -> list[str]: ...


class Disturber:
    """Draws disturbances each step from a Poisson process; all randomness from ``rng``."""

    def __init__(self, rates: DisturberRates, rng: np.random.Generator) -> None:
        self.rates = rates
        self.rng = rng

    def step(self, now_s: float, dt_s: float, world: World) -> list[Disturbance]:
        r = self.rates
        # draw every step, so the random stream does not depend on whether an event is possible
        u = self.rng.random(3)
        choice = self.rng.random(3)
        if now_s < r.start_after_s:
            return []
        out: list[Disturbance] = []
        objects = world.movable_objects()
        if r.unseen_only:
            objects = [o for o in objects if not world.in_view(o[1])]
        if objects and u[0] < 1.0 - math.exp(-r.move_per_min * dt_s / 60.0):
            target = world.current_task_target()
            picked: str | None = None
            if target is not None and choice[0] < r.task_target_probability:
                d = [math.hypot(p[0] - target[0], p[1] - target[1]) for _, p in objects]
                k = int(np.argmin(d))
                if d[k] <= r.task_target_radius_m:
                    picked = objects[k][0]
            targeted = picked is not None
            if picked is None:
                picked = objects[int(choice[1] * len(objects)) % len(objects)][0]
            out.append(Disturbance("move", picked, targeted=targeted))
        if len(objects) > r.min_objects and u[1] < 1.0 - math.exp(-r.remove_per_min * dt_s / 60.0):
            out.append(Disturbance("remove", objects[int(choice[2] * len(objects)) % len(objects)][0]))
        if u[2] < 1.0 - math.exp(-r.add_per_min * dt_s / 60.0):
            label = str(self.rng.choice(OBJECT_CLASSES))
            out.append(Disturbance("add", label=label, colour=str(self.rng.choice(COLOURS))))
        if r.stand_per_min > 0.0:  # (draws only then, so scenarios without people keep their random stream)
            u_stand, pick = self.rng.random(2)
            furniture = world.furniture_ids()
            if furniture and u_stand < 1.0 - math.exp(-r.stand_per_min * dt_s / 60.0):
                out.append(Disturbance("stand", furniture[int(pick * len(furniture)) % len(furniture)]))
        return out
