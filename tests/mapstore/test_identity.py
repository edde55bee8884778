"""Step 5b, identity: a second track of an object is absorbed, converged duplicates merge, a move keeps the id."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from services.mapstore.projection import FrameView, observe
from services.mapstore.tracks import Track
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, Steps

SECOND_NS = 1_000_000_000
ELSEWHERE = replace(BOTTLE, centre=(1.6, 1.9, 0.9))


def track(steps: Steps, det: Detections, confirm: bool = True) -> Track:
    obs = observe(FrameView.of(det), det.entities, 0.2, 4.0)
    (t,) = steps.lifecycle.create(obs, set(), det.stamp_ns).values()
    if confirm:
        t.hits, t.agreed = 2, True
        steps.lifecycle.confirm(t, det.stamp_ns)
    return t


def test_a_new_track_on_a_known_object_is_absorbed(steps: Steps, shoot: Callable[..., Detections]) -> None:
    known = track(steps, shoot([BOTTLE]))
    again = track(steps, shoot([BOTTLE], stamp_ns=SECOND_NS), confirm=False)
    assert steps.identity.coinciding(again) is known
    assert steps.identity.absorb(known, again, SECOND_NS) == []
    assert known.hits == 3 and known.last_seen_ns == SECOND_NS and again.key not in steps.table.tracks


def test_converged_duplicates_merge_into_the_older_id(steps: Steps, shoot: Callable[..., Detections]) -> None:
    old = track(steps, shoot([BOTTLE]))
    young = track(steps, shoot([ELSEWHERE], stamp_ns=SECOND_NS))
    assert (old.id, young.id) == ("bottle-1", "bottle-2")
    assert steps.identity.merge_duplicates([old.key, young.key], 2 * SECOND_NS) == []  # apart: two bottles
    steps.table.move(young, steps.table.mean(old) + 0.01)
    (ev,) = steps.identity.merge_duplicates([young.key], 2 * SECOND_NS)
    assert (ev.kind, ev.payload.id) == ("object_removed", "bottle-2")
    assert list(steps.table.tracks.values()) == [old] and old.hits == 4


def test_a_moved_object_keeps_its_id_and_takes_the_new_place(steps: Steps, shoot: Callable[..., Detections]) -> None:
    old = track(steps, shoot([BOTTLE]))
    new = track(steps, shoot([ELSEWHERE], stamp_ns=SECOND_NS))
    assert old.published is not None
    was = old.published.position
    events = steps.identity.take_over(old, new, 2 * SECOND_NS)
    assert [e.kind for e in events] == ["object_removed", "object_moved"]
    assert events[1].payload.id == "bottle-1" and events[1].from_position == was
    np.testing.assert_allclose(steps.table.mean(old), ELSEWHERE.centre, atol=0.05)
    assert old.state == "present" and new.key not in steps.table.tracks


def test_a_missed_object_merges_with_a_same_colour_one_first_seen_after_it(
    steps: Steps, shoot: Callable[..., Detections]
) -> None:
    old = track(steps, shoot([BOTTLE]))
    red = track(steps, shoot([replace(ELSEWHERE, colour="red")], stamp_ns=SECOND_NS))
    assert steps.identity.merge_moved(old, 2 * SECOND_NS) == []  # another colour: another bottle
    steps.table.drop(red)
    track(steps, shoot([ELSEWHERE], stamp_ns=SECOND_NS))
    kinds = [e.kind for e in steps.identity.merge_moved(old, 2 * SECOND_NS)]
    assert kinds == ["object_removed", "object_moved"] and old.id == "bottle-1"
