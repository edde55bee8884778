"""Ground-truth relations from geometry."""

from __future__ import annotations

import numpy as np

from services.robotsim.export import look_at
from services.robotsim.relations import relations
from services.robotsim.render import Renderer
from services.robotsim.scene import FLOOR_ID, ObjectState, SceneBuilder, objects_from_world
from tests.robotsim.conftest import CAMERA, room_world


def named(scene, triples):  # type: ignore[no-untyped-def]
    def name(i: int) -> str:
        s = scene.segments[i]
        return s.object_id or s.label

    return {(name(t.subject), t.predicate, name(t.object)) for t in triples}


def test_on_inside_next_to_and_floor() -> None:
    w = room_world()
    objects = [
        *objects_from_world(w),
        ObjectState("bowl", "bowl", "white", (2.3, -0.2, 0.75)),
        ObjectState("apple", "apple", "red", (2.3, -0.2, 0.756)),
        ObjectState("floor_box", "box", "brown", (3.0, -0.9, 0.0)),
    ]
    scene = SceneBuilder(w).build(objects)
    r = Renderer(CAMERA).render(scene, look_at([0.6, 0.0, 1.5], [2.0, 0.0, 0.7]))
    got = named(scene, relations(scene, r.instance, r.depth_true_m, 4))
    assert ("blue_bottle", "on", "table") in got
    assert ("red_cup", "on", "table") in got
    assert ("apple", "inside", "bowl") in got
    assert ("floor_box", "on", "floor") in got
    assert ("bowl", "on", "table") in got
    assert ("blue_bottle", "next to", "red_cup") not in got  # 0.4 m apart, more than the gap


def test_relations_only_between_visible_segments() -> None:
    w = room_world()
    scene = SceneBuilder(w).build(objects_from_world(w))
    r = Renderer(CAMERA).render(scene, look_at([-1.0, 0.0, 1.4], [-3.0, 0.0, 1.0]))  # facing away from the table
    triples = relations(scene, r.instance, r.depth_true_m, 4)
    visible = set(np.unique(r.instance).tolist())
    assert all(t.subject in visible and t.object in visible for t in triples)
    assert not any(scene.segments[t.subject].object_id == "blue_bottle" for t in triples)
    assert FLOOR_ID in visible
