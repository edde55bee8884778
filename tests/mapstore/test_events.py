"""Step 7, events: revisions in order, and a track's record published only when it changed enough."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from services.mapstore.events import replay
from services.mapstore.projection import FrameView, observe
from services.mapstore.tracks import Track
from shared.messages import Detections
from tests.mapstore.conftest import BOTTLE, Steps


def confirmed(steps: Steps, det: Detections) -> Track:
    obs = observe(FrameView.of(det), det.entities, 0.2, 4.0)
    t = steps.table.open(obs.entities[0], obs.depth_m[0], det.stamp_ns)
    t.id, t.state = "bottle-1", "present"
    return t


def test_each_event_takes_the_next_revision_and_marks_what_it_leaves_stale(
    steps: Steps, shoot: Callable[..., Detections]
) -> None:
    t = confirmed(steps, shoot([BOTTLE]))
    (added,) = steps.publisher.publish(t, 0)
    assert (added.kind, added.revision, steps.log.revision) == ("object_added", 1, 1)
    assert steps.log.needs_snapshot and steps.log.relations_stale and steps.log.geometry_stale


def test_small_changes_are_not_published_and_large_ones_are(steps: Steps, shoot: Callable[..., Detections]) -> None:
    s = steps.table.settings
    t = confirmed(steps, shoot([BOTTLE]))
    steps.publisher.publish(t, 0)
    steps.log.needs_snapshot = steps.log.geometry_stale = False
    steps.table.move(t, steps.table.mean(t) + np.array([0.005, 0.0, 0.0]))
    assert steps.publisher.publish(t, 1) == [] and not steps.publisher.changed_many([t]).any()
    steps.table.move(t, steps.table.mean(t) + np.array([s.publish_min_move_m, 0.0, 0.0]))
    assert steps.publisher.changed_many([t]).tolist() == [True]
    (ev,) = steps.publisher.publish_changed([t], 2)
    assert ev.kind == "object_updated" and not steps.log.needs_snapshot  # the journal can redo it
    steps.table.move(t, steps.table.mean(t) + np.array([s.move_event_min_m, 0.0, 0.0]))
    (ev,) = steps.publisher.publish(t, 3)
    assert ev.kind == "object_moved" and ev.from_position is not None and steps.log.needs_snapshot


def test_replay_of_the_events_is_the_published_state(steps: Steps, shoot: Callable[..., Detections]) -> None:
    t = confirmed(steps, shoot([BOTTLE]))
    events = steps.publisher.publish(t, 0)
    steps.table.move(t, steps.table.mean(t) + np.array([0.3, 0.0, 0.0]))
    events += steps.publisher.publish(t, 1)
    objects, _ = replay(events)
    assert objects == {"bottle-1": t.published}
    objects, _ = replay([*events, *steps.publisher.removed(t, 2)])
    assert objects == {}
