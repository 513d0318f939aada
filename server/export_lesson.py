"""What an offline export needs to know about a lesson: its steps, each resolved to a whole state.

A lesson step says only what changes (a new pattern, a group shown, a camera move); an export
records every step on its own, so each :class:`ExportStep` carries everything the step shows: the
breathing, the view, the camera, its annotations. :func:`from_lesson` folds a loaded
``server.lessons.Lesson`` into this form (its ``states`` already resolve view and breathing; the
camera carries over here, as it does in a browser that is not moved). Cameras and annotations keep
the lesson format's own types, so the live viewer's code (``server.lesson_scene``) draws them.
Tests build steps directly.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace

from .lessons import Annotation, CameraMove, StylusTouch
from .lessons.vocabulary import DEFAULT_EASING
from .view_state import ViewState

__all__ = [
    "Breathing",
    "ExportLesson",
    "ExportStep",
    "Quiz",
    "camera_move",
    "from_lesson",
    "slug",
]


def camera_move(
    preset: str | None = "anterior",
    *,
    position=None,
    look_at=None,
    distance_m: float | None = None,
    up=(0.0, 0.0, 1.0),
    fov_deg: float | None = None,
) -> CameraMove:
    """A lesson camera move (``server.lessons.CameraMove``) for a step built in code; the
    transition fields do not matter offline, where every step starts at its view."""
    if preset is None and (position is None or look_at is None):
        raise ValueError("camera: give a preset, or both position and look_at")
    return CameraMove(preset, position, look_at, distance_m, tuple(up), fov_deg, 0.0, DEFAULT_EASING)


@dataclass(frozen=True)
class Breathing:
    pattern: str = "quiet"
    params: tuple[tuple[str, object], ...] = ()
    """Pattern parameters as sorted (name, value) pairs (hashable; see :meth:`with_params`)."""
    inspiration: float | None = None
    """Held at this fraction of the inspiratory capacity (``Thorax.set_inspiration``)."""
    paused: bool = False
    """Frozen (at the start of a breath, in an export)."""
    exaggeration: float = 1.0
    speed: float = 1.0
    """Simulated seconds per second of playback."""

    @staticmethod
    def with_params(pattern: str, params: dict | None = None, **others) -> Breathing:
        return Breathing(pattern, tuple(sorted((params or {}).items())), **others)

    @property
    def still(self) -> bool:
        return self.paused or self.inspiration is not None


@dataclass(frozen=True)
class Quiz:
    """``kind`` "choice": ``answers`` are among ``choices``; "click": ``answers`` are organ ids,
    groups or face regions the student would click. Offline a quiz is a self-check (see the page)."""

    question: str
    choices: tuple[str, ...] = ()
    answers: tuple[str, ...] = ()
    explanation: str = ""
    kind: str = "choice"


@dataclass(frozen=True)
class ExportStep:
    title: str
    text: str = ""
    """Markdown, written by the lesson's author; rendered by ``server.export_markdown`` only."""
    camera: CameraMove = field(default_factory=camera_move)
    """The camera in force (``server.lesson_scene.camera_shot`` resolves it)."""
    breathing: Breathing = field(default_factory=Breathing)
    view: ViewState = field(default_factory=ViewState)
    annotations: tuple[Annotation, ...] = ()
    """``server.lessons.Annotation``: drawn by ``server.lesson_scene.AnnotationLayer``."""
    duration_s: float | None = None
    """How long the live step lasts when it advances by itself (noted in ``lesson.json``; offline
    the reader moves on, and the recording loops one breath meanwhile)."""
    quiz: Quiz | None = None
    stylus: StylusTouch | None = None
    """A scripted stylus touch: not in an offline copy, which says where it would be."""
    readouts: tuple[str, ...] = ()
    """Charts and numbers the live step shows (viser does not record GUI elements)."""


@dataclass(frozen=True)
class ExportLesson:
    name: str
    """Short identifier, used for file names."""
    title: str
    steps: tuple[ExportStep, ...]
    audience: str = ""
    language: str = "en"
    description: str = ""
    sources: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.steps:
            raise ValueError(f"lesson {self.name!r} has no steps; there is nothing to export")


def slug(text: str, fallback: str = "lesson") -> str:
    """A file-name-safe version of ``text`` (ASCII letters, digits and dashes)."""
    cleaned = re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower()
    return cleaned[:48].strip("-") or fallback


def _camera(move: CameraMove | None, previous: CameraMove) -> CameraMove:
    if move is None:
        return previous
    # No field of view in a step leaves the browser's as it was.
    return replace(move, fov_deg=move.fov_deg if move.fov_deg is not None else previous.fov_deg)


def from_lesson(lesson) -> ExportLesson:
    """The export form of a loaded ``server.lessons.Lesson``."""
    steps = []
    camera = camera_move()
    for step, state in zip(lesson.steps, lesson.states):
        camera = _camera(step.camera, camera)
        breathing = state.breathing
        quiz = None
        if step.quiz is not None:
            quiz = Quiz(
                question=step.quiz.question,
                choices=tuple(step.quiz.choices),
                answers=tuple(step.quiz.answers),
                explanation=step.quiz.explanation,
                kind=step.quiz.kind,
            )
        steps.append(
            ExportStep(
                title=step.title or f"Step {step.number}",
                text=step.text or "",
                camera=camera,
                breathing=Breathing.with_params(
                    breathing.pattern,
                    dict(breathing.params),
                    inspiration=breathing.held_inspiration,
                    paused=bool(breathing.paused),
                    exaggeration=float(breathing.exaggeration),
                    speed=float(breathing.speed),
                ),
                view=state.view,
                annotations=tuple(step.annotations),
                duration_s=step.advance.after_s if step.advance.kind == "after" else None,
                quiz=quiz,
                stylus=step.stylus,
                readouts=(*(step.readouts.charts or ()), *(step.readouts.numbers or ()))
                if step.readouts
                else (),
            )
        )
    return ExportLesson(
        name=lesson.name,
        title=lesson.title,
        steps=tuple(steps),
        audience=lesson.audience or "",
        language=lesson.language or "en",
        description=lesson.description or "",
        sources=tuple(lesson.sources),
    )
