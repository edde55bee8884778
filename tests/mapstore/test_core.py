"""MapCore end to end on synthetic frames: confirmation, events ↔ snapshot, removal vs occlusion, moves, holding."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import msgspec
import numpy as np
import pytest

from services.mapstore.core import MapCore, replay
from services.mapstore.settings import CoreSettings, FilterMode
from services.mapstore.synthetic import Box, Renderer, look_at
from shared.geometry import make_transform, pose_to_list, rot_z
from shared.messages import Detections, MapEvent, RobotState, Room

TABLE = Box("table", "table", (2.0, 2.0, 0.4), (1.2, 0.8, 0.8), "brown")
BOTTLE = Box("bottle", "bottle", (2.2, 2.0, 0.9), (0.07, 0.07, 0.2), "blue")
CUP = Box("cup", "cup", (1.7, 2.1, 0.85), (0.08, 0.08, 0.1), "white")
EYE = (0.4, 0.8, 1.5)
AT = (2.0, 2.0, 0.7)
STEP_NS = 200_000_000
SECOND_NS = 1_000_000_000


class Scene:
    """Feeds rendered frames from a camera swaying around EYE into a MapCore; keeps every event."""

    def __init__(self, core: MapCore, seed: int) -> None:
        self.core = core
        self.rng = np.random.default_rng(seed)
        self.renderer = Renderer()
        self.k = 0
        self.stamp_ns = 0
        self.events: list[MapEvent] = []

    def frame(
        self, boxes: Sequence[Box], relations: Sequence[tuple[str, str, str, float]] = (), step_ns: int = STEP_NS
    ) -> list[MapEvent]:
        """One frame ``step_ns`` of sensor time after the previous one (misses closer than
        ``miss_interval_s`` from the same view count once)."""
        sway = 0.15 * np.sin(0.7 * self.k)
        T = look_at([EYE[0], EYE[1] + sway, EYE[2]], AT)
        if self.k:
            self.stamp_ns += step_ns
        det = self.renderer.render(boxes, T, self.rng, seq=self.k, stamp_ns=self.stamp_ns, relations=relations)
        return self.feed(det)

    def feed(self, det: Detections) -> list[MapEvent]:
        ev = self.core.apply_detections(det)
        self.k += 1
        self.events += ev
        return ev

    def state(self, xy: tuple[float, float], yaw: float, holding: str | None) -> list[MapEvent]:
        T = make_transform(rot_z(yaw), [xy[0], xy[1], 0.0])
        self.stamp_ns += STEP_NS
        ev = self.core.apply_state(
            RobotState(robot="r1", stamp_ns=self.stamp_ns, T_map_base=pose_to_list(T), holding=holding)
        )
        self.k += 1
        self.events += ev
        return ev

    def obj(self, label: str):
        objs = [o for o in self.core.snapshot().objects if o.label == label]
        assert len(objs) == 1, objs
        return objs[0]


@pytest.fixture(params=[FilterMode.ROBUST, FilterMode.PAPER, FilterMode.NONE], ids=lambda m: m.value)
def mode(request: pytest.FixtureRequest) -> FilterMode:
    return FilterMode(request.param)


def make(rooms: list[Room], seed: int, **kw: object) -> Scene:
    settings = CoreSettings(**kw)  # type: ignore[arg-type]
    return Scene(MapCore(rooms, settings, np.random.default_rng(seed)), seed)


def test_objects_confirm_and_events_replay_to_the_snapshot(rooms: list[Room], seed: int, mode: FilterMode) -> None:
    sc = make(rooms, seed, filter_mode=mode)
    first = sc.frame([TABLE, BOTTLE, CUP])
    assert [e for e in first if e.kind == "object_added"] == []  # tentative after one observation
    for _ in range(8):
        sc.frame([TABLE, BOTTLE, CUP], relations=[("bottle", "on", "table", 0.9)])
    snap = sc.core.snapshot()
    assert sorted(o.id for o in snap.objects) == ["bottle-1", "cup-1", "table-1"]
    for o, box in ((sc.obj("bottle"), BOTTLE), (sc.obj("cup"), CUP), (sc.obj("table"), TABLE)):
        assert np.linalg.norm(np.asarray(o.position) - box.centre) < 0.05, (mode, o)
        assert o.room == "kitchen" and o.state == "present" and o.attributes == {"colour": box.colour}
    revs = [e.revision for e in sc.events]
    assert revs == list(range(1, len(revs) + 1)) and snap.revision == revs[-1]
    objects, relations = replay(sc.events)
    assert objects == {o.id: o for o in snap.objects}
    assert relations == {(r.subject, r.predicate, r.object): r for r in snap.relations}
    keys = set(relations)
    assert ("bottle-1", "on", "table-1") in keys and ("cup-1", "on", "table-1") in keys
    assert ("bottle-1", "in", "kitchen") in keys


def test_a_track_keeps_its_points_or_a_spread_of_them_or_its_centroid(rooms: list[Room], seed: int) -> None:
    """A track keeps all of an entity's surface points when they fit, else points_per_track spread evenly
    over them (first and last included), else, with no points, the centroid."""
    sc = make(rooms, seed, points_per_track=16)
    for n in (40, 7, 0):  # more than fit, fewer, none: the bottle's track is updated each frame
        sc.renderer = replace(sc.renderer, points_per_entity=n)
        T = look_at(EYE, AT)
        det = sc.renderer.render([BOTTLE], T, sc.rng, seq=sc.k, stamp_ns=sc.stamp_ns)
        (e,) = det.entities
        if n == 0:
            e = msgspec.structs.replace(e, points=b"")
            det = msgspec.structs.replace(det, entities=[e])
        sc.stamp_ns += STEP_NS
        sc.feed(det)
        (t,) = sc.core._tracks.values()
        kept = sc.core._table.points_of(np.array([t.slot])).points
        given = np.frombuffer(e.points, dtype="<f4").reshape(-1, 3)
        if n > 16:
            want = given[np.linspace(0, n - 1, 16).astype(int)]
            assert len(given) == n and np.array_equal(want[[0, -1]], given[[0, -1]])
        else:
            want = given if n else np.asarray([e.centroid])
        np.testing.assert_array_equal(kept, want)


def test_a_spurious_detection_creates_no_object(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    sc.frame([TABLE, BOTTLE])
    for _ in range(6):
        sc.frame([TABLE])
    assert [o.label for o in sc.core.snapshot().objects] == ["table"]
    assert not any(e.kind == "object_added" and e.payload.label == "bottle" for e in sc.events)  # type: ignore[union-attr]
    assert sc.core.track_count() == 1


def test_vanished_object_is_removed_but_an_occluded_one_is_kept(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    for _ in range(5):
        sc.frame([TABLE, BOTTLE, CUP])
    before = sc.obj("cup").confidence
    person = Box("person", None, (1.3, 1.75, 0.9), (0.3, 0.3, 1.8))  # between the camera and the cup only
    removed_at = None
    for k in range(25):
        # the bottle is gone; the cup is hidden behind the person. A frame a second: every miss of the bottle
        # is evidence (frames moments apart from one view would count as one miss per miss_interval_s)
        ev = sc.frame([TABLE, CUP, person], step_ns=SECOND_NS)
        if removed_at is None and any(e.kind == "object_removed" and e.payload.id == "bottle-1" for e in ev):  # type: ignore[union-attr]
            removed_at = k
    assert removed_at is not None and removed_at <= 10
    cup = sc.obj("cup")
    assert cup.state == "present" and cup.confidence >= before > 0.5  # hidden, not doubted
    assert "bottle-1" not in {o.id for o in sc.core.snapshot().objects}


def test_an_object_moved_across_the_table_keeps_its_id(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    for _ in range(5):
        sc.frame([TABLE, BOTTLE, CUP])
    old = sc.obj("bottle")
    moved = replace(BOTTLE, centre=(1.5, 1.8, 0.9))  # 0.72 m: its old spot stays in view, empty
    n = 0
    for n in range(1, 4):  # noqa: B007 - n is read after the loop
        sc.frame([TABLE, moved, CUP])
        if np.linalg.norm(np.asarray(sc.obj("bottle").position) - moved.centre) < 0.05:
            break
    b = sc.obj("bottle")
    assert b.id == old.id and n <= 3, (n, b)
    mv = [e for e in sc.events if e.kind == "object_moved"]
    assert mv and mv[-1].payload.id == old.id and mv[-1].from_position == old.position  # type: ignore[union-attr]
    assert [o.label for o in sc.core.snapshot().objects].count("bottle") == 1


def test_what_the_model_said_of_a_moved_object_ends_with_the_move(rooms: list[Room], seed: int) -> None:
    """The model's "bottle next to cup" is about the bottle's old place. After the move the cup goes
    undetected, so no frame sees the pair to wear that evidence down: the move itself must end it."""
    sc = make(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP], relations=[("bottle", "next to", "cup", 0.9)])
    near = ("bottle-1", "next to", "cup-1")
    assert near in {(r.subject, r.predicate, r.object) for r in sc.core.snapshot().relations}
    moved = replace(BOTTLE, centre=(2.55, 1.65, 0.9))  # 0.96 m from the cup, still on the table
    for _ in range(4):
        sc.frame([TABLE, moved])
    assert any(e.kind == "object_moved" and e.payload.id == "bottle-1" for e in sc.events)  # type: ignore[union-attr]
    snap = sc.core.snapshot()
    assert [(o.id, o.state) for o in snap.objects if o.label == "cup"] == [("cup-1", "present")]
    relations = {(r.subject, r.predicate, r.object) for r in snap.relations}
    assert near not in relations
    assert ("bottle-1", "on", "table-1") in relations  # geometry still holds where it is now


def test_a_carried_object_takes_no_relation_of_its_old_place_along(rooms: list[Room], seed: int) -> None:
    """Picked up next to the cup, reported "on the table" while in the gripper above it, put down in the
    hall: the bottle is then in the hall and nothing else (no frame there sees the cup or the table)."""
    sc = make(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP], relations=[("bottle", "next to", "cup", 0.9)])

    def relations() -> set[tuple[str, str, str]]:
        return {(r.subject, r.predicate, r.object) for r in sc.core.snapshot().relations if r.subject == "bottle-1"}

    assert ("bottle-1", "next to", "cup-1") in relations()
    offset = np.asarray(CoreSettings().gripper_offset_base_m)
    base = (BOTTLE.centre[0] - offset[0], BOTTLE.centre[1])
    sc.state(base, 0.0, "bottle")
    in_hand = replace(BOTTLE, centre=(BOTTLE.centre[0], BOTTLE.centre[1], offset[2]))
    for _ in range(6):
        sc.frame([TABLE, CUP, in_hand], relations=[("bottle", "on", "table", 0.9)])
    assert sc.obj("bottle").state == "held"
    assert relations() == {("bottle-1", "in", "kitchen")}
    for x in np.linspace(base[0], 6.0, 8):
        sc.state((float(x), 1.0), np.pi / 2, "bottle")
    sc.state((6.0, 1.0), np.pi / 2, None)
    assert relations() == {("bottle-1", "in", "hall")}


def test_a_small_move_re_initialises_the_filter(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    nudged = replace(BOTTLE, centre=(2.2, 2.2, 0.9))  # 0.2 m: the masks still overlap
    for _ in range(3):
        sc.frame([TABLE, nudged, CUP])
    b = sc.obj("bottle")
    assert b.id == "bottle-1" and np.linalg.norm(np.asarray(b.position) - nudged.centre) < 0.05


def test_held_object_follows_the_gripper_and_is_placed(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    for _ in range(5):
        sc.frame([TABLE, BOTTLE, CUP])
    start = sc.obj("bottle").position
    offset = np.asarray(CoreSettings().gripper_offset_base_m)
    # the robot stands so its gripper is at the bottle, facing +x
    base = (BOTTLE.centre[0] - offset[0], BOTTLE.centre[1])
    sc.state(base, 0.0, None)
    ev = sc.state(base, 0.0, "bottle")
    held = sc.obj("bottle")
    assert held.state == "held" and any(e.kind == "object_updated" for e in ev)
    # walk to the hall, yawed 90°: the gripper is 0.45 m along +y of the base
    for x in np.linspace(base[0], 6.0, 8):
        sc.state((float(x), 1.0), np.pi / 2, "bottle")
    g = np.array([6.0, 1.0 + offset[0], offset[2]])
    assert np.linalg.norm(np.asarray(sc.obj("bottle").position) - g) < 1e-6
    assert sc.obj("bottle").room == "hall"
    ev = sc.state((6.0, 1.0), np.pi / 2, None)
    placed = sc.obj("bottle")
    assert placed.state == "present" and placed.id == held.id
    mv = [e for e in ev if e.kind == "object_moved"]
    assert mv and mv[0].from_position == start and mv[0].from_room == "kitchen"
    assert np.linalg.norm(np.asarray(placed.position) - g) < 1e-6


def test_the_held_object_seen_in_the_gripper_is_not_a_new_object(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    for _ in range(5):
        sc.frame([TABLE, BOTTLE, CUP])
    offset = np.asarray(CoreSettings().gripper_offset_base_m)
    base = (BOTTLE.centre[0] - offset[0], BOTTLE.centre[1])
    sc.state(base, 0.0, "bottle")
    in_hand = replace(BOTTLE, centre=(BOTTLE.centre[0], BOTTLE.centre[1], offset[2]))
    for _ in range(5):
        sc.frame([TABLE, CUP, in_hand])
    assert [o.id for o in sc.core.snapshot().objects if o.label == "bottle"] == ["bottle-1"]
    assert sc.obj("bottle").state == "held"


def test_export_import_resumes_the_same_map(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP], relations=[("bottle", "on", "table", 0.9)])
    data = sc.core.export_state()
    back = MapCore.import_state(data, rooms, CoreSettings(), np.random.default_rng(seed + 1))
    assert back.snapshot() == sc.core.snapshot()
    assert back.revision == sc.core.revision
    sc2 = Scene(back, seed + 2)
    sc2.k = sc.k
    for _ in range(4):
        sc2.frame([TABLE, BOTTLE, CUP], relations=[("bottle", "on", "table", 0.9)])
    assert not any(e.kind in ("object_added", "object_removed") for e in sc2.events)
    assert sorted(o.id for o in back.snapshot().objects) == ["bottle-1", "cup-1", "table-1"]
    with pytest.raises(Exception):  # noqa: B017 - msgspec raises its own DecodeError
        MapCore.import_state(b"not msgpack", rooms, CoreSettings(), np.random.default_rng(0))


def test_remove_object_admin(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    for _ in range(4):
        sc.frame([TABLE, BOTTLE])
    ev = sc.core.remove_object("bottle-1")
    assert ev[0].kind == "object_removed" and ev[0].payload.id == "bottle-1"  # type: ignore[union-attr]
    assert all(e.kind == "relation_removed" for e in ev[1:]) and len(ev) >= 2
    assert sc.core.remove_object("bottle-1") == []
    assert [o.id for o in sc.core.snapshot().objects] == ["table-1"]
    assert all("bottle-1" not in (r.subject, r.object) for r in sc.core.snapshot().relations)


def test_stuff_low_scores_and_far_entities_are_ignored(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed, min_score=0.95)  # the renderer scores 0.9
    for _ in range(4):
        sc.frame([TABLE, BOTTLE])
    assert sc.core.snapshot().objects == []
    sc = make(rooms, seed)
    floor = Box("floor", "floor", (2.0, 2.0, -0.05), (3.0, 3.0, 0.1))
    for _ in range(4):
        sc.frame([floor])
    assert sc.core.snapshot().objects == []


def test_snapshot_stamp_comes_from_the_clock(rooms: list[Room]) -> None:
    core = MapCore(rooms, CoreSettings(), np.random.default_rng(0), clock_ns=lambda: 123)
    snap = core.snapshot()
    assert snap.stamp_ns == 123 and snap.revision == 0 and snap.rooms == sorted(rooms, key=lambda r: r.id)
    assert core.shortest_room_path("kitchen", "study") == ["kitchen", "hall", "study"]


def test_a_removed_object_seen_again_elsewhere_comes_back_under_its_id(rooms: list[Room], seed: int) -> None:
    sc = make(rooms, seed)
    for _ in range(5):
        sc.frame([TABLE, BOTTLE, CUP])
    old = sc.obj("bottle")
    for _ in range(12):  # a person took it away: its place is seen empty, once a second, until it is removed
        sc.frame([TABLE, CUP], step_ns=SECOND_NS)
    assert "bottle" not in [o.label for o in sc.core.snapshot().objects]
    back = replace(BOTTLE, centre=(1.6, 1.75, 0.9))  # ... and put it back somewhere else on the table
    for _ in range(3):
        sc.frame([TABLE, back, CUP])
    b = sc.obj("bottle")
    assert b.id == old.id and b.first_seen_ns == old.first_seen_ns
    assert np.linalg.norm(np.asarray(b.position) - back.centre) < 0.05
    kinds = [e.kind for e in sc.events if isinstance(e.payload, type(b)) and e.payload.id == old.id]
    assert "object_removed" in kinds and kinds[-1] in ("object_moved", "object_updated")
    assert "object_moved" in kinds[kinds.index("object_removed") :]


# ----------------------------------------------------------------------------- weak, intermittent recall

HZ10_NS = 100_000_000
# the bottle still there (its surface in the depth) but not detected: the detector's miss, not an empty place
UNDETECTED_BOTTLE = replace(BOTTLE, label=None)
UNDETECTED_CUP = replace(CUP, label=None)


class StillCamera:
    """Frames at 10 Hz from one camera pose (or explicit poses), stamped in sensor time."""

    def __init__(self, core: MapCore, seed: int) -> None:
        self.core = core
        self.rng = np.random.default_rng(seed)
        self.renderer = Renderer()
        self.k = 0
        self.events: list[MapEvent] = []

    def frame(self, boxes: Sequence[Box], eye: Sequence[float] = EYE, step_ns: int = HZ10_NS) -> list[MapEvent]:
        det = self.renderer.render(boxes, look_at(eye, AT), self.rng, seq=self.k, stamp_ns=self.k * step_ns)
        self.k += 1
        ev = self.core.apply_detections(det)
        self.events += ev
        return ev

    def ids(self, label: str) -> dict[str, str]:
        return {o.id: o.state for o in self.core.snapshot().objects if o.label == label}


def still(rooms: list[Room], seed: int, **kw: object) -> StillCamera:
    return StillCamera(MapCore(rooms, CoreSettings(**kw), np.random.default_rng(seed)), seed)  # type: ignore[arg-type]


def test_an_object_missed_for_30_frames_from_a_still_camera_stays_present(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    assert sc.ids("bottle") == {"bottle-1": "present"}
    for _ in range(30):  # 3 s at 10 Hz: the detector keeps missing the bottle in the same view
        sc.frame([TABLE, UNDETECTED_BOTTLE, CUP])
    assert sc.ids("bottle") == {"bottle-1": "present"}


def test_misses_over_several_seconds_from_a_still_camera_remove_it(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    removed_at = None
    for k in range(150):  # 15 s
        ev = sc.frame([TABLE, UNDETECTED_BOTTLE, CUP])
        if any(e.kind == "object_removed" and e.payload.id == "bottle-1" for e in ev):  # type: ignore[union-attr]
            removed_at = k
            break
    # one counted miss a second: missing after 6 and removed after 8 of them (the weight of a miss falls
    # with the apparent size; this bottle is 7 % of the image width)
    assert removed_at is not None and 50 <= removed_at <= 130, removed_at
    assert sc.ids("bottle") == {}


def test_a_place_seen_empty_for_3_frames_makes_the_object_missing_then_removed(rooms: list[Room], seed: int) -> None:
    """The depth seen through where the bottle stood is evidence of absence that the detector's recall does not
    weaken: 3 frames of it from one still camera make the bottle missing, a few more remove it."""
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    states = []
    for _ in range(8):
        sc.frame([TABLE, CUP])
        states.append(sc.ids("bottle").get("bottle-1", "gone"))
    assert states[:2] == ["present", "present"] and states[2] == "missing", states
    assert states[-1] == "gone", states
    assert sc.ids("cup") == {"cup-1": "present"}


def test_misses_from_changing_viewpoints_remove_it_within_seconds(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    removed_at = None
    for k in range(40):  # the robot walks along the kitchen: a new viewpoint every frame
        eye = (EYE[0], EYE[1] - 0.5 + 0.35 * (k % 6), EYE[2])
        ev = sc.frame([TABLE, CUP], eye=eye)
        if any(e.kind == "object_removed" and e.payload.id == "bottle-1" for e in ev):  # type: ignore[union-attr]
            removed_at = k
            break
    assert removed_at is not None and removed_at <= 20, removed_at


def walk(sc: StillCamera, boxes: list[Box], frames: int, centre: Sequence[float] = EYE) -> list[MapEvent]:
    """Frames from a new viewpoint each (along y around ``centre``), so that every miss counts."""
    events: list[MapEvent] = []
    for k in range(frames):
        events += sc.frame(boxes, eye=(centre[0], centre[1] - 0.5 + 0.35 * (k % 6), centre[2]))
    return events


def removed(events: list[MapEvent], object_id: str) -> bool:
    return any(e.kind == "object_removed" and e.payload.id == object_id for e in events)  # type: ignore[union-attr]


def test_a_small_object_the_detector_saw_from_afar_is_found_gone_from_afar(rooms: list[Room], seed: int) -> None:
    # the cup spans 3 % of the image width from EYE, under min_apparent_fraction (5 %): a detector that
    # never sees a cup that small proves nothing by missing it, but this one has seen this cup from here
    sc = still(rooms, seed)
    walk(sc, [TABLE, BOTTLE, CUP], 6)
    assert sc.ids("cup") == {"cup-1": "present"}
    assert removed(walk(sc, [TABLE, BOTTLE], 40), "cup-1")


def test_a_small_object_seen_only_up_close_is_not_found_gone_from_afar(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    walk(sc, [TABLE, BOTTLE, CUP], 6, centre=(1.2, 2.0, 1.3))  # 0.9 m from the cup: 7 % of the width
    assert sc.ids("cup") == {"cup-1": "present"}
    assert not removed(walk(sc, [TABLE, BOTTLE, UNDETECTED_CUP], 40), "cup-1")  # from EYE, 2 m away: 3 %
    assert sc.ids("cup") == {"cup-1": "present"}


def test_a_red_bottle_elsewhere_does_not_take_over_a_missing_blue_bottle(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    red = Box("red", "bottle", (1.6, 1.75, 0.9), (0.07, 0.07, 0.2), "red")
    for _ in range(6):  # the blue bottle's place is seen empty; a red one is seen elsewhere
        sc.frame([TABLE, red, CUP])
    ids = sc.ids("bottle")
    assert ids == {"bottle-2": "present"} and removed(sc.events, "bottle-1"), ids
    b2 = next(o for o in sc.core.snapshot().objects if o.id == "bottle-2")
    assert b2.attributes == {"colour": "red"} and np.linalg.norm(np.asarray(b2.position) - red.centre) < 0.05
    assert not any(e.kind == "object_moved" for e in sc.events)


def test_a_blue_bottle_elsewhere_takes_over_the_missing_blue_bottle(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    blue = replace(BOTTLE, centre=(1.6, 1.75, 0.9))
    for _ in range(6):
        sc.frame([TABLE, blue, CUP])
    b = [o for o in sc.core.snapshot().objects if o.label == "bottle"]
    assert [o.id for o in b] == ["bottle-1"] and np.linalg.norm(np.asarray(b[0].position) - blue.centre) < 0.05
    assert any(e.kind == "object_moved" and e.payload.id == "bottle-1" for e in sc.events)  # type: ignore[union-attr]


def test_a_removed_blue_bottle_comes_back_only_as_a_blue_bottle(rooms: list[Room], seed: int) -> None:
    sc = Scene(MapCore(rooms, CoreSettings(), np.random.default_rng(seed)), seed)
    for _ in range(5):
        sc.frame([TABLE, BOTTLE, CUP])
    for _ in range(12):  # taken away: its place seen empty, once a second, until it is removed
        sc.frame([TABLE, CUP], step_ns=SECOND_NS)
    assert "bottle" not in [o.label for o in sc.core.snapshot().objects]
    red = Box("red", "bottle", (1.6, 1.75, 0.9), (0.07, 0.07, 0.2), "red")
    for _ in range(3):
        sc.frame([TABLE, red, CUP])
    assert [o.id for o in sc.core.snapshot().objects if o.label == "bottle"] == ["bottle-2"]  # not a resurrection
    blue = replace(BOTTLE, centre=(2.5, 2.2, 0.9))
    for _ in range(3):
        sc.frame([TABLE, red, blue, CUP])
    assert sorted(o.id for o in sc.core.snapshot().objects if o.label == "bottle") == ["bottle-1", "bottle-2"]
    back = next(o for o in sc.core.snapshot().objects if o.id == "bottle-1")
    assert back.attributes == {"colour": "blue"} and np.linalg.norm(np.asarray(back.position) - blue.centre) < 0.05


def test_a_red_bottle_seen_first_does_not_absorb_the_blue_one_when_its_place_is_seen_empty(
    rooms: list[Room], seed: int
) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    person = Box("person", None, (1.3, 1.4, 0.9), (0.3, 0.3, 1.8))  # hides the blue bottle only
    red = Box("red", "bottle", (1.5, 2.3, 0.9), (0.07, 0.07, 0.2), "red")
    for _ in range(4):  # while the blue one is hidden, a red one appears: a second bottle
        sc.frame([TABLE, person, red, CUP])
    assert sc.ids("bottle") == {"bottle-1": "present", "bottle-2": "present"}
    for _ in range(4):  # the person leaves and the blue one's place is seen empty: it did not become the red one
        sc.frame([TABLE, red, CUP])
    assert set(sc.ids("bottle")) == {"bottle-1", "bottle-2"}
    assert not any(e.kind in ("object_moved", "object_removed") for e in sc.events)


def test_a_second_track_on_the_same_bottle_is_absorbed_not_a_second_bottle(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    upper = replace(BOTTLE, id="upper", centre=(2.2, 2.0, 0.98))  # the same bottle, its top segmented apart
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, upper, CUP])
    assert sc.ids("bottle") == {"bottle-1": "present"}
    two = replace(BOTTLE, id="two", centre=(2.2, 2.25, 0.9))  # a real second bottle 25 cm away
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, two, CUP])
    assert set(sc.ids("bottle")) == {"bottle-1", "bottle-2"}


def test_an_object_read_as_another_class_does_not_become_a_second_object(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    for _ in range(8):
        sc.frame([TABLE, BOTTLE, CUP])
    as_mug = replace(BOTTLE, id="as_mug", label="mug")
    for k in range(8):  # the detector now and then calls the bottle a mug
        sc.frame([TABLE, as_mug if k % 2 else BOTTLE, CUP])
    labels = sorted(o.label for o in sc.core.snapshot().objects)
    assert labels == ["bottle", "cup", "table"], labels


def test_a_present_object_missed_long_ago_is_not_taken_over_by_a_new_one_elsewhere(
    rooms: list[Room], seed: int
) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    sc.frame([TABLE, CUP])  # one miss where it stands
    screen = Box("screen", None, (1.3, 1.4, 1.2), (0.12, 0.12, 0.2))  # then hidden (no hit, no miss) ...
    for _ in range(60):  # ... for 6 s
        sc.frame([TABLE, BOTTLE, CUP, screen])
    assert sc.ids("bottle") == {"bottle-1": "present"}
    far = replace(BOTTLE, id="far", centre=(1.6, 1.75, 0.9))
    for _ in range(6):  # a second blue bottle appears: that old miss does not make it a move
        sc.frame([TABLE, BOTTLE, far, CUP, screen])
    assert set(sc.ids("bottle")) == {"bottle-1", "bottle-2"}
    assert not any(e.kind == "object_moved" for e in sc.events)


def test_a_missed_object_is_not_merged_into_one_known_for_a_while_elsewhere(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    screen = Box("screen", None, (1.3, 1.4, 1.2), (0.12, 0.12, 0.2))
    far = replace(BOTTLE, id="far", centre=(1.6, 1.75, 0.9))
    for _ in range(70):  # bottle-1 hidden; a second blue bottle seen for 7 s (as in another room)
        sc.frame([TABLE, BOTTLE, far, CUP, screen])
    assert set(sc.ids("bottle")) == {"bottle-1", "bottle-2"}
    for _ in range(20):  # bottle-1's place is seen empty: bottle-2, known for 7 s, is another bottle
        sc.frame([TABLE, far, CUP])
    assert "bottle-2" in sc.ids("bottle")
    assert not any(e.kind == "object_moved" for e in sc.events)


def test_two_bottle_objects_that_converge_on_one_bottle_become_one(rooms: list[Room], seed: int) -> None:
    sc = still(rooms, seed)
    twin = replace(BOTTLE, id="twin", centre=(2.2, 2.2, 0.9))  # 20 cm apart: two bottles
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, twin, CUP])
    assert set(sc.ids("bottle")) == {"bottle-1", "bottle-2"}
    for k in range(12):  # the twin's detections drift onto the first bottle: its filter follows
        sc.frame([TABLE, BOTTLE, replace(twin, centre=(2.2, 2.2 - 0.02 * (k + 1), 0.92)), CUP])
    for _ in range(4):
        sc.frame([TABLE, BOTTLE, CUP])
    ids = sc.ids("bottle")
    assert len(ids) == 1, ids
    removed = [e.payload.id for e in sc.events if e.kind == "object_removed"]  # type: ignore[union-attr]
    assert removed and set(removed) <= {"bottle-1", "bottle-2"} and set(ids) | set(removed) == {"bottle-1", "bottle-2"}


def test_a_bottle_cap_segmented_apart_is_not_a_second_bottle_but_a_stacked_book_is(
    rooms: list[Room], seed: int
) -> None:
    sc = still(rooms, seed)
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP])
    cap = Box("cap", "bottle", (2.2, 1.98, 1.02), (0.05, 0.05, 0.05), "blue")  # on top, 2 cm off-centre
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, cap, CUP])
    assert sc.ids("bottle") == {"bottle-1": "present"}
    book = Box("book", "book", (1.5, 1.8, 0.82), (0.16, 0.23, 0.04), "red")
    top = Box("top", "book", (1.5, 1.8, 0.86), (0.16, 0.23, 0.04), "blue")  # a second book on the first
    for _ in range(6):
        sc.frame([TABLE, BOTTLE, CUP, book, top])
    assert len(sc.ids("book")) == 2, sc.ids("book")
