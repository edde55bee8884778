"""Where a search for a lost target looks, and how a replan refers to an object that moved (pure)."""

from __future__ import annotations

import msgspec
import pytest

from services.planner.grounding import GroundingError
from services.planner.mapview import MapView
from services.planner.request import PlanRequest
from services.planner.rules import RulesBackend
from services.planner.search import SEARCHED_LABELS, search_places, search_steps
from services.planner.worldmap import LOOK_HEIGHT_M, LOOK_WIDTH_M, furniture_of, landmarks, look_heights, map_from_world
from shared.world import load_world
from tests.planner.golden import snapshot


def test_places_start_in_the_last_room_nearest_first_then_the_rest() -> None:
    view = MapView(snapshot("apartment"))
    places = search_places(view, [], (1.7, 2.1), "kitchen", limit=10)
    assert [p.id for p in places[:2]] == ["table-1", "counter-1"]
    assert {p.label for p in places} == {"table", "counter", "shelf", "desk", "cabinet", "sofa", "bed"}
    rest = [view.room_of(p) for p in places[2:]]
    assert "kitchen" not in rest and len(places) == 8
    assert [s.skill for s in search_steps(places[:2])] == ["GOTO", "LOOK_AT", "GOTO", "LOOK_AT"]
    assert len(search_places(view, [], None, None, limit=3)) == 3


def test_with_world_landmarks_only_they_are_searched_not_the_maps_furniture() -> None:
    world_map = map_from_world(load_world("apartment"), 0)
    landmarks = [o for o in world_map.objects if o.label in ("table", "counter", "shelf", "desk", "cabinet")]
    view = MapView(snapshot("apartment"))  # its own tables and shelves (ids table-1, shelf-1, ...)
    places = search_places(view, landmarks, (2.3, 1.5), "kitchen", limit=20)
    ids = [p.id for p in places]
    assert ids[:3] == ["kitchen_table", "kitchen_shelf", "kitchen_counter"]  # the kitchen, nearest first
    assert sorted(ids) == sorted(lm.id for lm in landmarks)


@pytest.mark.parametrize("world", ["apartment", "office", "hospital"])
def test_the_tour_visits_every_support_and_finishes_a_room_before_the_next(world: str) -> None:
    w = load_world(world)
    view = MapView(map_from_world(w, 0))
    known = landmarks(w)
    x, y, _ = w.robot.pose  # no room given: the tour starts at the place nearest the robot
    places = search_places(view, known, (x, y), None, limit=50)
    assert sorted(p.id for p in places) == sorted(f.id for f in known if f.label in SEARCHED_LABELS)
    rooms = [view.room_of(p) for p in places]
    runs = [r for i, r in enumerate(rooms) if i == 0 or r != rooms[i - 1]]
    assert len(runs) == len(set(runs)), f"a room is visited twice: {runs}"
    assert {"chair", "bed"} & {p.label for p in places}  # people leave things on seats and beds too
    assert len(search_places(view, known, (x, y), None, limit=4)) == 4


def _moved_bottle_view() -> MapView:
    snap = snapshot("apartment")
    objects = [
        msgspec.structs.replace(o, position=[8.7, 2.4, 1.12], room="living") if o.id == "bottle-1" else o
        for o in snap.objects
    ]
    return MapView(msgspec.structs.replace(snap, objects=objects, relations=[]))


def test_the_tracked_object_stays_the_referent_after_it_moved_rooms() -> None:
    view = _moved_bottle_view()
    instruction = "bring me the blue bottle from the kitchen"
    with pytest.raises(GroundingError):
        RulesBackend().propose(PlanRequest(instruction, view), [])
    plan = RulesBackend().propose(PlanRequest(instruction, view, tracked="bottle-1"), [])
    assert plan.steps[1].skill == "PICK" and plan.steps[1].target == "bottle-1"


def test_a_lost_target_may_be_replaced_only_by_a_match_first_seen_since_the_task_started() -> None:
    snap = snapshot("apartment")
    red = next(o for o in snap.objects if o.id == "bottle-2")  # living room; the instruction says kitchen
    view = MapView(msgspec.structs.replace(snap, objects=[o for o in snap.objects if o.id != "bottle-1"]))
    instruction = "bring me the red bottle from the kitchen"
    with pytest.raises(GroundingError):
        RulesBackend().propose(PlanRequest(instruction, view), [])
    # known before the task started: another bottle, not the one that left the kitchen
    with pytest.raises(GroundingError, match="no such object has appeared"):
        RulesBackend().propose(PlanRequest(instruction, view, new_since_ns=red.first_seen_ns + 1), [])
    plan = RulesBackend().propose(PlanRequest(instruction, view, new_since_ns=red.first_seen_ns), [])
    assert plan.steps[1].target == red.id
    missing = msgspec.structs.replace(red, state="missing")
    gone = MapView(msgspec.structs.replace(snap, objects=[missing if o.id == red.id else o for o in snap.objects]))
    with pytest.raises(GroundingError):
        RulesBackend().propose(PlanRequest(instruction, gone, new_since_ns=0), [])


def test_a_new_object_of_only_a_similar_colour_is_never_planned_for_a_lost_target() -> None:
    # the blue bottle left the kitchen (and the map); a blue bottle the map knew before the task stands in
    # the bedroom, another bottle; one read purple appeared in the living room during the search. Neither is
    # planned as the lost one, whether or not similar colours are allowed: the executor asks the user instead
    snap = snapshot("apartment")
    lost = next(o for o in snap.objects if o.id == "bottle-1")
    since = lost.last_seen_ns + 1
    other = msgspec.structs.replace(lost, id="bottle-8", room="bedroom", position=[2.0, 7.5, 0.8])
    new = msgspec.structs.replace(lost, id="bottle-9", attributes={"colour": "purple"}, room="living",
                                  position=[8.7, 2.4, 1.12], first_seen_ns=since)  # fmt: skip
    objects = [o for o in snap.objects if o.id != lost.id]
    view = MapView(msgspec.structs.replace(snap, objects=[*objects, other, new], relations=[]))
    instruction = "bring me the blue bottle from the kitchen"
    for similar in (False, True):
        with pytest.raises(GroundingError, match="no such object has appeared since it was lost"):
            RulesBackend().propose(PlanRequest(instruction, view, new_since_ns=since, similar_colours=similar), [])


def test_the_tracked_object_is_kept_even_when_its_colour_reads_differently() -> None:
    snap = snapshot("apartment")
    objects = [
        msgspec.structs.replace(o, attributes={"colour": "purple"}, room="living", position=[8.7, 2.4, 1.12])
        if o.id == "bottle-1"
        else o
        for o in snap.objects
    ]
    view = MapView(msgspec.structs.replace(snap, objects=objects, relations=[]))
    plan = RulesBackend().propose(
        PlanRequest("bring me the blue bottle from the kitchen", view, tracked="bottle-1"), []
    )
    assert plan.steps[1].target == "bottle-1"


def test_a_tall_shelf_is_looked_at_board_by_board_from_one_approach() -> None:
    w = load_world("apartment")
    view = MapView(map_from_world(w, 0))
    shelf = next(f for f in w.furniture if f.id == "living_shelf")  # boards at 0.08, 0.65, 1.23 and 1.8 m
    boards = [s.centre[2] for s in shelf.supports()]
    assert look_heights(boards) == [0.18, 0.75, 1.33]  # the top board, 0.4 m above the camera, cannot be seen into
    assert look_heights(boards, camera_height_m=1.7) == [0.18, 0.75, 1.33, 1.9]  # a taller robot sees it
    assert look_heights([0.5, 0.7, 1.3]) == [0.7, 1.4]  # boards within LOOK_SPAN_M share a look
    assert look_heights([0.75]) == [0.75] and look_heights([1.2]) == [LOOK_HEIGHT_M] and look_heights([1.9]) == []
    places = search_places(view, landmarks(w), (9.3, 2.0), "living_room", limit=50)
    ids = [p.id for p in places]
    at = ids.index("living_shelf")
    assert ids[at + 1 : at + 3] == ["living_shelf@0.8m", "living_shelf@1.3m"]
    assert [p.position[2] for p in places[at : at + 3]] == [0.18, 0.75, 1.33]
    steps = [(s.skill, s.target) for s in search_steps(places)]
    k = steps.index(("LOOK_AT", "living_shelf"))
    assert steps[k - 1] == ("GOTO", "living_shelf") and steps[k + 1] == ("LOOK_AT", "living_shelf@0.8m")
    assert sum(skill == "GOTO" for skill, _ in steps) == len({p.id.split("@")[0] for p in places})


def test_a_long_surface_is_looked_at_in_parts_along_its_length() -> None:
    w = load_world("hospital")
    shelf = w.furniture_by_id()["store_shelf_a"]  # 2 m long, turned -90 degrees: its length runs along map y
    parts = [m for m in landmarks(w) if furniture_of(m.id) == "store_shelf_a" and "@" not in m.id]
    assert [m.id for m in parts] == ["store_shelf_a/1", "store_shelf_a/2"]
    ys = sorted(m.position[1] for m in parts)
    assert all(m.position[0] == pytest.approx(shelf.position[0]) for m in parts)
    assert ys == pytest.approx([shelf.position[1] - 0.5, shelf.position[1] + 0.5])
    assert all(m.extent[:2] == pytest.approx([0.35, 1.0]) for m in parts)
    for name in ("apartment", "office", "hospital"):  # as few parts as cover each piece, none longer than a look
        world = load_world(name)
        for f in world.furniture:
            n = len({m.id.split("@")[0] for m in landmarks(world) if furniture_of(m.id) == f.id})
            length = max(f.size[0], f.size[1])
            assert length / n <= LOOK_WIDTH_M and (n == 1 or length / (n - 1) > LOOK_WIDTH_M), (f.id, n)
