"""Step 5c, lifecycle: tentative tracks are created, confirmed with an id or dropped; objects go missing, are
removed, and come back under their id."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from services.mapstore.projection import FrameView, Observations, observe
from services.mapstore.tracks import TENTATIVE, Track
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, CUP, Steps

SECOND_NS = 1_000_000_000


def observed(det: Detections) -> Observations:
    return observe(FrameView.of(det), det.entities, 0.2, 4.0)


def confirmed(steps: Steps, det: Detections) -> Track:
    """The first entity of ``det`` as a tentative track that has agreed twice, then advanced: an object."""
    (t,) = steps.lifecycle.create(observed(det), set(), det.stamp_ns).values()
    t.hits, t.agreed = steps.table.settings.confirm_observations, True
    steps.lifecycle.advance({t.key}, {t.key}, det.stamp_ns)
    return t


def test_unmatched_entities_open_tentative_tracks(steps: Steps, shoot: Callable[..., Detections]) -> None:
    obs = observed(shoot([BOTTLE, CUP], stamp_ns=3))
    made = steps.lifecycle.create(obs, {1}, 3)  # the cup was matched
    assert list(made) == [obs.entities[0].index]
    (t,) = made.values()
    assert t.state == TENTATIVE and t.label == "bottle" and t.first_seen_ns == 3


def test_the_held_object_seen_in_the_gripper_is_not_a_new_track(steps: Steps, shoot: Callable[..., Detections]) -> None:
    held = confirmed(steps, shoot([BOTTLE]))
    held.state, steps.table.held_key = "held", held.key
    made = steps.lifecycle.create(observed(shoot([BOTTLE], stamp_ns=5)), set(), 5)
    assert list(made.values()) == [held] and held.last_seen_ns == 5 and len(steps.table) == 1


def test_agreeing_hits_confirm_with_the_next_id_of_the_label(steps: Steps, shoot: Callable[..., Detections]) -> None:
    t = confirmed(steps, shoot([BOTTLE]))
    assert (t.id, t.state) == ("bottle-1", "present")
    assert steps.log.revision == 1 and t.published is not None
    other = replace(BOTTLE, centre=(1.6, 1.9, 0.9))
    assert confirmed(steps, shoot([other])).id == "bottle-2"


def test_a_tentative_track_missed_twice_or_too_old_is_dropped_without_an_event(
    steps: Steps, shoot: Callable[..., Detections]
) -> None:
    s = steps.table.settings
    (missed,) = steps.lifecycle.create(observed(shoot([BOTTLE])), set(), 0).values()
    (old,) = steps.lifecycle.create(observed(shoot([CUP])), set(), 0).values()
    missed.tentative_misses = s.tentative_max_misses
    assert steps.lifecycle.advance(set(), set(), int(s.tentative_timeout_s * SECOND_NS) + 1) == []
    assert missed.key not in steps.table.tracks and old.key not in steps.table.tracks


def test_existence_below_the_thresholds_makes_missing_then_removed(
    steps: Steps, shoot: Callable[..., Detections]
) -> None:
    t = confirmed(steps, shoot([BOTTLE]))
    t.logodds = -1.0  # p = 0.27: below missing_below (0.35)
    (ev,) = steps.lifecycle.advance({t.key}, set(), SECOND_NS)
    assert (ev.kind, ev.payload.state, t.state) == ("object_updated", "missing", "missing")
    t.logodds = -2.5  # p = 0.08: below remove_below (0.12)
    (ev,) = steps.lifecycle.advance({t.key}, set(), 2 * SECOND_NS)
    assert ev.kind == "object_removed" and t.key not in steps.table.tracks
    assert [g.obj.id for g in steps.lifecycle.graveyard] == ["bottle-1"]


def test_a_removed_object_seen_again_within_the_window_keeps_its_id(
    steps: Steps, shoot: Callable[..., Detections]
) -> None:
    t = confirmed(steps, shoot([BOTTLE]))
    steps.lifecycle.remove(t, SECOND_NS)
    moved = replace(BOTTLE, centre=(1.6, 1.9, 0.9))
    again = confirmed(steps, shoot([moved], stamp_ns=2 * SECOND_NS))
    assert again.id == "bottle-1" and steps.lifecycle.graveyard == []
    assert steps.lifecycle.id_counters == {"bottle": 1}


def test_a_missing_object_detected_again_is_present(steps: Steps, shoot: Callable[..., Detections]) -> None:
    t = confirmed(steps, shoot([BOTTLE]))
    t.logodds = -1.0
    steps.lifecycle.advance({t.key}, set(), SECOND_NS)
    assert t.state == "missing"
    t.logodds = -0.5  # p = 0.38: a detection brought it back above missing_below
    assert steps.lifecycle.advance({t.key}, set(), 2 * SECOND_NS) == []  # not detected: stays missing
    (ev,) = steps.lifecycle.advance({t.key}, {t.key}, 2 * SECOND_NS)
    assert (ev.payload.state, t.state) == ("present", "present")
