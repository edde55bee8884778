"""The web viewer in headless Chromium: objects appear on the plan, and a move shows up live."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from services.mapstore.synthetic import Box
from shared.topics import DETECTIONS
from tests.browser import Browser
from tests.mapstore.test_service import BOTTLE, TABLE, MapstoreProc, client, frames, wait_for

pytestmark = pytest.mark.integration

DRAWN = """JSON.stringify(Object.fromEntries([...document.querySelectorAll('g.object')].map(
    g => [g.dataset.label, [parseFloat(g.dataset.x), parseFloat(g.dataset.y)]])))"""


def test_viewer_shows_objects_and_follows_a_move(router: str, spawn: object, tmp_path: Path) -> None:
    import json

    ms = MapstoreProc(spawn, router, tmp_path / "map.sqlite")
    ms.wait_ready()
    browser = Browser(tmp_path / "profile")
    try:
        with client(router) as bus:
            pub = bus.publisher(DETECTIONS)
            time.sleep(0.3)
            for det in frames(8, [TABLE, BOTTLE]):
                pub.put(det)
                time.sleep(0.05)
            wait_for(lambda: len(ms.get("/objects").json()) == 2)
            browser.goto(ms.url + "/")
            browser.wait_for("document.querySelectorAll('g.object').length == 2")
            drawn = json.loads(browser.evaluate(DRAWN))
            np.testing.assert_allclose(drawn["bottle"], BOTTLE.centre[:2], atol=0.05)
            assert browser.evaluate("document.querySelectorAll('polygon.room').length") == 6
            assert "revision" in browser.evaluate("document.getElementById('status').textContent")
            shot = Path(os.environ.get("VIEWER_SCREENSHOT", tmp_path / "viewer.png"))
            browser.screenshot(shot)
            assert shot.stat().st_size > 10_000

            moved = Box("bottle", "bottle", (1.75, 1.6, 0.87), (0.08, 0.08, 0.24), "blue")
            for det in frames(12, [TABLE, moved], start_seq=50):
                pub.put(det)
                time.sleep(0.05)
            browser.wait_for(
                "Math.abs(parseFloat(document.querySelector('g.object[data-label=bottle]').dataset.x) - 1.75) < 0.05"
            )
    finally:
        browser.close()
