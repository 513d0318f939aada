"""The presenter's controls: breathing, view and camera widgets, and the hotkeys for all of them.

Built in each presenter's own ``client.gui`` (never the shared ``server.gui``), so a follower has no
handle to reach them. A widget's callback does nothing itself: it posts the matching ``Actions``
method to the UI thread, which checks the role and changes the shared state; then every presenter's
widgets are synced to that state with server-side assignments, which the callbacks ignore. A
callback reads the value on viser's event loop, right after the browser's change set it
(``widget_events``).

Hotkeys are viser commands (``add_command(hotkey=...)``, listed in the command palette, Ctrl+K);
:data:`HOTKEYS` is the one table behind the commands, the help panel and the widget hints.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from anatomy.patterns import PATTERN_IDS, parameter_specs

from .panels import camera_buttons
from .text import escape_markdown
from .widget_events import on_browser_change

__all__ = [
    "HOTKEYS",
    "PATTERN_TITLES",
    "Hotkey",
    "PresenterControls",
    "param_widget_spec",
    "register_commands",
]

PATTERN_TITLES = {
    "quiet": "Quiet breathing (eupnoea)",
    "deep": "Deep breathing",
    "tachypnoea": "Tachypnoea",
    "bradypnoea": "Bradypnoea",
    "hyperpnoea": "Hyperpnoea",
    "apnoea": "Apnoea",
    "sigh": "Sighs",
    "cheyne_stokes": "Cheyne–Stokes",
    "kussmaul": "Kussmaul",
    "biot": "Biot (cluster)",
    "apneustic": "Apneustic",
    "forced_vital_capacity": "Forced vital capacity (FEV1/FVC)",
}
_PARAM_LABELS = {
    "rate_bpm": "Rate (breaths/min)",
    "tidal_volume_ml": "Tidal volume (mL)",
    "ie_ratio": "I:E ratio (E/I)",
    "expiratory_tau_s": "Expiratory τ (s)",
    "end_inspiratory_pause_s": "End-inspiratory pause (s)",
    "end_expiratory_pause_s": "End-expiratory pause (s)",
    "ribcage_share": "Rib-cage share",
    "posture": "Posture",
    "paralysis": "Hemidiaphragm paralysis",
}
# The subject's sex is fixed when the thorax is built; the panel does not offer it.
HIDDEN_PARAMS = frozenset({"sex"})
GROUP_TITLES = {
    "ribs": "Ribs",
    "cartilages": "Costal cartilages",
    "intercostals": "Intercostal muscles",
    "sternum": "Sternum",
    "spine": "Spine",
    "diaphragm": "Diaphragm",
    "lungs": "Lungs",
    "heart": "Heart",
    "airway": "Trachea and bronchi",
}
REGION_TITLES = {
    "lung_L_upper": "Left upper lobe",
    "lung_L_lower": "Left lower lobe",
    "lung_R_upper": "Right upper lobe",
    "lung_R_middle": "Right middle lobe",
    "lung_R_lower": "Right lower lobe",
}


@dataclass(frozen=True)
class Hotkey:
    command: str
    key: str
    modifier: str | None
    action: str
    """Name of the ``Actions`` method; it is called as ``method(session, *args)``."""
    args: tuple = ()
    presenter: bool = True
    """Presenter-only (changes shared state); the others affect only the pressing browser."""


_GROUP_KEYS = (
    ("ribs", "B"),
    ("cartilages", "C"),
    ("intercostals", "I"),
    ("sternum", "S"),
    ("spine", "K"),
    ("diaphragm", "D"),
    ("lungs", "G"),
    ("heart", "H"),
    ("airway", "T"),
)
_REGION_KEYS = (
    ("lung_L_upper", "1"),
    ("lung_L_lower", "2"),
    ("lung_R_upper", "3"),
    ("lung_R_middle", "4"),
    ("lung_R_lower", "5"),
)

HOTKEYS: tuple[Hotkey, ...] = (
    Hotkey("Pause / resume", "space", None, "toggle_pause"),
    Hotkey("Scrub forward through the breath", "arrowright", None, "nudge_scrub", (0.05,)),
    Hotkey("Scrub back through the breath", "arrowleft", None, "nudge_scrub", (-0.05,)),
    Hotkey("Faster", "arrowup", None, "nudge_speed", (1.25,)),
    Hotkey("Slower", "arrowdown", None, "nudge_speed", (0.8,)),
    Hotkey("Next breathing pattern", "P", None, "cycle_pattern", (1,)),
    Hotkey("Previous breathing pattern", "P", "shift", "cycle_pattern", (-1,)),
    Hotkey("Faster breathing rate", "R", None, "nudge_param", ("rate_bpm", 1.1)),
    Hotkey("Slower breathing rate", "R", "shift", "nudge_param", ("rate_bpm", 1 / 1.1)),
    Hotkey("Larger tidal volume", "V", None, "nudge_param", ("tidal_volume_ml", 1.15)),
    Hotkey("Smaller tidal volume", "V", "shift", "nudge_param", ("tidal_volume_ml", 1 / 1.15)),
    Hotkey("Longer expiration (I:E)", "A", None, "nudge_param", ("ie_ratio", 1.15)),
    Hotkey("Shorter expiration (I:E)", "A", "shift", "nudge_param", ("ie_ratio", 1 / 1.15)),
    Hotkey("Upright / supine", "U", None, "cycle_choice", ("posture",)),
    Hotkey("Paralysed hemidiaphragm: none / left / right", "Z", None, "cycle_choice", ("paralysis",)),
    *(
        Hotkey(f"Show / hide {GROUP_TITLES[g].lower()}", k, None, "toggle_group", (g,))
        for g, k in _GROUP_KEYS
    ),
    *(
        Hotkey(f"Show / hide {REGION_TITLES[r].lower()}", k, "shift", "toggle_region", (r,))
        for r, k in _REGION_KEYS
    ),
    Hotkey("Highlight / unhighlight the selected organ", "Q", None, "toggle_selected_highlight"),
    Hotkey("Clear highlights", "Q", "shift", "clear_highlights"),
    Hotkey("X-ray on / off", "X", None, "toggle_xray"),
    Hotkey("Chest wall more opaque", "O", None, "nudge_chest_wall_opacity", (0.1,)),
    Hotkey("Chest wall more transparent", "O", "shift", "nudge_chest_wall_opacity", (-0.1,)),
    Hotkey("Lungs more opaque", "N", None, "nudge_lung_opacity", (0.1,)),
    Hotkey("Lungs more transparent", "N", "shift", "nudge_lung_opacity", (-0.1,)),
    Hotkey("Labels on / off", "L", None, "toggle_labels"),
    Hotkey("Key structures / every organ labelled", "L", "shift", "cycle_label_set"),
    Hotkey("More motion exaggeration", "E", None, "nudge_exaggeration", (1.0,)),
    Hotkey("Less motion exaggeration", "E", "shift", "nudge_exaggeration", (-1.0,)),
    *(
        Hotkey(f"Camera: {name} view", str(i), None, "camera_preset", (name,), presenter=False)
        for i, name in enumerate(("anterior", "posterior", "left", "right", "superior", "oblique"), start=1)
    ),
    Hotkey("Follow the presenter's camera on / off", "F", None, "toggle_follow", presenter=False),
    Hotkey(
        "Next display preset (standard, projector, low-end)",
        "W",
        None,
        "cycle_display_preset",
        presenter=False,
    ),
    Hotkey("Full detail / bandwidth-saving stream", "W", "shift", "toggle_detail", presenter=False),
)


def register_commands(gui, session, run: Callable[[str, tuple], None]) -> list:
    """Add this browser's commands (with hotkeys) to its own GUI; returns the handles."""
    handles = []
    for hotkey in HOTKEYS:
        if hotkey.presenter and not session.presenter:
            continue
        if not hotkey.presenter and session.presenter and hotkey.action == "toggle_follow":
            continue
        handle = gui.add_command(hotkey.command, hotkey=hotkey.key, modifier=hotkey.modifier)

        def triggered(event, hotkey=hotkey) -> None:
            run(hotkey.action, hotkey.args)

        handle.on_trigger(triggered)
        handles.append(handle)
    return handles


def _hint(action: str, args: tuple = ()) -> str:
    for hotkey in HOTKEYS:
        if hotkey.action == action and hotkey.args[: len(args)] == args:
            return f"{hotkey.modifier + '+' if hotkey.modifier else ''}{hotkey.key}"
    return ""


@dataclass(frozen=True)
class ParamWidget:
    name: str
    label: str
    kind: str
    """"slider", "dropdown" or "share" (a slider with an "automatic" checkbox)."""
    low: float = 0.0
    high: float = 1.0
    step: float = 1.0
    options: tuple[str, ...] = ()


def _nice_step(span: float, integer: bool) -> float:
    if integer:
        return 1.0
    raw = span / 200.0
    magnitude = 10 ** math.floor(math.log10(raw))
    for factor in (1, 2, 5, 10):
        if factor * magnitude >= raw:
            return factor * magnitude
    return 10 * magnitude


def param_widget_spec(spec, ic_ml: float | None = None) -> ParamWidget:
    """How one ``anatomy.patterns.ParamSpec`` is shown (pure; tested without a browser)."""
    label = _PARAM_LABELS.get(
        spec.name,
        f"{spec.description[:1].upper()}{spec.description[1:]}" + (f" ({spec.unit})" if spec.unit else ""),
    )
    if spec.name == "ribcage_share":
        return ParamWidget(spec.name, label, "share", 0.0, 1.0, 0.01)
    if spec.choices is not None:
        return ParamWidget(
            spec.name, label, "dropdown", options=tuple("none" if c is None else str(c) for c in spec.choices)
        )
    low, high = float(spec.low), float(spec.high)
    if spec.name == "tidal_volume_ml" and ic_ml is not None:
        high = min(high, float(ic_ml))
    step = _nice_step(high - low, spec.integer)
    # Open bounds are excluded values: keep the slider one step inside them.
    if spec.low_open:
        low += step
    if spec.high_open:
        high -= step
    return ParamWidget(spec.name, label, "slider", low, high, step)


def choice_value(spec, text: str):
    """The parameter value behind a dropdown option ("none" -> None)."""
    for choice in spec.choices:
        if ("none" if choice is None else str(choice)) == text:
            return choice
    raise ValueError(f"{spec.name}: {text!r} is not an option")


class PresenterControls:
    """Widgets of one presenter. ``run(action, args)`` posts an ``Actions`` call for this browser."""

    def __init__(self, gui, run: Callable[[str, tuple], None], model) -> None:
        self.gui = gui
        self.run = run
        self.model = model
        self._param_handles: dict[str, object] = {}
        self._param_folder = None
        self._param_pattern: str | None = None
        self._share_auto = None
        self.selected_organ: str = next(iter(model.specs))

    def _on(self, handle, action: str, convert=lambda value: (value,)):
        on_browser_change(handle, lambda value: self.run(action, convert(value)))
        return handle

    def _on_click(self, handle, action: str, args: tuple = ()):
        def callback(event) -> None:
            if event.client is not None:
                self.run(action, args)

        handle.on_click(callback)
        return handle

    def build_breathing(self, shared) -> None:
        gui = self.gui
        self.pause = self._on_click(
            gui.add_button("Pause", hint="Pause or resume the simulation (space)"), "toggle_pause"
        )
        self.speed = self._on(
            gui.add_slider(
                "Speed (×)", 0.1, 4.0, 0.05, shared.speed, hint="Simulation speed (arrow up / down)"
            ),
            "set_speed",
        )
        self.pattern = self._on(
            gui.add_dropdown(
                "Pattern",
                tuple(PATTERN_TITLES.get(p, p) for p in PATTERN_IDS),
                initial_value=PATTERN_TITLES.get(shared.pattern_name, shared.pattern_name),
                hint="Breathing pattern (P / shift+P)",
            ),
            "choose_pattern",
            lambda value: (_pattern_id(value),),
        )
        self.description = gui.add_markdown(escape_markdown(shared.pattern_description))
        self.error = gui.add_markdown("", visible=False)
        self._param_folder = gui.add_folder("Pattern parameters", expand_by_default=True)
        self._build_params(shared)
        with gui.add_folder("Scrub one breath (pauses)", expand_by_default=True):
            self.scrub = self._on(
                gui.add_slider(
                    "Position in breath (%)",
                    0.0,
                    100.0,
                    1.0,
                    0.0,
                    hint="Step through one breath (arrow left / right)",
                ),
                "scrub",
                lambda value: (value / 100.0,),
            )
            volumes = shared.volumes
            self.hold = self._on(
                gui.add_slider(
                    "Hold at lung volume (L)",
                    round(volumes.rv_ml / 1000, 2),
                    round(volumes.tlc_ml / 1000, 2),
                    0.01,
                    round(volumes.frc_ml / 1000, 2),
                    hint="Hold the lungs at any volume from RV to TLC",
                ),
                "hold_volume",
            )
            self._on_click(
                gui.add_button("Resume breathing", hint="Back to the pattern (space)"), "resume_breathing"
            )

    def _build_params(self, shared) -> None:
        for handle in self._param_handles.values():
            handle.remove()
        self._param_handles.clear()
        if self._share_auto is not None:
            self._share_auto.remove()
            self._share_auto = None
        gui = self.gui
        with self._param_folder:
            for spec in parameter_specs(shared.pattern_name):
                if spec.name in HIDDEN_PARAMS:
                    continue
                widget = param_widget_spec(spec, shared.volumes.ic_ml)
                value = shared.params.get(spec.name)
                hint = spec.description
                key = _hint("nudge_param", (spec.name,)) or _hint("cycle_choice", (spec.name,))
                if key:
                    hint += f" ({key})"
                if widget.kind == "dropdown":
                    handle = gui.add_dropdown(
                        widget.label,
                        widget.options,
                        initial_value="none" if value is None else str(value),
                        hint=hint,
                    )
                    self._on(handle, "set_param", lambda value, s=spec: (s.name, choice_value(s, value)))
                elif widget.kind == "share":
                    self._share_auto = gui.add_checkbox(
                        "Rib-cage share from posture", "ribcage_share" not in shared.explicit, hint=hint
                    )
                    self._on(self._share_auto, "set_share_auto")
                    handle = gui.add_slider(
                        widget.label, widget.low, widget.high, widget.step, float(value), hint=hint
                    )
                    self._on(handle, "set_param", lambda value, s=spec: (s.name, float(value)))
                else:
                    initial = min(max(float(value), widget.low), widget.high)
                    handle = gui.add_slider(
                        widget.label, widget.low, widget.high, widget.step, initial, hint=hint
                    )
                    self._on(
                        handle,
                        "set_param",
                        lambda value, s=spec: (s.name, round(value) if s.integer else float(value)),
                    )
                self._param_handles[spec.name] = handle
        self._param_pattern = shared.pattern_name

    def build_view(self, shared) -> None:
        gui = self.gui
        view = shared.view
        self.groups = {}
        with gui.add_folder("Show", expand_by_default=True):
            for group in self.model.groups:
                title = GROUP_TITLES.get(group, group)
                key = _hint("toggle_group", (group,))
                self.groups[group] = self._on(
                    gui.add_checkbox(title, view.group_visible(group), hint=f"Show or hide: {title} ({key})"),
                    "set_group",
                    lambda value, g=group: (g, value),
                )
        self.regions = {}
        regions = [part.region for spec in self.model.specs.values() for part in spec.parts if part.region]
        if regions:
            with gui.add_folder("Lungs and lobes", expand_by_default=False):
                for region in regions:
                    title = REGION_TITLES.get(region, region)
                    key = _hint("toggle_region", (region,))
                    self.regions[region] = self._on(
                        gui.add_checkbox(title, view.region_visible(region), hint=f"{title} ({key})"),
                        "set_region",
                        lambda value, r=region: (r, value),
                    )
        with gui.add_folder("One organ", expand_by_default=False):
            names = {spec.organ.name: organ_id for organ_id, spec in self.model.specs.items()}
            self._organ_names = names
            self.organ = gui.add_dropdown(
                "Organ", tuple(names), hint="Choose an organ to show, hide or highlight"
            )
            on_browser_change(self.organ, self._organ_selected)
            self.organ_visible = self._on(
                gui.add_checkbox("Show this organ", True),
                "set_organ",
                lambda value: (self.selected_organ, value),
            )
            self._on_click(gui.add_button("Highlight / unhighlight (Q)"), "toggle_selected_highlight")
            self._on_click(gui.add_button("Clear highlights (shift+Q)"), "clear_highlights")
            self.highlights = gui.add_markdown("")
        with gui.add_folder("See-through", expand_by_default=True):
            self.xray = self._on(
                gui.add_checkbox("X-ray", view.xray, hint="Chest wall nearly transparent (X)"), "set_xray"
            )
            self.chest_wall = self._on(
                gui.add_slider(
                    "Chest wall opacity", 0.0, 1.0, 0.05, view.chest_wall_opacity, hint="O / shift+O"
                ),
                "set_chest_wall_opacity",
            )
            self.lung_opacity = self._on(
                gui.add_slider("Lung opacity", 0.0, 1.0, 0.05, view.lung_opacity, hint="N / shift+N"),
                "set_lung_opacity",
            )
        with gui.add_folder("Labels and motion", expand_by_default=True):
            self.labels = self._on(
                gui.add_checkbox("Labels", view.labels, hint="Labels at landmarks (L)"), "set_labels"
            )
            self.label_set = self._on(
                gui.add_dropdown(
                    "Label set",
                    ("Key structures", "Every organ"),
                    initial_value="Key structures",
                    hint="shift+L",
                ),
                "set_label_set",
                lambda value: ("all" if value == "Every organ" else "key",),
            )
            self.exaggeration = self._on(
                gui.add_slider(
                    "Motion exaggeration (×)",
                    1.0,
                    10.0,
                    0.5,
                    shared.exaggeration,
                    hint="Display only (E / shift+E)",
                ),
                "set_exaggeration",
            )

    def _organ_selected(self, name: str) -> None:
        organ_id = self._organ_names.get(name)
        if organ_id is not None:
            self.selected_organ = organ_id
            self.run("refresh_presenter", ())

    def build_camera(self) -> None:
        camera_buttons(self.gui, lambda name: self.run("camera_preset", (name,)))

    # --- sync from the shared state (UI thread) -----------------------------------------------

    def sync(self, shared) -> None:
        self.pause.label = "Resume" if shared.paused else "Pause"
        self.speed.value = shared.speed
        self.pattern.value = PATTERN_TITLES.get(shared.pattern_name, shared.pattern_name)
        self.description.content = escape_markdown(shared.pattern_description)
        self.error.content = f"**Not applied:** {escape_markdown(shared.error)}" if shared.error else ""
        self.error.visible = bool(shared.error)
        if shared.pattern_name != self._param_pattern:
            self._build_params(shared)
        else:
            for spec in parameter_specs(shared.pattern_name):
                handle = self._param_handles.get(spec.name)
                if handle is None:
                    continue
                value = shared.params.get(spec.name)
                if spec.choices is not None:
                    handle.value = "none" if value is None else str(value)
                else:
                    widget = param_widget_spec(spec, shared.volumes.ic_ml)
                    handle.value = min(max(float(value), widget.low), widget.high)
            if self._share_auto is not None:
                self._share_auto.value = "ribcage_share" not in shared.explicit
        self.scrub.value = round(100.0 * shared.scrub, 1)
        view = shared.view
        for group, handle in self.groups.items():
            handle.value = view.group_visible(group)
        for region, handle in self.regions.items():
            handle.value = view.region_visible(region)
        self.organ_visible.value = view.organ_visible(self.selected_organ)
        names = [self.model.specs[o].organ.name for o in view.highlights if o in self.model.specs]
        self.highlights.content = ("Highlighted: " + escape_markdown(", ".join(names))) if names else ""
        self.xray.value = view.xray
        self.chest_wall.value = view.chest_wall_opacity
        self.lung_opacity.value = view.lung_opacity
        self.labels.value = view.labels
        self.label_set.value = "Every organ" if view.label_set == "all" else "Key structures"
        self.exaggeration.value = shared.exaggeration


def _pattern_id(title: str) -> str:
    for pattern_id, text in PATTERN_TITLES.items():
        if text == title:
            return pattern_id
    return title
