"""The stylus in a real browser: Shift+drag on the right lung in Debian's Chromium presses it.

Software WebGL draws about one frame in two seconds here, so the test waits for the page's own events
to reach the server and checks what the server did and what the panel says, never how fast.
"""

from __future__ import annotations

import numpy as np
import pytest

from server.haptics.surfaces import rotation_from_wxyz
from server.view_state import CHEST_WALL_GROUPS
from tests.server_support import eventually
from tests.test_browser import ARTIFACTS, browser_page  # noqa: F401 - the fixture

pytestmark = pytest.mark.browser


def _screen_point(camera, point) -> tuple[float, float]:
    """Where ``point`` appears on a viser camera's image, OpenCV-normalised (inverse of stylus.camera_ray)."""
    rotation = rotation_from_wxyz(camera.wxyz)
    q = rotation.T @ (np.asarray(point, dtype=float) - np.asarray(camera.position, dtype=float))
    focal = 0.5 / np.tan(camera.fov / 2.0)
    return 0.5 + q[0] / q[2] * focal / camera.aspect, 0.5 + q[1] / q[2] * focal


def test_a_shift_drag_on_the_lung_presses_it_and_the_panel_names_it(app_factory, browser_page):  # noqa: F811
    app = app_factory()
    page = browser_page
    page.goto(app.url)
    page.get_by_role("button", name="Pause", exact=True).wait_for(state="visible")
    assert eventually(lambda: len(app.sessions) == 1, 30.0)
    (session_id,) = app.sessions
    session = app.sessions[session_id]
    app.scheduler.call(lambda: app.set_view_state(app.view_state.with_changes(hidden_groups=CHEST_WALL_GROUPS)))
    # The browser reports its camera once it has drawn; then the lung's place on screen is known.
    assert eventually(lambda: session.client.camera.fov > 0 and session.client.camera.aspect > 0, 60.0)
    lung = app.stylus.desk.surfaces.positions("lung_R")
    front = lung[np.argmax(lung[:, 1])]  # the anterior face, toward the initial (anterior) camera
    target = 0.8 * front + 0.2 * lung.mean(axis=0)
    u, v = _screen_point(session.client.camera, target)
    box = page.locator("canvas").first.bounding_box()
    x, y = box["x"] + u * box["width"], box["y"] + v * box["height"]
    page.wait_for_timeout(6000)  # a few software frames, so the page's picking sees the hidden chest wall
    try:
        page.keyboard.down("Shift")
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 6, y, steps=6)
        assert eventually(lambda: app.stylus.desk.stroking(session_id), 60.0), "the drag did not start a stroke"
        assert eventually(lambda: "lung_R" in app.sim.bus.latest().undented, 60.0), "the lung was not pressed"
        page.get_by_text("Touching Right lung", exact=False).first.wait_for(state="attached")
        page.mouse.up()
        page.keyboard.up("Shift")
        assert eventually(lambda: not app.stylus.desk.stroking(session_id), 60.0)
        assert eventually(lambda: app.sim.bus.latest().undented == {}, 60.0)
    except BaseException:
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "stylus-drag-failure.png"))
        raise
