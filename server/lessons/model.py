"""A lesson as immutable data: what each step shows, says, asks and does to the simulation.

Coordinates are the model's frame: RAS metres (+X the subject's right, +Y anterior, +Z superior),
origin at the centre of T1's upper endplate, at rest (FRC). A ``Target`` is an organ id (meaning
the point that organ's label sits on, which moves with the organ) or a fixed point.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from . import vocabulary

__all__ = [
    "ADVANCE_KINDS",
    "QUIZ_KINDS",
    "Advance",
    "Annotation",
    "Breathing",
    "CameraMove",
    "Lesson",
    "Point",
    "Quiz",
    "Readouts",
    "Step",
    "StylusTouch",
    "Target",
    "ViewChange",
]

Point = tuple[float, float, float]
Target = str | Point

QUIZ_KINDS: tuple[str, ...] = ("choice", "click")
ADVANCE_KINDS: tuple[str, ...] = ("click", "after", "quiz")


@dataclass(frozen=True)
class CameraMove:
    """Where the camera goes at the start of a step, and how it gets there.

    Either ``preset`` (a direction from ``server.camera.PRESETS``, looking at ``look_at`` or, when
    that is None, the thorax's centre, from ``distance_m`` or the preset's own distance when None)
    or ``position`` (a point, looking at ``look_at``, which is then always set).
    """

    preset: str | None
    position: Point | None
    look_at: Target | None
    distance_m: float | None
    up: Point
    fov_deg: float | None
    """Vertical field of view; None leaves each browser's as it is."""
    duration_s: float
    easing: str
    """A key of ``server.lessons.easing.EASINGS``."""


@dataclass(frozen=True)
class ViewChange:
    """Changes to what is visible; everything not named carries over from the previous step.

    ``show``/``hide``/``only`` hold organ ids, groups (``anatomy.ids.GROUPS``) and face regions
    (``lung_R_middle``, ``central_tendon``). ``highlight`` (organ ids and groups) is this step's
    alone: a step that names none shows none. None means "not set by this step".
    """

    show: tuple[str, ...] = ()
    hide: tuple[str, ...] = ()
    only: tuple[str, ...] | None = None
    highlight: tuple[str, ...] = ()
    chest_wall_opacity: float | None = None
    lung_opacity: float | None = None
    xray: bool | None = None
    labels: bool | None = None
    label_set: str | None = None
    reset: bool = False
    """Return to the viewer's default view before applying this step's changes."""


@dataclass(frozen=True)
class Annotation:
    """A one-line label in the 3-D view at ``at``, with an arrow from there to ``arrow_to``."""

    text: str
    at: Target
    arrow_to: Target | None = None


@dataclass(frozen=True)
class Breathing:
    """Changes to the simulation; what is not set carries over.

    ``params`` go to ``anatomy.patterns.make_pattern``: with ``pattern`` they replace the previous
    parameters, without it they change the pattern in effect. ``inspiration`` holds the breath at
    that fraction of the inspiratory capacity (``Thorax.set_inspiration``); ``paused`` False
    resumes breathing (and releases a hold).
    """

    pattern: str | None = None
    params: Mapping[str, object] = field(default_factory=lambda: MappingProxyType({}), hash=False)
    paused: bool | None = None
    inspiration: float | None = None
    exaggeration: float | None = None
    speed: float | None = None


@dataclass(frozen=True)
class Readouts:
    """Which charts (``server.readouts.CHARTS`` keys) and numbers (``Thorax.readouts()`` keys) the
    step shows; None carries the previous step's choice over."""

    charts: tuple[str, ...] | None = None
    numbers: tuple[str, ...] | None = None


@dataclass(frozen=True)
class StylusTouch:
    """A scripted press of the haptic stylus on ``organ``: at ``at`` ("centre": the organ's label
    point, or a point on it), ``depth_mm`` deep, held for ``duration_s``."""

    organ: str
    at: str | Point
    depth_mm: float
    duration_s: float


@dataclass(frozen=True)
class Quiz:
    """A question. ``kind`` "choice": pick among ``choices``, correct when the picks are exactly
    ``answers`` (more than one answer means "select all that apply"). ``kind`` "click": click a
    structure; ``answers`` are organ ids, groups or face regions, and ``choices`` is empty."""

    kind: str
    question: str
    answers: tuple[str, ...]
    explanation: str
    choices: tuple[str, ...] = ()

    @property
    def select_all_that_apply(self) -> bool:
        return self.kind == "choice" and len(self.answers) > 1

    def is_correct(self, picked: str | Collection[str]) -> bool:
        """For a choice quiz: the choice (or choices) the student picked."""
        if self.kind != "choice":
            raise ValueError("is_correct is for choice quizzes; use is_correct_click for a click quiz")
        chosen = {picked} if isinstance(picked, str) else set(picked)
        return chosen == set(self.answers)

    def is_correct_click(self, organ_id: str, region: str | None = None) -> bool:
        """For a click quiz: the organ (and, for an organ drawn in parts, the face region) clicked."""
        if self.kind != "click":
            raise ValueError("is_correct_click is for click quizzes; use is_correct for a choice quiz")
        accepted = set(self.answers)
        if organ_id in accepted or (region is not None and region in accepted):
            return True
        return organ_id in vocabulary.organ_ids() and vocabulary.group_of(organ_id) in accepted


@dataclass(frozen=True)
class Advance:
    """How the step ends: a click on Next ("click"), ``after_s`` seconds after it starts ("after"),
    or once the quiz is answered ("quiz")."""

    kind: str
    after_s: float | None = None


@dataclass(frozen=True)
class Step:
    number: int
    """1 for the first step."""
    title: str | None
    text: str | None
    """Markdown, kept as written: pass it through ``markdown_safe`` before showing it."""
    camera: CameraMove | None = None
    view: ViewChange | None = None
    annotations: tuple[Annotation, ...] = ()
    breathing: Breathing | None = None
    readouts: Readouts | None = None
    stylus: StylusTouch | None = None
    quiz: Quiz | None = None
    advance: Advance = Advance("click")

    @property
    def label(self) -> str:
        """'step 3 ("The sternum")', as error messages and menus name it."""
        return f'step {self.number} ("{self.title}")' if self.title else f"step {self.number}"


@dataclass(frozen=True)
class Lesson:
    name: str
    """The file's stem: what ``ribcage serve --lesson NAME`` takes."""
    source: str
    """The file as it was named when loaded (used in messages)."""
    path: Path | None
    title: str
    audience: str
    language: str
    """A BCP 47 tag such as "en-GB"."""
    description: str | None
    sources: tuple[str, ...]
    steps: tuple[Step, ...]
    states: tuple = field(compare=False)
    """``states[i]`` is the resolved ``StepState`` in force during ``steps[i]`` (see state.py)."""

    @property
    def quizzes(self) -> tuple[Quiz, ...]:
        return tuple(step.quiz for step in self.steps if step.quiz is not None)
