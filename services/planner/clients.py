"""Real adapters behind the executor's ports: the mapstore over HTTP, the robot over Zenoh."""

from __future__ import annotations

import logging

import httpx
import msgspec

from services.planner.ports import MapUnavailable
from shared.bus import Bus
from shared.messages import ActionCancel, ActionGoal, MapSnapshot
from shared.topics import ACTION_CANCEL, ACTION_GOAL

log = logging.getLogger("timesight.planner.clients")


class HttpMapClient:
    """``GET /map`` and ``GET /map?format=prompt`` of the mapstore (blocking, with a timeout)."""

    def __init__(self, base_url: str, timeout_s: float = 5.0) -> None:
        self.base_url = base_url.rstrip("/")
        self._http = httpx.Client(base_url=self.base_url, timeout=timeout_s)
        self._decoder = msgspec.json.Decoder(MapSnapshot)

    def snapshot(self) -> MapSnapshot:
        try:
            response = self._http.get("/map")
            response.raise_for_status()
            return self._decoder.decode(response.content)
        except httpx.HTTPError as e:
            raise MapUnavailable(f"GET {self.base_url}/map failed: {e}") from e
        except msgspec.ValidationError as e:
            raise MapUnavailable(f"GET {self.base_url}/map is not a MapSnapshot: {e}") from e
        except msgspec.DecodeError as e:
            raise MapUnavailable(f"GET {self.base_url}/map is not JSON: {e}") from e

    def prompt(self) -> str | None:
        try:
            response = self._http.get("/map", params={"format": "prompt"})
        except httpx.HTTPError as e:
            raise MapUnavailable(f"GET {self.base_url}/map?format=prompt failed: {e}") from e
        if response.status_code != 200 or not response.headers.get("content-type", "").startswith("text/plain"):
            return None
        return response.text

    def close(self) -> None:
        self._http.close()


class ZenohRobotLink:
    """Publishes ActionGoal and ActionCancel on the robot's keys (reliable, blocking congestion)."""

    def __init__(self, bus: Bus) -> None:
        self._goals = bus.publisher(ACTION_GOAL)
        self._cancels = bus.publisher(ACTION_CANCEL)

    def send_goal(self, goal: ActionGoal) -> None:
        log.info("goal %s: %s %s", goal.goal_id, goal.action, goal.target)
        self._goals.put(goal)

    def cancel_goal(self, goal_id: str) -> None:
        log.info("cancel %s", goal_id)
        self._cancels.put(ActionCancel(goal_id=goal_id))
