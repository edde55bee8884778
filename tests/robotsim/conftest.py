"""Small worlds and cameras for the simulator's tests."""

from __future__ import annotations

from typing import Any

import pytest

from shared.messages import CameraInfo
from shared.world import World, world_from_data

CAMERA = CameraInfo(width=320, height=240, fx=262.5, fy=262.5, cx=159.5, cy=119.5)


def room_world(**extra: Any) -> World:
    """One 8 m x 8 m room with a table at (2, 0), a user at (-1, 1), the robot at the origin."""
    data: dict[str, Any] = {
        "name": "test_room",
        "robot": {"pose": [0.0, 0.0, 0.0]},
        "user": {"position": [-1.0, 1.0]},
        "rooms": [{"id": "room", "name": "room", "polygon": [[-4, -4], [4, -4], [4, 4], [-4, 4]]}],
        "furniture": [{"id": "table", "label": "table", "position": [2.0, 0.0], "size": [1.0, 0.8, 0.75]}],
        "objects": [
            {"id": "blue_bottle", "label": "bottle", "colour": "blue", "on": "table", "at": [-0.2, 0.0]},
            {"id": "red_cup", "label": "cup", "colour": "red", "on": "table", "at": [0.2, 0.2]},
        ],
    }
    data.update(extra)
    return world_from_data(data, "test_room")


@pytest.fixture
def world() -> World:
    return room_world()
