"""Classroom access (issue 7): every state-changing path is refused to followers on the server,
the presenter key never travels to a follower, and the page fetches nothing from the internet.

``test_server_lecture.py`` has the single forged messages; these tests go through *every*
presenter control and action, and read the raw bytes a follower's connection carries.
"""

from __future__ import annotations

import html
import inspect
import logging
import re
import urllib.request
from pathlib import Path

import pytest
import zstandard

from server.actions import Actions
from server.wire import WireClient
from tests.server_support import eventually, presenter_and_follower, settle

# The Chromium fixture of the browser tests (Debian's Chromium; under CI=true a missing one fails).
from tests.test_browser import browser_page  # noqa: F401

# Long and unusual, so finding it in a byte stream cannot be a coincidence.
KEY = "zq7x-key-never-leaks-4k2m"

# Actions that change only the caller's own browser; everything else must be @shared (presenters
# only). A new action lands in one list or the other by a decision, not by default.
PER_BROWSER_ACTIONS = {
    "camera_preset": ("left",),
    "cycle_display_preset": (),
    "refresh_presenter": (),
    "resync": (),
    "set_detail": ("full",),
    "set_display_preset": ("projector",),
    "set_follow": (False,),
    "toggle_detail": (),
    "toggle_follow": (),
    "try_key": ("not-the-key",),
}


class CapturingClient(WireClient):
    """A raw client that also keeps every frame it received, decompressed."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.raw: list[bytes] = []

    def _on_frame(self, data: bytes) -> None:
        inner = int.from_bytes(data[0:8], "little")
        compressed = int.from_bytes(data[8:16], "little")
        # msgpack carries strings as plain UTF-8; the raw buffers after it are kept as they are.
        payload = zstandard.ZstdDecompressor().decompress(data[16 : 16 + compressed], max_output_size=inner)
        with self._condition:
            self.raw.append(payload + data[16 + compressed :])
        super()._on_frame(data)

    def received(self) -> bytes:
        with self._condition:
            return b"".join(self.raw)


@pytest.fixture
def lecture(app_factory, clients):
    """A key-mode server with one presenter (entered the key) and one follower."""
    app = app_factory(presenter_key=KEY)
    presenter, follower = presenter_and_follower(app, clients, KEY)
    return app, presenter, follower


def _session_of(app, client_count_before: int):
    return app.sessions[sorted(app.sessions)[client_count_before]]


def _shared_state(app):
    return (app.actions.snapshot(), app.lead_id, sorted(s.id for s in app.presenters()))


def test_every_action_is_either_per_browser_or_presenters_only():
    public = {
        name
        for name, method in inspect.getmembers(Actions, inspect.isfunction)
        if not name.startswith("_") and name not in ("run", "snapshot")
    }
    unshared = {name for name in public if not getattr(getattr(Actions, name), "shared", False)}
    assert unshared == set(PER_BROWSER_ACTIONS), (
        "an action that is not @shared changes only the caller's browser; review it and list it "
        f"in PER_BROWSER_ACTIONS, or mark it @shared: {sorted(unshared ^ set(PER_BROWSER_ACTIONS))}"
    )


def test_a_follower_is_refused_every_shared_action_and_each_refusal_is_logged(lecture, caplog):
    app, _presenter, _follower = lecture
    follower = _session_of(app, 1)
    assert not follower.presenter
    shared = [
        name
        for name, method in inspect.getmembers(Actions, inspect.isfunction)
        if getattr(method, "shared", False)
    ]
    before = _shared_state(app)
    with caplog.at_level(logging.WARNING, logger="ribcage.lecture"):
        # The role is checked before the arguments are looked at, so no arguments are needed.
        results = {
            name: app.scheduler.call(lambda n=name: app.actions.run(follower, n, ())) for name in shared
        }
    assert not any(results.values()), [name for name, ran in results.items() if ran]
    assert app.actions.refused == len(shared)
    assert _shared_state(app) == before
    logged = " ".join(r.getMessage() for r in caplog.records)
    for name in shared:
        assert f"refused {name} from client {follower.id} (127.0.0.1:" in logged, name


def test_per_browser_actions_of_a_follower_leave_the_lecture_alone(lecture):
    app, _presenter, _follower = lecture
    follower = _session_of(app, 1)
    before = _shared_state(app)
    for name, args in PER_BROWSER_ACTIONS.items():
        assert app.scheduler.call(lambda n=name, a=args: app.actions.run(follower, n, a)), name
    settle(app)
    assert _shared_state(app) == before
    assert not follower.presenter


def _forged_value(element):
    value = element.value
    if element.kind == "GuiButtonMessage":
        return True
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        high = element.props.get("max")
        return high if isinstance(high, (int, float)) and high != value else value + 1
    options = element.props.get("options")
    if options:
        others = [option for option in options if option != value]
        return others[0] if others else value
    return "forged"


def test_forging_every_presenter_control_and_command_from_a_follower_changes_nothing(lecture, caplog):
    app, presenter, follower = lecture
    before = _shared_state(app)
    follower_id = _session_of(app, 1).id
    with presenter._condition:
        elements = list(presenter.gui.values())
        commands = list(presenter.commands)
    assert len(elements) > 50 and len(commands) > 20  # the whole panel, not a sample
    refused_before = sum(app.guard.refused.values())
    with caplog.at_level(logging.WARNING, logger="ribcage.lecture"):
        for element in elements:
            follower.send("GuiUpdateMessage", uuid=element.uuid, updates={"value": _forged_value(element)})
        for uuid in commands:
            follower.trigger(uuid)
        forged = len(elements) + len(commands)
        assert eventually(lambda: sum(app.guard.refused.values()) - refused_before >= forged, 30.0)
        settle(app)
    assert sum(app.guard.refused.values()) - refused_before == forged
    assert app.guard.refused_by_client[follower_id] == forged
    assert _shared_state(app) == before
    assert not follower.has_gui("Pause")
    lines = [r.getMessage() for r in caplog.records if f"client {follower_id} (127.0.0.1:" in r.getMessage()]
    # The first refusals are logged one by one, then the flood is counted silently (said once).
    assert sum("refused" in line for line in lines) >= 20
    assert any("counting them silently" in line for line in lines)


def test_the_presenter_key_is_never_sent_to_a_follower(app_factory, clients):
    app = app_factory(presenter_key=KEY)
    url = f"ws://127.0.0.1:{app.port}"
    watcher = CapturingClient(url).start()
    guesser = CapturingClient(url).start()
    try:
        assert eventually(lambda: bool(watcher.gui) and bool(guesser.gui), 30.0)
        guesser.set_value(guesser.wait_gui("Presenter key").uuid, "wrong-guess")
        guesser.click(guesser.find_gui("Present").uuid)
        presenter = clients(app)
        presenter.set_value(presenter.wait_gui("Presenter key").uuid, KEY)
        presenter.click(presenter.find_gui("Present").uuid)
        assert presenter.wait_until(lambda: presenter.has_gui("Pause"), 30.0)
        presenter.trigger(presenter.find_command("Camera: right view"))
        presenter.click(presenter.find_gui("Pause").uuid)
        assert eventually(lambda: app.sim.paused, 30.0)
        frames = len(watcher.raw)
        assert watcher.wait_until(lambda: len(watcher.raw) > frames + 20, 30.0)
        late = CapturingClient(url).start()  # its replay holds everything shared so far
        try:
            assert late.wait_until(lambda: bool(late.gui), 30.0)
            streams = {"watcher": watcher.received(), "guesser": guesser.received(), "late": late.received()}
        finally:
            late.close()
    finally:
        watcher.close()
        guesser.close()
    for name, data in streams.items():
        # The capture itself works: the follower's own panel text is there in plain bytes.
        assert b"Presenter key" in data, name
        assert KEY.encode() not in data, f"the presenter key reached the {name} follower"
    with urllib.request.urlopen(app.url, timeout=30) as response:
        assert KEY.encode() not in response.read()


# --- nothing from the internet ---------------------------------------------------------------

# Every external address in viser 1.1.1's bundled client, and why none of them is ever fetched by
# a Ribcage page. An address that is not listed fails the test: a viser upgrade or an added
# stylesheet must be reviewed before it can make a classroom browser call out.
_KNOWN_EXTERNAL_HOSTS = {
    "github.com": "contributor and source links in viser's About dialog",
    "viser.studio": "documentation link in the About dialog (the logo menu is hidden)",
    "docs.pmnd.rs": "URL inside a react-three-fiber error message",
    "react.dev": "URL inside React's error messages",
    "fb.me": "URL inside a React warning",
    "mantine.dev": "URL inside a Mantine warning",
    "opencollective.com": "funding URL in a comment",
    "jcgt.org": "paper reference in a shader comment",
    "www.w3.org": "XML namespace names, compared as strings",
    # Draco mesh decoders, fetched only to decode a Draco-compressed glTF; Ribcage sends plain
    # meshes (checked below), so the loader never runs.
    "www.gstatic.com": "Draco decoder path, used only for compressed glTF",
}
_URL = re.compile(rb"https?://([A-Za-z0-9.-]+)")
_ALPHABET = "!#$%()*+,-./0123456789:;=?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_abcdefghijklmnopqrstuvwxyz{|}~"


def _viser_bundle(page: str) -> bytes:
    """The JavaScript and CSS that viser 1.1.1's page unpacks into itself (base-88 of zstd)."""
    match = re.search(r'<script data-p="([^"]*)" data-ss="(\d+)" data-cs="(\d+)">', page)
    assert match, "viser's page layout changed; this test decodes the 1.1.1 bundle"
    text = html.unescape(match.group(1))
    digits = {c: i for i, c in enumerate(_ALPHABET)}
    out = bytearray()
    whole = len(text) // 5 * 5
    for start in range(0, whole, 5):
        value = 0
        for char in text[start : start + 5]:
            value = value * 88 + digits[char]
        out += value.to_bytes(4, "big")
    if len(text) % 5:
        value = 0
        for char in text[whole:]:
            value = value * 88 + digits[char]
        out += value.to_bytes(len(text) % 5 - 1, "big")
    size = int(match.group(2)) + int(match.group(3))
    bundle = zstandard.ZstdDecompressor().decompress(bytes(out), max_output_size=size)
    assert len(bundle) == size
    return bundle


def test_the_served_page_refers_to_no_unreviewed_external_address(app_factory, clients):
    app = app_factory()
    with urllib.request.urlopen(app.url, timeout=30) as response:
        page = response.read().decode()
    outside = re.sub(r'<script data-p="[^"]*"', "", page)
    assert not re.search(
        r"<(script|link|img|iframe)[^>]+(src|href)=[\"']?(https?:)?//", outside, re.IGNORECASE
    )
    bundle = _viser_bundle(page)
    hosts = {match.group(1).decode() for match in _URL.finditer(bundle)}
    assert hosts, "the decoded bundle should contain at least the XML namespaces"
    assert hosts <= set(_KNOWN_EXTERNAL_HOSTS), sorted(hosts - set(_KNOWN_EXTERNAL_HOSTS))
    # What Ribcage injects into the page (stylesheets, markdown) refers to nothing outside.
    client = clients(app)
    injected = " ".join(
        str(e.props.get("content", "")) + str(e.props.get("_markdown", "")) for e in client.gui.values()
    )
    assert not re.search(r"https?://|@import|url\(", injected), injected[:400]
    assert not any(node["kind"] == "GlbMessage" for node in client.nodes.values())
    for stylesheet in (Path(__file__).resolve().parent.parent / "web_assets").glob("*.css"):
        assert not re.search(r"https?://|@import|url\(", stylesheet.read_text()), stylesheet.name


@pytest.mark.browser
def test_a_real_browser_page_requests_nothing_from_another_origin(app_factory, browser_page):  # noqa: F811
    app = app_factory(presenter_key="browser-key")
    page = browser_page
    origin = app.url.rstrip("/")
    elsewhere: list[str] = []

    def refuse(route) -> None:
        # Recorded and refused, so the test itself never reaches the internet.
        elsewhere.append(route.request.url)
        route.abort()

    page.context.route(lambda url: not url.startswith((origin, "data:", "blob:")), refuse)
    page.goto(app.url)
    page.get_by_role("tab", name="Watch").wait_for(state="visible")
    assert eventually(lambda: len(app.sessions) == 1, 60.0)
    page.wait_for_timeout(3000)  # let the scene replay arrive and the renderer load what it needs
    assert elsewhere == []
