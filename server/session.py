"""One connected browser: its role, stream detail, display preset, camera following and its GUI.

A session's GUI is rebuilt from scratch when its role changes (a follower who enters the key);
viser forgets per-client state on reload anyway, and a reconnecting browser is a new session.
All methods run on the UI thread.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from .controls import HOTKEYS, PresenterControls, register_commands
from .panels import (
    DETAIL_CHOICES,
    DISPLAY_PRESETS,
    ChartSet,
    build_attribution,
    build_help_table,
    camera_buttons,
)
from .text import escape_markdown
from .widget_events import on_browser_change

__all__ = ["ClientSession"]

log = logging.getLogger(__name__)


class ClientSession:
    def __init__(self, client, *, presenter: bool, detail: str, follow: bool) -> None:
        self.client = client
        self.id: int = client.client_id
        self.presenter = presenter
        self.detail = detail
        self.preset = "standard"
        self.follow = follow
        self.tier = None
        self.stream_task = None
        self.labels = None
        self.controls: PresenterControls | None = None
        self.charts: ChartSet | None = None
        self.tween = None
        self.last_follow_pose = None
        self.css_handle = None
        self._texts: dict[str, str] = {}
        self.widgets: dict[str, object] = {}

    def notify(self, title: str, body: str) -> None:
        try:
            self.client.add_notification(title, body, auto_close_seconds=4.0)
        except Exception:  # the browser may have gone
            log.debug("notification to client %s failed", self.id, exc_info=True)

    def set_text(self, key: str, content: str) -> None:
        """Set a markdown widget's content only when it changed (each send costs bandwidth)."""
        handle = self.widgets.get(key)
        if handle is None or self._texts.get(key) == content:
            return
        handle.content = content
        self._texts[key] = content
        visible = bool(content)
        if key == "banner" and handle.visible != visible:
            handle.visible = visible

    # --- the panel ---------------------------------------------------------------------------

    def build_gui(self, app, run: Callable[[str, tuple], None]) -> None:
        """(Re)build this browser's whole panel for its current role."""
        gui = self.client.gui
        gui.reset()
        self._texts.clear()
        self.widgets.clear()
        self.controls = None
        self.css_handle = None
        # Our own stylesheet (focus rings for keyboard users); trusted text, never user data.
        gui.add_html(app.assets.style("base"))
        if self.preset == "projector":
            self.css_handle = gui.add_html(app.assets.style("projector"))
        self.widgets["banner"] = gui.add_markdown("", visible=False)
        role = (
            "**You are presenting.** Every connected browser sees what you show."
            if self.presenter
            else "**You are following the lecture.** The presenter controls the simulation; "
            "you can detach the camera to explore."
        )
        self.widgets["role"] = gui.add_markdown(role)
        snapshot = app.actions.snapshot()
        tabs = gui.add_tab_group()
        if self.presenter:
            self.controls = PresenterControls(gui, run, app.model)
            with tabs.add_tab("Breathing"):
                self.controls.build_breathing(snapshot)
            with tabs.add_tab("View"):
                self.controls.build_view(snapshot)
                self._display_settings(gui, run)
            with tabs.add_tab("Camera"):
                self.controls.build_camera()
            with tabs.add_tab("Readouts"):
                self._readouts(gui, app, run, selectable=False)
            with tabs.add_tab("Lecture"):
                self.widgets["lecture"] = gui.add_markdown("")
        else:
            with tabs.add_tab("Watch"):
                self._follow_widgets(gui, run)
                self._readouts(gui, app, run, selectable=True)
            with tabs.add_tab("Display"):
                self._display_settings(gui, run)
            if not app.policy.open:
                with tabs.add_tab("Present"):
                    self._key_form(gui, run)
        with tabs.add_tab("Help"):
            gui.add_markdown(build_help_table(HOTKEYS, self.presenter))
            gui.add_markdown("**Attribution**\n\n" + build_attribution(app.model.organs))
        with gui.add_folder("What you are seeing", expand_by_default=True):
            self.widgets["description"] = gui.add_markdown("")
        register_commands(gui, self, run)
        if self.controls is not None:
            self.controls.sync(snapshot)

    def _follow_widgets(self, gui, run) -> None:
        follow = gui.add_checkbox(
            "Follow the presenter's camera", self.follow, hint="Off to explore on your own (F)"
        )
        on_browser_change(follow, lambda value: run("set_follow", (value,)))
        resync = gui.add_button("Re-sync to the presenter", hint="Follow the presenter's camera again (F)")

        @resync.on_click
        def _(event) -> None:
            run("resync", ())

        self.widgets["follow"] = follow
        with gui.add_folder("My own view (detaches)", expand_by_default=False):
            camera_buttons(gui, lambda name: run("camera_preset", (name,)))

    def _readouts(self, gui, app, run, *, selectable: bool) -> None:
        self.widgets["numbers"] = gui.add_markdown("")
        self.widgets["volumes"] = gui.add_markdown("")
        self.charts = ChartSet(
            gui, app.scheduler.post, keys=None, selectable=selectable, series_for=app.chart_series
        )

    def _display_settings(self, gui, run) -> None:
        with gui.add_folder("This browser", expand_by_default=not self.presenter):
            preset = gui.add_dropdown(
                "Display preset",
                tuple(DISPLAY_PRESETS.values()),
                initial_value=DISPLAY_PRESETS[self.preset],
                hint="Affects only this browser (W)",
            )
            on_browser_change(
                preset, lambda value: run("set_display_preset", (_key_of(DISPLAY_PRESETS, value),))
            )

            detail = gui.add_dropdown(
                "Stream detail",
                tuple(DETAIL_CHOICES.values()),
                initial_value=DETAIL_CHOICES[self.detail],
                hint="Full detail needs more bandwidth (shift+W)",
            )
            on_browser_change(detail, lambda value: run("set_detail", (_key_of(DETAIL_CHOICES, value),)))
            self.widgets["preset"] = preset
            self.widgets["detail"] = detail

    def _key_form(self, gui, run) -> None:
        gui.add_markdown("Enter the presenter key printed by the server to take control of the lecture.")
        key = gui.add_text("Presenter key", "", hint="Shown in the terminal where the server was started")
        button = gui.add_button("Present")

        @button.on_click
        def _(event) -> None:
            run("try_key", (key.value,))

        self.widgets["key"] = key
        self.widgets["key_result"] = gui.add_markdown("")

    def show_key_result(self, message: str) -> None:
        self.set_text("key_result", escape_markdown(message))

    def sync_widgets(self) -> None:
        """Bring the follow checkbox and the per-browser dropdowns in line with the session."""
        if "follow" in self.widgets:
            self.widgets["follow"].value = self.follow
        if "preset" in self.widgets:
            self.widgets["preset"].value = DISPLAY_PRESETS[self.preset]
        if "detail" in self.widgets:
            self.widgets["detail"].value = DETAIL_CHOICES[self.detail]


def _key_of(titles: dict[str, str], title: str) -> str:
    return next(key for key, text in titles.items() if text == title)
