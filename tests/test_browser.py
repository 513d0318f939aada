"""The viewer in a real browser: Debian's Chromium driven by Playwright (no downloaded browser).

WebGL runs in software here (about one frame every two seconds), so these tests check content and
behaviour, never frame rates. They also record what the page's own websocket received, decoded
with ``server.wire``, to see that a click in the panel reached the scene.

Under ``CI=true`` a missing Chromium or Playwright fails the test; elsewhere it is skipped.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from tests.server_support import eventually

pytestmark = pytest.mark.browser

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
# Software rendering makes the page slow to react; these are upper bounds, not expectations.
SLOW_MS = 90_000


def _missing(reason: str):
    if os.environ.get("CI") == "true":
        pytest.fail(f"browser test cannot run under CI: {reason}")
    pytest.skip(reason)


@contextlib.contextmanager
def open_page(viewport=None):
    """A page in Debian's Chromium with a throwaway profile (skipped, or failed under CI, without it)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("the playwright Python package is not installed (pip install -e '.[dev]')")
    if not (os.path.exists(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        _missing(f"{CHROMIUM} not found (Debian: apt-get install -y chromium)")
    profile = tempfile.mkdtemp(prefix="ribcage-chromium-")
    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            profile,
            executable_path=CHROMIUM,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport=viewport or {"width": 1000, "height": 700},
        )
        try:
            page = context.pages[0] if context.pages else context.new_page()
            page.set_default_timeout(SLOW_MS)
            yield page
        finally:
            context.close()
            shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def browser_page():
    with open_page() as page:
        yield page


def _scene_pixels(page):
    """The 3-D view left of the control panel, as an RGB array (the panel floats on the right)."""
    import io

    from PIL import Image

    size = page.viewport_size
    png = page.screenshot(
        clip={"x": 0, "y": 60, "width": size["width"] * 0.55, "height": size["height"] - 120}, timeout=SLOW_MS
    )
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def _rendered(page, seconds: float = 6.0):
    """Wait for the software renderer to draw a few frames of a still scene, then grab it."""
    page.wait_for_timeout(seconds * 1000)
    return _scene_pixels(page)


def test_the_viewer_loads_and_its_controls_drive_the_server(app_factory, browser_page):
    app = app_factory()
    page = browser_page
    page.goto(app.url)
    pause = page.get_by_role("button", name="Pause", exact=True)
    pause.wait_for(state="visible")
    # The panel shows the presenter's controls.
    for label in ("Speed (×)", "Pattern", "Position in breath (%)"):
        assert page.get_by_text(label, exact=True).first.is_visible(), label
    assert page.get_by_role("tab", name="View").is_visible()
    assert eventually(lambda: len(app.sessions) == 1, 30.0)

    pause.click()
    assert eventually(lambda: app.sim.paused, 30.0), "clicking Pause did not pause the server"
    page.get_by_role("button", name="Resume", exact=True).wait_for(state="visible")

    page.get_by_role("tab", name="View").click()
    ribs = page.get_by_role("checkbox", name="Ribs", exact=True)
    ribs.wait_for(state="attached")
    assert ribs.is_checked()
    # Paused, the scene is still: the only change between these two pictures is the toggle.
    with_ribs = _rendered(page)
    ribs.click(force=True)  # Mantine draws its own box over the input
    assert eventually(lambda: not app.view_state.group_visible("ribs"), 30.0), (
        "the toggle did not reach the server"
    )
    without_ribs = _rendered(page)
    changed = np.abs(with_ribs - without_ribs).max(axis=2) > 24
    assert changed.mean() > 0.01, f"hiding the ribs changed only {100 * changed.mean():.2f} % of the view"

    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser-viewer.png"), timeout=SLOW_MS)
    assert (ARTIFACTS / "browser-viewer.png").stat().st_size > 10_000


def test_a_follower_page_has_no_presenter_controls(app_factory, browser_page):
    app = app_factory(presenter_key="browser-key")
    page = browser_page
    page.goto(app.url)
    page.get_by_role("tab", name="Watch").wait_for(state="visible")
    assert page.get_by_text("Follow the presenter's camera", exact=True).first.is_visible()
    assert page.get_by_role("button", name="Pause", exact=True).count() == 0
    page.get_by_role("tab", name="Present").click()
    # viser's text input is not tied to its label element; take the input that follows the label.
    page.get_by_text("Presenter key", exact=True).locator("xpath=following::input[1]").fill("browser-key")
    page.get_by_role("button", name="Present", exact=True).click()
    page.get_by_role("button", name="Pause", exact=True).wait_for(state="visible")
    assert eventually(lambda: len(app.presenters()) == 1, 30.0)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser-presenter-after-key.png"), timeout=SLOW_MS)


def _record_frames(page) -> list:
    """Every message the page's websocket receives from now on, decoded with ``server.wire``."""
    from server.wire import decode_frame

    messages: list = []

    def on_socket(socket) -> None:
        def received(payload) -> None:
            if isinstance(payload, bytes):
                messages.extend(decode_frame(payload, with_buffers=False)[0])

        socket.on("framereceived", received)

    page.on("websocket", on_socket)
    return messages


def eventually_in(page, predicate, timeout_s: float) -> bool:
    """``eventually`` for a predicate over what ``page``'s event handlers record.

    Playwright's sync API runs event handlers only while the test is inside one of its calls, so
    a plain ``time.sleep`` poll would never see a frame that arrives after the last such call.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        page.wait_for_timeout(50)
    return bool(predicate())


def _last(messages: list, kind: str, **match):
    found = [
        m for m in list(messages) if m.get("type") == kind and all(m.get(k) == v for k, v in match.items())
    ]
    return found[-1] if found else None


def test_a_lesson_steps_in_lecture_mode_with_a_second_browser_following(app_factory, browser_page, tmp_path):
    from tests.lesson_support import KEY, setup_for

    app = app_factory(presenter_key=KEY, lessons=setup_for(tmp_path), stylus=False)
    presenter = browser_page
    presenter.goto(app.url)
    presenter.get_by_role("tab", name="Present").click()
    presenter.get_by_text("Presenter key", exact=True).locator("xpath=following::input[1]").fill(KEY)
    presenter.get_by_role("button", name="Present", exact=True).click()
    next_step = presenter.get_by_role("button", name="Next step ▶", exact=True)
    next_step.wait_for(state="visible")

    follower = presenter.context.new_page()
    follower.set_default_timeout(SLOW_MS)
    received = _record_frames(follower)
    follower.goto(app.url)
    follower.get_by_text("step 1 of 5", exact=False).first.wait_for(state="visible")
    assert eventually(lambda: len(app.followers()) == 1, 30.0)
    centre = app.centre

    def follower_sees(lungs_visible: bool, camera_test) -> bool:
        seen = _last(received, "SetSceneNodeVisibilityMessage", name="/thorax/lungs/left", owner="")
        camera = _last(received, "SetCameraPositionMessage")
        return (
            seen is not None
            and seen["visible"] is lungs_visible
            and camera is not None
            and camera_test(np.asarray(camera["position"]) - centre)
        )

    # Step 1: from the front, lungs hidden; step 2: from the left, lungs shown; step 3: from the right.
    assert eventually_in(follower, lambda: follower_sees(False, lambda p: p[1] > 0.3), 60.0)
    next_step.click()
    follower.get_by_text("step 2 of 5", exact=False).first.wait_for(state="visible")
    assert eventually_in(follower, lambda: follower_sees(True, lambda p: p[0] < -0.3), 60.0)

    # The question of step 2, answered by clicking in the follower's page.
    follower.get_by_role("button", name="B", exact=True).click()
    follower.get_by_text("Correct.", exact=False).first.wait_for(state="visible")
    follower.get_by_text("B is right.", exact=False).first.wait_for(state="visible")
    presenter.get_by_text("1 of 2 answered, 1 correct", exact=False).first.wait_for(state="visible")
    assert [a.picked for a in app.lessons.answers[2].values()] == [("B",)]

    next_step.click()
    follower.get_by_text("step 3 of 5", exact=False).first.wait_for(state="visible")
    assert eventually_in(follower, lambda: follower_sees(True, lambda p: p[0] > 0.3), 60.0)
    ARTIFACTS.mkdir(exist_ok=True)
    follower.screenshot(path=str(ARTIFACTS / "browser-lesson-follower.png"), timeout=SLOW_MS)
