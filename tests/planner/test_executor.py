"""Executor + controller over a real Zenoh router, a scripted robot peer and the golden-map HTTP stand-in."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import msgspec
import pytest

from services.planner.clients import HttpMapClient, ZenohRobotLink
from services.planner.executor import Executor
from services.planner.executor_config import ExecutorConfig
from services.planner.explainer import RulesExplainer
from services.planner.mapview import MapView
from services.planner.planning import TaskPlanner
from services.planner.request import PlanRequest
from services.planner.rules import RulesBackend
from services.planner.skill_planner import Geometry, SkillPlanner
from services.planner.store import TaskStore
from services.planner.tasks import TERMINAL, TaskBook, TaskRecord
from shared.bus import Bus, TypedPublisher
from shared.config import CommonSettings, ZenohSettings
from shared.messages import ActionGoal, MapEvent, MapObject
from shared.topics import ACTION_FEEDBACK, ACTION_RESULT, DETECTIONS, MAP_EVENTS, STATE
from tests.planner.golden import scene, snapshot
from tests.planner.map_server import GoldenMapServer
from tests.planner.robot_peer import ScriptedRobot
from tests.shared.factories import detections

pytestmark = pytest.mark.integration
USER = scene("apartment")["user_xy"]


def bus(router: str) -> Bus:
    return Bus.open(CommonSettings(zenoh=ZenohSettings(mode="client", connect=[router])))


class Planner:
    """The executor wired exactly as service.py does, minus HTTP, on its own Zenoh session."""

    def __init__(self, router: str, map_url: str, db: Path, config: ExecutorConfig | None = None) -> None:
        self.stack = ExitStack()
        self.bus = self.stack.enter_context(bus(router))
        self.map = HttpMapClient(map_url)
        self.book = TaskBook(TaskStore(db))
        self.planner = TaskPlanner(RulesBackend())
        self.executor = Executor(
            self.book,
            self.planner,
            SkillPlanner(Geometry()),
            RulesExplainer(),
            self.map,
            ZenohRobotLink(self.bus),
            USER,
            config or ExecutorConfig(result_grace_s=2.0, reconcile_s=3.0, look_settle_s=1.0),
        )
        for topic in (ACTION_RESULT, ACTION_FEEDBACK, STATE, MAP_EVENTS, DETECTIONS):
            self.bus.subscribe(topic, self.executor.post)  # type: ignore[arg-type]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.executor.run, args=(self.stop,), daemon=True)
        self.thread.start()

    def submit(self, instruction: str) -> str:
        view = MapView(self.map.snapshot(), USER)
        outcome = self.planner.plan(PlanRequest(instruction, view, robot_xy=(3.0, 1.0)))
        assert outcome.plan is not None, outcome
        task = self.book.create(instruction, "rules", outcome.plan.steps)
        self.executor.submit(task.id)
        return task.id

    def wait(self, task_id: str, until: Callable[[TaskRecord], bool], timeout_s: float = 20.0) -> TaskRecord:
        deadline = time.monotonic() + timeout_s
        seq = 0
        while time.monotonic() < deadline:
            task = self.book.get(task_id)
            assert task is not None
            if until(task):
                return task
            events = self.book.wait_events(task_id, seq, 0.2)
            seq = events[-1].seq if events else seq
        raise AssertionError(f"task never reached the condition: {self.book.get(task_id)}")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        self.map.close()
        self.stack.close()


@pytest.fixture
def world(module_router: str, tmp_path: Path) -> Iterator[dict]:  # type: ignore[type-arg]
    with GoldenMapServer(snapshot("apartment")) as maps, bus(module_router) as robot_bus:
        yield {"router": module_router, "maps": maps, "robot_bus": robot_bus, "db": tmp_path / "planner.sqlite3"}


def ended(task: TaskRecord) -> bool:
    return task.state in TERMINAL


def test_a_delivery_runs_every_goal_with_map_geometry(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"])
    planner = Planner(world["router"], world["maps"].url, world["db"])
    try:
        task = planner.wait(planner.submit("bring me the blue bottle"), ended)
        assert task.state == "succeeded", task
        goals = robot.wait_goals(4)
        assert [g.action for g in goals] == ["navigate", "pick", "navigate", "handover"]
        bottle = next(o for o in snapshot("apartment").objects if o.id == "bottle-1")
        assert goals[1].label == "bottle" and goals[1].target is not None
        assert [goals[1].target.x, goals[1].target.y, goals[1].target.z] == bottle.position
        assert all(s.status == "succeeded" and s.goal is not None for s in task.steps)
        assert [e.kind for e in planner.book.events(task.id)].count("step") == 8  # sent + succeeded per step
    finally:
        planner.close()
        robot.close()


def test_a_failed_pick_is_explained_and_replanned_with_a_look(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], fail={"pick": ["no_object_at_target"]})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    try:
        task = planner.wait(planner.submit("bring me the blue bottle"), ended)
        assert task.state == "succeeded" and task.plans == 2, task
        assert task.explanations[0].reason == "no_object_at_target" and task.explanations[0].hint == "look_again"
        assert [s.skill for s in task.current_steps()] == ["GOTO", "LOOK_AT", "PICK", "GOTO", "HANDOVER"]
        assert [g.action for g in robot.goals][2:4] == ["navigate", "look_at"]
    finally:
        planner.close()
        robot.close()


def test_no_path_to_an_approach_pose_replans_with_another_pose(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], fail={"navigate": ["no_path"]})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    try:
        task = planner.wait(planner.submit("pick up the red cup"), ended)
        assert task.state == "succeeded" and task.plans == 2, task
        first, second = (g.target for g in robot.goals if g.action == "navigate")
        assert first is not None and second is not None
        assert math.hypot(first.x - second.x, first.y - second.y) > 0.3
        assert task.explanations[0].reason == "no_path"
    finally:
        planner.close()
        robot.close()


def test_a_target_moved_by_someone_aborts_the_goal_and_replans_to_its_new_place(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    events = world["robot_bus"].publisher(MAP_EVENTS)
    try:
        task_id = planner.submit("bring me the blue bottle")
        first = robot.wait_goals(1)[0]
        old = world["maps"].get()
        bottle = next(o for o in old.objects if o.id == "bottle-1")
        moved = msgspec.structs.replace(bottle, position=[8.7, 2.3, 1.125], room="living")
        objects = [moved if o.id == "bottle-1" else o for o in old.objects]
        world["maps"].set(msgspec.structs.replace(old, revision=old.revision + 1, objects=objects))
        events.put(
            MapEvent(
                revision=old.revision + 1,
                kind="object_moved",
                payload=moved,
                stamp_ns=old.stamp_ns,
                from_position=bottle.position,
                from_room="kitchen",
            )
        )
        task = planner.wait(task_id, ended)
        assert task.state == "succeeded", task
        assert first.goal_id in robot.cancels
        assert task.steps[0].status == "cancelled" or task.steps[0].reason == "target_moved"
        text = task.explanations[0].text
        assert text.startswith("The blue bottle was moved from the kitchen table to the living room shelf")
        regoal = next(g for g in robot.goals[1:] if g.action == "navigate")
        assert regoal.target is not None and abs(regoal.target.x - 8.7) < 0.9 and abs(regoal.target.y - 2.3) < 0.9
        pick = next(g for g in robot.goals if g.action == "pick")
        assert pick.target is not None and pick.target.x == 8.7
    finally:
        planner.close()
        robot.close()


def test_cancel_stops_the_running_goal(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    try:
        task_id = planner.submit("go to the bedroom")
        goal = robot.wait_goals(1)[0]
        planner.executor.cancel(task_id)
        task = planner.wait(task_id, ended)
        assert task.state == "cancelled" and goal.goal_id in robot.cancels
        assert task.steps[0].status == "cancelled"
        queued = planner.book.create("go to the kitchen", "rules", [])
        assert planner.executor.cancel(queued.id).state == "cancelled"
    finally:
        planner.close()
        robot.close()


def test_a_restarted_planner_does_not_resend_a_goal_the_robot_finished(world: dict, tmp_path: Path) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"})
    first = Planner(world["router"], world["maps"].url, world["db"])
    try:
        task_id = first.submit("bring me the blue bottle")
        held = robot.wait_goals(1)[0]
    finally:
        first.close()  # the planner goes away while its goal runs
    robot.release()  # ... and the robot finishes it unobserved
    assert robot.idle.wait(10)
    second = Planner(world["router"], world["maps"].url, world["db"])
    try:
        task = second.wait(task_id, ended)
        assert task.state == "succeeded", task
        ids = [g.goal_id for g in robot.goals]
        assert ids.count(held.goal_id) == 1 and len(ids) == len(set(ids)) == 4
        assert any("finished while the planner was down" in e.message for e in second.book.events(task_id))
    finally:
        second.close()
        robot.close()


def test_a_plan_queued_behind_another_task_is_refreshed_when_it_starts(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    try:
        first = planner.submit("pick up the red cup")  # holds the robot at its first goal
        robot.wait_goals(1)
        second = planner.submit("bring me the red cup")  # planned now: GOTO, PICK, GOTO, HANDOVER
        assert [s.skill for s in (planner.book.get(second) or pytest.fail()).plan] == [
            "GOTO",
            "PICK",
            "GOTO",
            "HANDOVER",
        ]
        robot.release()
        assert planner.wait(first, ended).state == "succeeded"
        task = planner.wait(second, ended)
        assert task.state == "succeeded" and task.plans == 2  # the cup is in the gripper by then
        assert [s.skill for s in task.plan] == ["GOTO", "HANDOVER"]
    finally:
        planner.close()
        robot.close()


def test_the_pick_after_a_look_uses_the_position_the_look_refreshed(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], hold={"look_at"})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    events = world["robot_bus"].publisher(MAP_EVENTS)
    try:
        task_id = planner.submit("bring me the phone")  # std 0.25 m: GOTO, LOOK_AT, PICK, ...
        look = robot.wait_goals(2)[1]
        assert look.action == "look_at"
        robot.release()
        planner.wait(task_id, lambda t: any("waiting for the map" in e.message for e in planner.book.events(t.id)))
        old = world["maps"].get()  # the look has succeeded; the map reports what it saw only now
        phone = next(o for o in old.objects if o.id == "phone-1")
        seen = msgspec.structs.replace(phone, position=[phone.position[0] + 0.06, *phone.position[1:]], std=[0.02] * 3)
        world["maps"].set(msgspec.structs.replace(old, objects=[seen if o.id == "phone-1" else o for o in old.objects]))
        events.put(MapEvent(revision=old.revision + 1, kind="object_updated", payload=seen, stamp_ns=old.stamp_ns))
        task = planner.wait(task_id, ended)
        assert task.state == "succeeded" and task.plans == 1, task
        pick = next(g for g in robot.goals if g.action == "pick")
        assert pick.target is not None and pick.target.x == pytest.approx(seen.position[0])
    finally:
        planner.close()
        robot.close()


def looks(goals: list[ActionGoal]) -> list[ActionGoal]:
    """The look_at goals of LOOK_AT steps (a search's glances left out)."""
    return [g for g in goals if g.action == "look_at" and not g.goal_id.endswith("-glance")]


def take_away(world: dict, events: TypedPublisher[MapEvent], object_id: str) -> MapObject:  # type: ignore[type-arg]
    """Someone took ``object_id``: the map lets it go (snapshot without it, and an ``object_removed`` event)."""
    snap = world["maps"].get()
    obj = next(o for o in snap.objects if o.id == object_id)
    objects = [o for o in snap.objects if o.id != object_id]
    relations = [r for r in snap.relations if object_id not in (r.subject, r.object)]
    world["maps"].set(msgspec.structs.replace(snap, revision=snap.revision + 1, objects=objects, relations=relations))
    events.put(MapEvent(revision=snap.revision + 1, kind="object_removed", payload=obj, stamp_ns=snap.stamp_ns))
    return obj


def lose_the_bottle_during_the_first_goto(
    planner: Planner,
    robot: ScriptedRobot,
    world: dict,
    events: TypedPublisher[MapEvent],  # type: ignore[type-arg]
) -> str:
    """Submit the delivery, take the bottle away while the (held) first GOTO runs, and wait until that
    goal is cancelled (not failed by a scripted result): the executor then searches for the bottle."""
    task_id = planner.submit("bring me the blue bottle")
    first = robot.wait_goals(1)[0]
    take_away(world, events, "bottle-1")
    deadline = time.monotonic() + 10
    while first.goal_id not in robot.cancels and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.goal_id in robot.cancels, "the GOTO towards the vanished bottle was not cancelled"
    return task_id


def test_a_vanished_target_is_searched_for_from_its_last_room_and_found_elsewhere(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate", "look_at"})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    events = world["robot_bus"].publisher(MAP_EVENTS)
    try:
        task_id = planner.submit("bring me the blue bottle from the kitchen")
        robot.wait_goals(1)
        bottle = take_away(world, events, "bottle-1")
        robot.release()
        looks = [g for g in robot.wait_goals(6) if g.action == "look_at"]
        assert looks, robot.goals
        task = planner.book.get(task_id)
        assert task is not None and task.search_plans == [2], task
        first_place = task.current_steps()[1].target
        assert first_place in ("table-1", "counter-1"), task.current_steps()  # its last room first
        # while the robot looks, the bottle turns up on the living-room shelf under a new id
        now = world["maps"].get()
        found = msgspec.structs.replace(  # first seen now: new to the map since the task started
            bottle, id="bottle-9", position=[8.7, 2.4, 1.12], room="living", first_seen_ns=now.stamp_ns
        )
        world["maps"].set(msgspec.structs.replace(now, revision=now.revision + 1, objects=[*now.objects, found]))
        task = planner.wait(task_id, ended)
        assert task.state == "succeeded", task
        assert task.plans == 3 and [s.skill for s in task.current_steps()][:2] == ["GOTO", "PICK"]
        pick = next(g for g in robot.goals if g.action == "pick")
        assert pick.target is not None and (pick.target.x, pick.target.y) == (8.7, 2.4)
    finally:
        planner.close()
        robot.close()


def test_a_search_that_finds_the_target_only_in_another_colour_asks_which_one_and_grasps_nothing(world: dict) -> None:  # type: ignore[type-arg]
    # a purple bottle turns up as soon as the blue one is lost: another colour is another object, so the
    # search looks at all its places for a blue one, then asks the user instead of grasping the purple one.
    # The map stays the same from look to look, so only the first look asks the backend (an LLM call each)
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"})
    config = ExecutorConfig(result_grace_s=2.0, look_settle_s=0.2, search_places=3)
    planner = Planner(world["router"], world["maps"].url, world["db"], config)
    asked: list[bool] = []  # each backend call's similar_colours
    rules = planner.planner.backend

    class Counting:
        name = rules.name

        def propose(self, request: PlanRequest, rejections: list) -> object:  # type: ignore[type-arg]
            asked.append(request.similar_colours)
            return rules.propose(request, rejections)

    planner.planner.backend = Counting()  # type: ignore[assignment]
    events = world["robot_bus"].publisher(MAP_EVENTS)
    try:
        task_id = planner.submit("bring me the blue bottle from the kitchen")
        robot.wait_goals(1)
        bottle = take_away(world, events, "bottle-1")
        now = world["maps"].get()
        purple = msgspec.structs.replace(
            bottle, id="bottle-9", position=[8.7, 2.4, 1.12], room="living", first_seen_ns=now.stamp_ns,
            attributes={**bottle.attributes, "colour": "purple"},
        )  # fmt: skip
        world["maps"].set(msgspec.structs.replace(now, revision=now.revision + 1, objects=[*now.objects, purple]))
        robot.release()
        task = planner.wait(task_id, ended)
        assert task.state == "needs_clarification", task
        assert len(looks(robot.goals)) == 3, robot.goals
        assert not any(g.action == "pick" for g in robot.goals), robot.goals
        assert task.question is not None and task.question.startswith("I did not find the blue bottle"), task
        assert "a purple bottle on the living" in task.question and task.question.endswith("which one?"), task
        why = task.explanations[-1]
        assert why.reason == "not_found" and why.hint == "ask" and "bottle-9" in why.objects, why
        # after the submission's own plan, the exact colour only: the replan that started the search and the
        # first look
        assert asked[1:] == [False, False], asked
    finally:
        planner.close()
        robot.close()


def test_a_search_that_ended_on_a_bottle_the_grasp_found_absent_searches_again_where_it_had_not_looked(
    world: dict,  # type: ignore[type-arg]
) -> None:
    # the search's second look is followed by a new blue bottle on the bedroom desk; the search plans on it, but
    # the grasp twice finds nothing there. A second search looks at the places the first had not (and again at
    # the looked one nearest that bottle), and the real one turns up on the living-room shelf
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"}, fail={"pick": ["no_object_at_target"] * 2})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    events = world["robot_bus"].publisher(MAP_EVENTS)

    def appear(obj: MapObject, oid: str, position: list[float], room: str) -> None:
        now = world["maps"].get()
        new = msgspec.structs.replace(obj, id=oid, position=position, room=room, first_seen_ns=now.stamp_ns)
        world["maps"].set(msgspec.structs.replace(now, revision=now.revision + 1, objects=[*now.objects, new]))

    try:
        task_id = planner.submit("bring me the blue bottle from the kitchen")
        robot.wait_goals(1)
        bottle = take_away(world, events, "bottle-1")
        robot.release()
        task = planner.wait(task_id, lambda t: len(looks(robot.goals)) >= 2 or t.state in TERMINAL)
        appear(bottle, "bottle-8", [3.4, 7.3, 0.88], "bedroom")
        task = planner.wait(task_id, lambda t: len(t.search_plans) == 2 or t.state in TERMINAL)
        assert len(task.search_plans) == 2, task  # the first search's end was lost: a second one
        first, second = task.search_plans
        seen = len(looks(robot.goals))
        planner.wait(task_id, lambda t: len(looks(robot.goals)) > seen or t.state in TERMINAL)
        appear(bottle, "bottle-9", [8.7, 2.4, 1.12], "living")
        task = planner.wait(task_id, ended, timeout_s=40)
        assert task.state == "succeeded", task
        picks = [s.target for s in task.steps if s.skill == "PICK"]
        assert picks[-3:] == ["bottle-8", "bottle-8", "bottle-9"], task.steps
        looked = {
            plan: [s.target for s in task.steps if s.plan == plan and s.skill == "LOOK_AT" and s.status == "succeeded"]
            for plan in (first, second)
        }
        assert len(looked[first]) >= 2 and looked[second], task.steps
        # of the places the first search looked at, the second plans only the one nearest the lost bottle-8
        where = {o.id: o.position for o in snapshot("apartment").objects}
        nearest = min(looked[first], key=lambda p: math.dist(where[p], [3.4, 7.3, 0.88]))
        planned = [s.target for s in task.steps if s.plan == second and s.skill == "LOOK_AT"]
        assert set(planned) & set(looked[first]) == {nearest}, (looked, planned)
        assert planned[0] == "desk-1", planned  # the bottle's last room first
        assert any("searching again for the blue bottle" in e.message for e in planner.book.events(task_id))
    finally:
        planner.close()
        robot.close()


def test_an_empty_grasp_after_a_look_plans_without_the_object_until_the_map_sees_it_again(world: dict) -> None:  # type: ignore[type-arg]
    # the map keeps the bottle on the counter (a slow map); the robot's grasp twice finds nothing there
    robot = ScriptedRobot(world["robot_bus"], fail={"pick": ["no_object_at_target", "no_object_at_target"]})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    try:
        task_id = planner.submit("bring me the blue bottle from the kitchen")
        task = planner.wait(task_id, lambda t: bool(t.search_plans) or t.state in TERMINAL)
        # plan 2 looked and grasped again; plan 3 does not try the counter a third time: it searches
        assert task.search_plans == [3], task
        assert [s.skill for s in task.steps if s.plan == 2] == ["GOTO", "LOOK_AT", "PICK", "GOTO", "HANDOVER"]
        assert {s.skill for s in task.current_steps()} == {"GOTO", "LOOK_AT"}, task.current_steps()
        assert "bottle-1" not in {s.target for s in task.current_steps()}
        # the map then re-identifies it on the living-room shelf: the task picks it there
        now = world["maps"].get()
        bottle = next(o for o in now.objects if o.id == "bottle-1")
        moved = msgspec.structs.replace(
            bottle, position=[8.7, 2.4, 1.12], room="living", last_seen_ns=now.stamp_ns + 1_000_000_000
        )
        objects = [moved if o.id == "bottle-1" else o for o in now.objects]
        world["maps"].set(msgspec.structs.replace(now, revision=now.revision + 1, objects=objects))
        task = planner.wait(task_id, ended)
        assert task.state == "succeeded", task
        picks = [g for g in robot.goals if g.action == "pick"]
        assert len(picks) == 3 and picks[-1].target is not None
        assert (picks[-1].target.x, picks[-1].target.y) == (8.7, 2.4)
        assert any("was not there after a look" in e.message for e in planner.book.events(task_id))
    finally:
        planner.close()
        robot.close()


def test_a_second_empty_grasp_at_the_same_object_leads_to_a_search(world: dict) -> None:  # type: ignore[type-arg]
    # the map nudges the bottle during the first grasp (a replan, no look), then keeps it fresh where it
    # is not: the second empty grasp is enough, the next plan searches instead of grasping there again
    robot = ScriptedRobot(world["robot_bus"], hold={"pick"}, fail={"pick": ["no_object_at_target"] * 3})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    events = world["robot_bus"].publisher(MAP_EVENTS)
    try:
        task_id = planner.submit("bring me the blue bottle from the kitchen")
        robot.wait_goals(2)  # GOTO, PICK (held)
        snap = world["maps"].get()
        old = next(o for o in snap.objects if o.id == "bottle-1")
        nudged = msgspec.structs.replace(old, position=[old.position[0] + 0.05, *old.position[1:]])
        objects = [nudged if o.id == "bottle-1" else o for o in snap.objects]
        world["maps"].set(msgspec.structs.replace(snap, revision=snap.revision + 1, objects=objects))
        events.put(
            MapEvent(revision=snap.revision + 1, kind="object_moved", payload=nudged, stamp_ns=snap.stamp_ns,
                     from_position=old.position, from_room=old.room)
        )  # fmt: skip
        time.sleep(0.3)
        robot.release()
        task = planner.wait(task_id, lambda t: bool(t.search_plans) or t.state in TERMINAL)
        assert [s.skill for s in task.steps if s.plan == 2] == ["GOTO", "PICK", "GOTO", "HANDOVER"], task.steps
        assert task.search_plans == [3], task
        assert any("was not there twice" in e.message for e in planner.book.events(task_id))
    finally:
        planner.close()
        robot.close()


def _searching_planner(world: dict, **config: Any) -> tuple[Planner, Any]:  # type: ignore[type-arg]
    """A planner that searches two places, quickly, and a publisher of map events to lose its target with."""
    searching = ExecutorConfig(result_grace_s=2.0, look_settle_s=0.2, search_places=2, **config)
    planner = Planner(world["router"], world["maps"].url, world["db"], searching)
    return planner, world["robot_bus"].publisher(MAP_EVENTS)


def test_a_search_that_finds_nothing_asks_the_user_and_says_where_it_looked(world: dict) -> None:  # type: ignore[type-arg]
    # the first GOTO is held (then cancelled); the search's first GOTO finds no path: that place is skipped
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"}, fail={"navigate": ["no_path"]})
    planner, events = _searching_planner(world)
    try:
        task_id = lose_the_bottle_during_the_first_goto(planner, robot, world, events)
        task = planner.wait(task_id, ended)
        assert task.state == "needs_clarification", task
        assert task.explanations[-1].reason == "not_found"
        assert "1 places (counter-1)" in task.explanations[-1].text, task.explanations[-1]
        assert task.question is not None
        assert task.question.startswith("I did not find the blue bottle; I looked in 1 place."), task.question
        assert not any(g.action == "pick" for g in robot.goals)
        [look] = looks(robot.goals)
        assert any("search: skipping table-1 (no_path)" in e.message for e in planner.book.events(task_id))
        # the look is followed by a glance: the head turned 8° left and 6° lower, from where the robot stood
        [glance] = [g for g in robot.goals if g.goal_id == look.goal_id + "-glance"]
        assert robot.goals.index(glance) == robot.goals.index(look) + 1
        stood = next(g for g in reversed(robot.goals[: robot.goals.index(look)]) if g.action == "navigate")
        assert look.target is not None and glance.target is not None and stood.target is not None
        x, y, h = stood.target.x, stood.target.y, 1.4
        turn = math.atan2(glance.target.y - y, glance.target.x - x) - math.atan2(look.target.y - y, look.target.x - x)
        tilt = math.atan2(h - glance.target.z, math.hypot(glance.target.x - x, glance.target.y - y))
        tilt -= math.atan2(h - look.target.z, math.hypot(look.target.x - x, look.target.y - y))
        assert math.degrees(turn) == pytest.approx(8.0) and math.degrees(tilt) == pytest.approx(6.0)
        # what the task found is kept while it waits for the answer, and dropped once it is cancelled
        assert task_id in planner.executor.memory.started_map_ns
        assert planner.executor.cancel(task_id).state == "cancelled"
        assert task_id not in planner.executor.memory.started_map_ns
    finally:
        planner.close()
        robot.close()


def _new_blue_mug_and_red_plate(world: dict) -> None:  # type: ignore[type-arg]
    """A blue mug and a red plate first seen after the task began (their first_seen_ns is later than the
    map's stamp when it starts), beside the blue cup and blue book the map knew before."""
    snap = world["maps"].get()
    cup = next(o for o in snap.objects if o.id == "cup-2")
    later = snap.stamp_ns + 1_000_000_000
    new = [
        msgspec.structs.replace(cup, id=oid, label=label, attributes={"colour": colour}, first_seen_ns=later)
        for oid, label, colour in (("mug-9", "mug", "blue"), ("plate-9", "plate", "red"))
    ]
    world["maps"].set(msgspec.structs.replace(snap, revision=snap.revision + 1, objects=[*snap.objects, *new]))


@pytest.mark.parametrize("offered", [2, 0])
def test_a_failed_search_offers_new_objects_of_the_colour_under_another_name_and_grasps_none(
    world: dict,  # type: ignore[type-arg]
    offered: int,
) -> None:
    # the search finds no blue bottle, but a blue mug (the detector's likely name for it) and a red plate
    # appeared since the task began: the robot asks, naming the blue mug first and never the red plate (another
    # colour, another class); with nothing to offer (ask_candidates 0) it asks where the bottle is. It grasps nothing
    _new_blue_mug_and_red_plate(world)
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"})
    planner, events = _searching_planner(world, ask_candidates=offered)
    try:
        task_id = lose_the_bottle_during_the_first_goto(planner, robot, world, events)
        task = planner.wait(task_id, ended)
        assert task.state == "needs_clarification", task
        why = task.explanations[-1]
        assert why.reason == "not_found" and "plate-9" not in why.objects, why
        assert task.question is not None
        if offered:
            assert why.objects[0] == "mug-9" and len(why.objects) <= offered, why
            assert "I found a blue mug on the kitchen counter" in task.question, task.question
            assert task.question.endswith("which one?"), task.question
            assert "the blue mug on the kitchen counter (mug-9)" in why.text, why
        else:
            assert why.objects == [] and task.question.endswith("Where is it now?"), task.question
        assert not any(g.action == "pick" for g in robot.goals)
    finally:
        planner.close()
        robot.close()


def test_replanning_stops_at_max_replans(world: dict) -> None:  # type: ignore[type-arg]
    robot = ScriptedRobot(world["robot_bus"], fail={"navigate": ["no_path"] * 6})
    config = ExecutorConfig(result_grace_s=2.0, max_replans=2)
    planner = Planner(world["router"], world["maps"].url, world["db"], config)
    try:
        task = planner.wait(planner.submit("bring me the blue bottle"), ended)
        assert task.state == "failed" and task.plans == 3 and task.replans == 2, task
        assert task.error is not None and task.error.startswith("gave up after 2 replans"), task.error
        assert [g.action for g in robot.goals] == ["navigate"] * 3
    finally:
        planner.close()
        robot.close()


def test_a_search_look_ends_once_perception_has_delivered_look_frames(world: dict) -> None:  # type: ignore[type-arg]
    # look_settle_s is a minute: without perception's frames, two looks would outlast the wait below
    robot = ScriptedRobot(world["robot_bus"], hold={"navigate"})
    config = ExecutorConfig(result_grace_s=2.0, look_settle_s=60.0, look_frames=3, search_places=2)
    planner = Planner(world["router"], world["maps"].url, world["db"], config)
    events = world["robot_bus"].publisher(MAP_EVENTS)
    frames = world["robot_bus"].publisher(DETECTIONS)
    stop = threading.Event()

    def perception() -> None:
        seq = 0
        while not stop.wait(0.05):
            frames.put(detections(n_entities=0, seq=seq))
            seq += 1

    camera = threading.Thread(target=perception, daemon=True)
    try:
        task_id = lose_the_bottle_during_the_first_goto(planner, robot, world, events)
        camera.start()
        task = planner.wait(task_id, ended, timeout_s=30.0)
        assert task.state == "needs_clarification" and task.explanations[-1].reason == "not_found", task
        assert "2 places" in task.explanations[-1].text
        assert len(looks(robot.goals)) == 2
        assert len(robot.goals) - robot.goals.index(looks(robot.goals)[0]) == 5  # look, glance, GOTO, look, glance
    finally:
        stop.set()
        camera.join(2)
        planner.close()
        robot.close()


@pytest.mark.parametrize("news", ["removed", "risen"])
def test_news_of_the_target_during_the_pick_that_is_not_a_move_does_not_abort_the_grasp(
    world: dict,  # type: ignore[type-arg]
    news: str,
) -> None:
    # removed: at the object, the grasp is better evidence than a detector missing it at close range.
    # risen: from the pick's stand the camera sees more of the bottle's top and the map's centroid rises
    # 0.12 m (a demo run), over moved_tolerance_m, while the bottle stands where it stood
    robot = ScriptedRobot(world["robot_bus"], hold={"pick"})
    planner = Planner(world["router"], world["maps"].url, world["db"])
    events = world["robot_bus"].publisher(MAP_EVENTS)
    try:
        task_id = planner.submit("bring me the blue bottle")
        pick = robot.wait_goals(2)[1]
        assert pick.action == "pick"
        old = world["maps"].get()
        bottle = next(o for o in old.objects if o.id == "bottle-1")
        if news == "removed":
            event = MapEvent(revision=old.revision + 1, kind="object_removed", payload=bottle, stamp_ns=old.stamp_ns)
        else:
            risen = msgspec.structs.replace(bottle, position=[*bottle.position[:2], bottle.position[2] + 0.12])
            assert math.dist(risen.position, bottle.position) > ExecutorConfig().moved_tolerance_m
            event = MapEvent(revision=old.revision + 1, kind="object_moved", payload=risen, stamp_ns=old.stamp_ns,
                             from_position=bottle.position, from_room=bottle.room)  # fmt: skip
        events.put(event)
        time.sleep(0.5)  # the controller has seen it
        robot.release()
        task = planner.wait(task_id, ended)
        assert task.state == "succeeded" and task.plans == 1, task
        assert pick.goal_id not in robot.cancels
    finally:
        planner.close()
        robot.close()
