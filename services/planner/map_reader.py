"""The executor's reads of the map: a MapView now, waiting out a map store that restarts."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from services.planner.mapview import MapView, Point2
from services.planner.ports import MapSource, MapUnavailable

log = logging.getLogger("timesight.planner.executor")


class MapReader:
    """Blocking reads of ``source``; ``stopped`` ends a wait early (the planner is shutting down)."""

    def __init__(self, source: MapSource, user_xy: Point2 | None, wait_s: float, stopped: Callable[[], bool]) -> None:
        self.source = source
        self.user_xy = user_xy
        self.wait_s = wait_s
        self._stopped = stopped

    def view(self) -> MapView:
        """The current map; while the map store does not answer, retry for ``wait_s``, then raise MapUnavailable."""
        deadline = time.monotonic() + self.wait_s
        warned = False
        while True:
            try:
                return MapView(self.source.snapshot(), self.user_xy)
            except MapUnavailable as e:
                if time.monotonic() >= deadline or self._stopped():
                    raise
                if not warned:
                    log.warning("map unavailable (%s); retrying for up to %.0f s", e, self.wait_s)
                    warned = True
                pause = time.monotonic() + 1.0
                while time.monotonic() < pause and not self._stopped():
                    time.sleep(0.05)

    def prompt(self) -> str | None:
        """The map store's prompt text, or None when it has none or does not answer."""
        try:
            return self.source.prompt()
        except MapUnavailable:
            return None
