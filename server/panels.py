"""GUI pieces every browser gets, whatever its role: banner, description, numbers, charts, display
settings, camera following, help and attribution.

Everything is built in the browser's own ``client.gui``; nothing interactive goes into the shared
``server.gui`` (see ``server/lecture.py``). Callbacks only post work to the UI thread: the
``Actions`` object runs it there, after checking the caller's role.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .camera import PRESETS
from .readouts import CHARTS
from .text import escape_markdown
from .widget_events import on_browser_change

__all__ = ["DETAIL_CHOICES", "DISPLAY_PRESETS", "ChartSet", "build_attribution", "build_help_table"]

DISPLAY_PRESETS = {
    "standard": "Standard",
    "projector": "Projector (large text, high contrast, big labels, no shadows)",
    "low-end": "Low-end laptop (coarse meshes, no shadows)",
}
DETAIL_CHOICES = {
    "full": "Full detail (more bandwidth)",
    "shared": "Bandwidth-saving (the shared follower stream)",
}
_CHART_HEIGHT = 180


def _uplot_scales() -> dict:
    # uPlot treats x as a Unix time stamp unless told otherwise.
    return {"x": {"time": False}}


class ChartSet:
    """uPlot charts in one browser's GUI: all of them (presenter) or one chosen from a menu."""

    def __init__(
        self,
        gui,
        post: Callable[[Callable[[], None]], None],
        *,
        keys: tuple[str, ...] | None,
        selectable: bool,
        series_for: Callable[[str], tuple],
    ) -> None:
        self.gui = gui
        self.series_for = series_for
        self.handles: dict[str, object] = {}
        self.series: dict[str, tuple] = {}
        self.selector = None
        self._container = None
        if selectable:
            names = {spec.title: key for key, spec in CHARTS.items()}
            first = next(iter(CHARTS))
            self.selector = gui.add_dropdown(
                "Chart",
                tuple(names),
                initial_value=CHARTS[first].title,
                hint="Which live chart this browser shows",
            )
            self._names = names
            self._container = gui.add_folder("Live chart", expand_by_default=True)
            self._add(first)

            def chosen(title: str) -> None:
                key = self._names.get(title)
                if key is not None:
                    post(lambda: self.show_only(key))

            on_browser_change(self.selector, chosen)
        else:
            for key in keys or tuple(CHARTS):
                with gui.add_folder(CHARTS[key].title, expand_by_default=key in ("volume", "spirogram")):
                    self._add(key)

    def _add(self, key: str) -> None:
        series = self.series_for(key)
        empty = tuple(np.zeros(2) for _ in series)
        if self._container is not None:
            with self._container:
                self.handles[key] = self.gui.add_uplot(
                    empty, series, scales=_uplot_scales(), height=_CHART_HEIGHT
                )
        else:
            self.handles[key] = self.gui.add_uplot(
                empty, series, scales=_uplot_scales(), height=_CHART_HEIGHT
            )
        self.series[key] = series

    def show_only(self, key: str) -> None:
        for old in list(self.handles):
            if old != key:
                self.handles.pop(old).remove()
                self.series.pop(old, None)
        if key not in self.handles:
            self._add(key)

    def keys(self) -> tuple[str, ...]:
        return tuple(self.handles)

    def update(self, data_for: Callable[[str], tuple]) -> None:
        for key, handle in list(self.handles.items()):
            series = self.series_for(key)
            if len(series) != len(self.series[key]) or series != self.series[key]:
                # The spirogram's reference lines follow the subject; rebuild when they change.
                handle.series = series
                self.series[key] = series
            handle.data = data_for(key)


def build_help_table(hotkeys, presenter: bool) -> str:
    """Markdown table of the hotkeys this browser can use (from the same table as the commands)."""
    rows = []
    for hotkey in hotkeys:
        if hotkey.presenter and not presenter:
            continue
        key = hotkey.key if len(hotkey.key) == 1 else hotkey.key.replace("arrow", "arrow ").capitalize()
        combo = f"{hotkey.modifier.capitalize()}+{key}" if hotkey.modifier else key
        rows.append(f"| {escape_markdown(combo)} | {escape_markdown(hotkey.command)} |")
    head = (
        "Keys work when no text field has focus. **Ctrl+K** (Cmd+K) opens the command palette, "
        "which lists every command.\n\n| Key | Does |\n|---|---|\n"
    )
    return head + "\n".join(rows)


def build_attribution(organs) -> str:
    """Markdown listing the licence text of every external mesh (procedural ones need none)."""
    credits: dict[str, list[str]] = {}
    for organ in organs.values():
        text = (organ.attribution or "").strip()
        if text:
            credits.setdefault(text, []).append(organ.name)
    if not credits:
        return (
            "Every mesh is generated by Ribcage itself (procedural anatomy); no external model "
            "data is shown, so none needs attribution."
        )
    lines = ["Meshes from external sources:"]
    for text, names in credits.items():
        shown = ", ".join(sorted(names)[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")
        lines.append(f"- {escape_markdown(shown)}: {escape_markdown(text)}")
    return "\n".join(lines)


def camera_buttons(gui, on_preset: Callable[[str], None]) -> dict[str, object]:
    """One button per camera preset, with its hotkey (1-6) in the hint."""
    buttons = {}
    for index, name in enumerate(PRESETS, start=1):
        button = gui.add_button(name.capitalize(), hint=f"Move the camera to the {name} view (key {index})")

        def clicked(event, preset=name) -> None:
            if event.client is not None:
                on_preset(preset)

        button.on_click(clicked)
        buttons[name] = button
    return buttons
