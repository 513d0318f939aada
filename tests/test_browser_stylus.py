"""The stylus in a real browser: Shift+drag on the right lung in Debian's Chromium presses it.

Software WebGL draws about one frame in two seconds here, so the test waits for the page's own events
to reach the server and checks what the server did and what the panel says, never how fast.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from server.haptics.surfaces import rotation_from_wxyz
from server.stylus import camera_ray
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


def _camera_held(camera, seconds: float) -> bool:
    """True when the camera has not moved over ``seconds``."""
    before = (tuple(camera.position), tuple(camera.wxyz), camera.fov, camera.aspect)
    time.sleep(seconds)
    return before == (tuple(camera.position), tuple(camera.wxyz), camera.fov, camera.aspect)


def _aim_at_lung(app, camera) -> tuple[float, float] | None:
    """A screen point whose ray first meets the right lung, from its anterior face inward, or None."""
    lung = app.stylus.desk.surfaces.positions("lung_R")
    centre = lung.mean(axis=0)
    for vertex in lung[np.argsort(-lung[:, 1])[:40]]:  # the anterior face, toward the initial camera
        u, v = _screen_point(camera, 0.8 * vertex + 0.2 * centre)
        if not (0.05 < u < 0.95 and 0.05 < v < 0.95):
            continue
        origin, direction = camera_ray(camera.position, camera.wxyz, camera.fov, camera.aspect, (u, v))
        hit = app.stylus.desk.pick(origin, direction)
        if hit is not None and hit.organ_id == "lung_R":
            return u, v
    return None


def test_a_shift_drag_on_the_lung_presses_it_and_the_panel_names_it(app_factory, browser_page):  # noqa: F811
    app = app_factory()
    page = browser_page
    page.goto(app.url)
    page.get_by_role("button", name="Pause", exact=True).wait_for(state="visible")
    assert eventually(lambda: len(app.sessions) == 1, 30.0)
    (session_id,) = app.sessions
    session = app.sessions[session_id]
    app.scheduler.call(lambda: app.set_view_state(app.view_state.with_changes(hidden_groups=CHEST_WALL_GROUPS)))
    # The browser reports its camera once it has drawn, and again while its layout settles; aim only at a
    # camera that has held still, and at a point whose ray the server sees meet the lung first.
    assert eventually(lambda: session.client.camera.fov > 0 and session.client.camera.aspect > 0, 60.0)
    assert eventually(lambda: _camera_held(session.client.camera, 2.0), 60.0), "the browser's camera kept moving"
    page.wait_for_timeout(6000)  # a few software frames, so the page's picking sees the hidden chest wall
    aim = _aim_at_lung(app, session.client.camera)
    assert aim is not None, "no point of the right lung is in view, unhidden, from the browser's camera"
    box = page.locator("canvas").first.bounding_box()
    x, y = box["x"] + aim[0] * box["width"], box["y"] + aim[1] * box["height"]
    try:
        page.keyboard.down("Shift")
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 6, y, steps=6)
        assert eventually(lambda: app.stylus.desk.stroking(session_id), 60.0), "the drag did not start a stroke"
        pressed = eventually(lambda: "lung_R" in app.sim.bus.latest().undented, 60.0)
        assert pressed, f"the lung was not pressed; the stylus reports {app.stylus.desk.contact(session_id)}"
        page.get_by_text("Touching Right lung", exact=False).first.wait_for(state="attached")
        page.mouse.up()
        page.keyboard.up("Shift")
        assert eventually(lambda: not app.stylus.desk.stroking(session_id), 60.0)
        assert eventually(lambda: app.sim.bus.latest().undented == {}, 60.0)
    except BaseException:
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "stylus-drag-failure.png"))
        raise
