"""Readers for the tables a step may hold: camera, view, annotations, breathing, readouts, stylus,
quiz and advance. Each checks what can be checked from the table alone; checks that depend on
earlier steps are in state.py."""

from __future__ import annotations

import math
from types import MappingProxyType

from . import vocabulary
from .easing import EASINGS
from .fields import POINT_LIMIT_M, Reporter, Table, check_name, describe, is_number, join_key
from .markdown import markdown_problems
from .model import (
    QUIZ_KINDS,
    Advance,
    Annotation,
    Breathing,
    CameraMove,
    Point,
    Quiz,
    Readouts,
    StylusTouch,
    ViewChange,
)

__all__ = [
    "ANNOTATION_KEYS",
    "BREATHING_KEYS",
    "CAMERA_KEYS",
    "QUIZ_KEYS",
    "READOUTS_KEYS",
    "STYLUS_KEYS",
    "VIEW_KEYS",
    "check_markdown",
    "parse_advance",
    "parse_annotations",
    "parse_breathing",
    "parse_camera",
    "parse_quiz",
    "parse_readouts",
    "parse_stylus",
    "parse_view",
]

CAMERA_KEYS = ("preset", "position", "look_at", "distance_m", "up", "fov_deg", "duration_s", "easing")
VIEW_KEYS = (
    "show",
    "hide",
    "only",
    "highlight",
    "chest_wall_opacity",
    "lung_opacity",
    "xray",
    "labels",
    "label_set",
    "reset",
)
ANNOTATION_KEYS = ("text", "at", "arrow_to")
BREATHING_KEYS = ("pattern", "params", "paused", "inspiration", "exaggeration", "speed")
READOUTS_KEYS = ("charts", "numbers")
STYLUS_KEYS = ("organ", "at", "depth_mm", "duration_s")
QUIZ_KEYS = ("kind", "question", "choices", "answers", "explanation")
ADVANCE_KEYS = ("after_s",)

DEFAULT_UP: Point = (0.0, 0.0, 1.0)
# Longer than any sensible swing of the camera; a typo such as 150 for 1.5 should not pass.
MAX_CAMERA_DURATION_S = 30.0
# A camera this close to its target is inside the thorax; this far, the thorax is a dot.
CAMERA_DISTANCE_M = (0.05, 2 * POINT_LIMIT_M)
# A sanity bound, not anatomy: 5 cm would press through a rib's whole width and the lung behind it,
# almost surely centimetres typed as millimetres.
MAX_STYLUS_DEPTH_MM = 50.0
MAX_STYLUS_DURATION_S = 30.0
MAX_AFTER_S = 3600.0
# Labels in the 3-D view and quiz buttons are one line of plain text.
MAX_LABEL_CHARS = 80
MAX_CHOICE_CHARS = 120
QUIZ_CHOICES = (2, 8)
ALL_KINDS = ("organ", "group", "region")


def check_markdown(text: str | None, key: str, report: Reporter) -> None:
    if text is not None:
        for problem in markdown_problems(text):
            report(key, problem)


def _parallel(a: Point, b: Point) -> bool:
    cross = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    return math.hypot(*cross) <= 1e-9 * math.hypot(*a) * math.hypot(*b)


def parse_camera(data: dict, report: Reporter) -> CameraMove:
    t = Table(data, "camera", report, CAMERA_KEYS)
    presets = vocabulary.camera_presets()
    preset = t.choice("preset", presets, "preset")
    position = t.point("position")
    look_at = t.target("look_at")
    distance = t.number("distance_m", low=CAMERA_DISTANCE_M[0], high=CAMERA_DISTANCE_M[1], unit="m")
    up = t.point("up")
    fov = t.number("fov_deg", low=1.0, high=179.0, low_open=True, high_open=True, unit="degrees")
    duration = t.number("duration_s", low=0.0, high=MAX_CAMERA_DURATION_S, unit="s")
    easing = t.choice("easing", EASINGS, "easing")

    if not t.has("preset") and not t.has("position"):
        report("camera", "needs a preset or a position")
    if t.has("preset") and t.has("position"):
        report("camera.position", "cannot be combined with camera.preset; use one of them")
    if t.has("position") and not t.has("look_at"):
        report("camera.look_at", "required key is missing (a camera at a position needs a point to look at)")
    if t.has("distance_m") and not t.has("preset"):
        report("camera.distance_m", "only allowed with camera.preset (a position fixes the distance itself)")
    if up is not None and up == (0.0, 0.0, 0.0):
        report("camera.up", "must not be [0, 0, 0]")
        up = None
    direction = None
    if position is not None and isinstance(look_at, tuple):
        direction = tuple(p - q for p, q in zip(position, look_at, strict=True))
        if direction == (0.0, 0.0, 0.0):
            report("camera.look_at", "is the camera's own position")
            direction = None
    elif preset is not None:
        direction = presets[preset]
    if up is not None and direction is not None and _parallel(up, direction):
        report("camera.up", "is parallel to the viewing direction, so the camera's roll is undefined")
    return CameraMove(
        preset=preset,
        position=position,
        look_at=look_at,
        distance_m=distance,
        up=up or DEFAULT_UP,
        fov_deg=fov,
        duration_s=vocabulary.default_transition_s() if duration is None else duration,
        easing=easing or vocabulary.DEFAULT_EASING,
    )


def _highlightable(name: str) -> str | None:
    problem = check_name(name, ("organ", "group"))
    if problem and name in vocabulary.regions():
        owner = vocabulary.region_owner(name)
        return f"{name!r} is a face region; the viewer highlights whole organs (use {owner!r})"
    return problem


def parse_view(data: dict, report: Reporter) -> ViewChange:
    t = Table(data, "view", report, VIEW_KEYS)

    def anatomy_name(name: str) -> str | None:
        return check_name(name, ALL_KINDS)

    show = t.strings("show", check=anatomy_name) or ()
    hide = t.strings("hide", check=anatomy_name) or ()
    only = t.strings("only", check=anatomy_name, allow_empty=False)
    highlight = t.strings("highlight", check=_highlightable) or ()
    if t.has("only") and (t.has("show") or t.has("hide")):
        report(
            "view.only",
            "cannot be combined with view.show or view.hide (only shows what it lists and hides the rest)",
        )
    for index, name in enumerate(hide, start=1):
        if name in show:
            report(f"view.hide[{index}]", f"{name!r} is also in view.show")
    return ViewChange(
        show=show,
        hide=hide,
        only=only,
        highlight=highlight,
        chest_wall_opacity=t.number("chest_wall_opacity", low=0.0, high=1.0),
        lung_opacity=t.number("lung_opacity", low=0.0, high=1.0),
        xray=t.boolean("xray"),
        labels=t.boolean("labels"),
        label_set=t.choice("label_set", vocabulary.LABEL_SETS, "label set"),
        reset=bool(t.boolean("reset")),
    )


def parse_annotations(value: object, report: Reporter) -> tuple[Annotation, ...]:
    if not (isinstance(value, list) and all(isinstance(item, dict) for item in value)):
        report("annotation", f"expected an array of tables ([[step.annotation]]), got {describe(value)}")
        return ()
    annotations = []
    for index, data in enumerate(value, start=1):
        t = Table(data, f"annotation[{index}]", report, ANNOTATION_KEYS)
        text = t.text("text", required=True, one_line=True, max_length=MAX_LABEL_CHARS)
        check_markdown(text, t.key("text"), report)
        at = t.target("at", required=True)
        arrow_to = t.target("arrow_to")
        if at is not None and at == arrow_to:
            report(t.key("arrow_to"), "is where the annotation already is")
        if text is not None and at is not None:
            annotations.append(Annotation(text.strip(), at, arrow_to))
    return tuple(annotations)


def parse_breathing(data: dict, report: Reporter) -> Breathing:
    t = Table(data, "breathing", report, BREATHING_KEYS)
    pattern = None
    name = t.text("pattern")
    if name is not None:
        pattern = vocabulary.canonical_pattern(name)
        if pattern is None:
            known = vocabulary.pattern_names()
            report(
                "breathing.pattern", f"unknown breathing pattern {name!r}{vocabulary.suggestion(name, known)}"
            )
    params: dict[str, object] = {}
    table = t.table("params")
    for key, value in (table or {}).items():
        if isinstance(value, (list, dict)) or not (isinstance(value, str) or is_number(value)):
            report(join_key("breathing.params", key), f"expected a number or a string, got {describe(value)}")
        else:
            params[key] = value
    if t.has("pattern") and pattern is None:
        params = {}  # their names cannot be checked against an unknown pattern
    inspiration = t.number("inspiration")
    low, high = vocabulary.exaggeration_range() if t.has("exaggeration") else (None, None)
    exaggeration = t.number("exaggeration", low=low, high=high)
    low, high = vocabulary.speed_range() if t.has("speed") else (None, None)
    speed = t.number("speed", low=low, high=high, unit="× real time")
    if not data:
        report(
            "breathing",
            "sets nothing; remove it or set a pattern, params, paused, inspiration, exaggeration or speed",
        )
    return Breathing(pattern, MappingProxyType(params), t.boolean("paused"), inspiration, exaggeration, speed)


def parse_readouts(data: dict, report: Reporter) -> Readouts:
    t = Table(data, "readouts", report, READOUTS_KEYS)

    def chart(name: str) -> str | None:
        known = vocabulary.charts()
        return None if name in known else f"unknown chart {name!r}{vocabulary.suggestion(name, known)}"

    def number(name: str) -> str | None:
        known = vocabulary.readout_names()
        return (
            None
            if name in known
            else f"unknown readout {name!r}{vocabulary.suggestion(name, known, list_up_to=0)}"
        )

    return Readouts(t.strings("charts", check=chart), t.strings("numbers", check=number))


def parse_stylus(data: dict, report: Reporter) -> StylusTouch:
    t = Table(data, "stylus", report, STYLUS_KEYS)
    organ = t.text("organ", required=True)
    if organ is not None:
        problem = check_name(organ, ("organ",))
        if problem:
            report("stylus.organ", problem)
            organ = None
    at: str | Point | None = "centre"
    if t.has("at"):
        raw = data["at"]
        if raw == "centre":
            at = "centre"
        elif isinstance(raw, list):
            at = t.point("at")
        else:
            report("stylus.at", f"expected 'centre' or a point [x, y, z], got {describe(raw)}")
            at = None
    depth = t.number("depth_mm", required=True, low=0.0, high=MAX_STYLUS_DEPTH_MM, low_open=True, unit="mm")
    duration = t.number(
        "duration_s", required=True, low=0.0, high=MAX_STYLUS_DURATION_S, low_open=True, unit="s"
    )
    return StylusTouch(organ or "", at or "centre", depth or 0.0, duration or 0.0)


def parse_quiz(data: dict, report: Reporter) -> Quiz:
    t = Table(data, "quiz", report, QUIZ_KEYS)
    kind = t.choice("kind", QUIZ_KINDS, "quiz kind", required=True)
    question = t.text("question", required=True)
    check_markdown(question, "quiz.question", report)
    explanation = t.text("explanation", required=True, why=" (what the student reads after answering)")
    check_markdown(explanation, "quiz.explanation", report)
    choices: tuple[str, ...] = ()
    answers: tuple[str, ...] = ()
    if kind == "choice":

        def plain(choice: str) -> str | None:
            if "\n" in choice.strip():
                return "must be one line"
            if len(choice) > MAX_CHOICE_CHARS:
                return f"is {len(choice)} characters long; allowed at most {MAX_CHOICE_CHARS}"
            problems = markdown_problems(choice)
            return problems[0] if problems else None

        choices = t.strings("choices", required=True, check=plain) or ()
        low, high = QUIZ_CHOICES
        if t.has("choices") and isinstance(data["choices"], list) and not low <= len(data["choices"]) <= high:
            count = len(data["choices"])
            report("quiz.choices", f"has {count} choice{'s' if count != 1 else ''}; allowed {low} to {high}")

        def among_choices(answer: str) -> str | None:
            if answer in choices or not choices:
                return None
            hint = vocabulary.suggestion(answer, choices, list_up_to=0)
            return f"{answer!r} is not one of the choices" + (hint or f" ({', '.join(map(repr, choices))})")

        answers = t.strings("answers", required=True, check=among_choices) or ()
    elif kind == "click":
        if t.has("choices"):
            report(
                "quiz.choices", "a click quiz has no choices: the student clicks a structure in the 3-D view"
            )
        answers = t.strings("answers", required=True, check=lambda name: check_name(name, ALL_KINDS)) or ()
    if isinstance(data.get("answers"), list) and not data["answers"]:
        report("quiz.answers", "a quiz needs at least one correct answer")
    return Quiz(kind or "choice", question or "", answers, explanation or "", choices)


def parse_advance(value: object, has_quiz: bool, report: Reporter) -> Advance:
    if value is None:
        return Advance("quiz" if has_quiz else "click")
    if isinstance(value, str):
        if value == "after":
            report("advance", "'after' needs a time: advance = { after_s = 20 }")
        elif value not in ("click", "quiz"):
            report(
                "advance",
                f"unknown way to advance {value!r}{vocabulary.suggestion(value, ('click', 'quiz'))}"
                " (or a table { after_s = N })",
            )
        elif value == "quiz" and not has_quiz:
            report("advance", "'quiz' needs a [step.quiz] in this step")
        return Advance(value if value in ("click", "quiz") else "click")
    if isinstance(value, dict):
        t = Table(value, "advance", report, ADVANCE_KEYS)
        after = t.number("after_s", required=True, low=0.0, high=MAX_AFTER_S, low_open=True, unit="s")
        return Advance("after", after)
    report("advance", f"expected 'click', 'quiz' or a table {{ after_s = N }}, got {describe(value)}")
    return Advance("click")
