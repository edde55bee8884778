"""The executor's two edges, as Protocols: where the map comes from, and how goals reach the robot."""

from __future__ import annotations

from typing import Protocol

from shared.messages import ActionGoal, MapSnapshot


class MapUnavailable(RuntimeError):
    """The map store could not be asked; the message says which URL and why."""


class MapSource(Protocol):
    """Blocking reads of the current map."""

    def snapshot(self) -> MapSnapshot:
        """The whole map now; raises MapUnavailable."""
        ...

    def prompt(self) -> str | None:
        """The map store's compact text form for an LLM prompt, or None when it has none."""
        ...


class RobotLink(Protocol):
    """Sends goals and cancels; results, feedback and state come back through ``Executor.post``."""

    def send_goal(self, goal: ActionGoal) -> None: ...

    def cancel_goal(self, goal_id: str) -> None: ...
