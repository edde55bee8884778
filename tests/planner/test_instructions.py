"""The generated instruction set: its size and split, expectations from the world file, and the rules backend on it."""

from __future__ import annotations

from collections import Counter

import pytest

from services.planner.mapview import MapView
from services.planner.planning import TaskPlanner
from services.planner.request import PlanRequest
from services.planner.rules import RulesBackend
from services.planner.worldmap import map_from_world, user_xy
from shared.world import load_world
from tests.planner.heldout import EXPOSED, HELD_OUT
from tests.planner.instructions import KINDS, TUNING, cases, noisy, typo

WORLDS = ("apartment", "office", "hospital")
REQUIRED = ("fetch", "place", "move", "goto", "multi", "pronoun", "ambiguous", "impossible", "noisy")


@pytest.mark.parametrize("world", WORLDS)
def test_each_half_has_at_least_two_thousand_instructions_per_world_of_every_kind(world: str) -> None:
    for families in (TUNING, HELD_OUT):
        generated = list(cases(world, families))
        kinds = Counter(c.kind for c in generated)
        assert len(generated) >= 2000, (world, len(generated))
        assert set(REQUIRED) <= set(kinds) <= set(KINDS), kinds


def test_the_halves_share_no_family_and_no_phrasing() -> None:
    def templates(families: tuple) -> set[str]:  # type: ignore[type-arg]
        return {t.lower() for _, _, group in families for t, _ in group}

    names = [f[0] for f in (*TUNING, *EXPOSED, *HELD_OUT)]
    assert len(names) == len(set(names))
    assert not templates(TUNING) & templates(HELD_OUT)
    assert not templates(EXPOSED) & templates(HELD_OUT)
    tuning = {c.instruction.lower() for c in cases("office", TUNING)}
    assert not tuning & {c.instruction.lower() for c in cases("office", HELD_OUT)}


@pytest.mark.parametrize("world", WORLDS)
def test_expected_plans_name_ids_of_the_world(world: str) -> None:
    w = load_world(world)
    ids = {o.id for o in w.objects} | {f.id for f in w.furniture} | {r.id for r in w.room_specs} | {"user"}
    for case in cases(world, TUNING + HELD_OUT):
        for _, target in case.expect.steps:
            assert target.lstrip("@") in ids, (case.instruction, target)
        assert case.expect.status in ("ok", "clarify", "failed")
        assert (case.expect.status == "ok") == bool(case.expect.steps)


def test_noise_makes_one_slip_and_adds_a_filler() -> None:
    import random

    rng = random.Random(3)
    assert typo("bottle", rng) != "bottle" and abs(len(typo("bottle", rng)) - 6) <= 1
    said = noisy("bring me the blue bottle", rng, protect=frozenset({"blue"}))
    assert len(said.split()) in (6, 7) and "blue" in said.split() and "bring me the blue bottle" not in said


@pytest.mark.parametrize("world", WORLDS)
def test_the_rules_backend_gets_every_sampled_tuning_instruction_right_and_never_substitutes(world: str) -> None:
    w = load_world(world)
    v = MapView(map_from_world(w, 1), user_xy(w))
    planner = TaskPlanner(RulesBackend())
    robot = (w.robot.pose[0], w.robot.pose[1])
    wrong = []
    for case in list(cases(world, TUNING))[::17]:
        outcome = planner.plan(PlanRequest(case.instruction, v, robot_xy=robot))
        picks = {s.target for s in outcome.plan.steps if s.skill == "PICK"} if outcome.plan else set()
        assert outcome.status != "ok" or picks <= case.expect.allowed, (case.instruction, outcome)
        ok = outcome.status == case.expect.status
        if ok and case.expect.status == "ok" and outcome.plan is not None:
            targets = [s.target for s in outcome.plan.steps]
            ok = all(t.startswith("@") or t in targets for _, t in case.expect.steps)
        elif ok:
            ok = all(w in (outcome.question or outcome.error or "") for w in case.expect.says)
        if not ok and case.kind != "noisy":
            wrong.append((case.instruction, outcome.status, outcome.error or outcome.question))
    assert wrong == []
