"""Lessons: TOML scripts that move the camera, change the view, drive the breathing, touch with the
stylus and ask questions, step by step. This package reads and checks them and works out the state
at every step; it knows nothing of viser (the runtime that shows them lives elsewhere), and importing
it loads no numeric library: the names a lesson may use are loaded on first use.

The format is documented in docs/lessons.md.
"""

from __future__ import annotations

from .budget import (
    QUIZ_ANSWER_S,
    READING_WORDS_PER_MINUTE,
    StepBudget,
    lesson_budget,
    lesson_duration_s,
    step_budget,
)
from .catalogue import LESSONS_DIR, find_lessons, lesson_names, resolve_lesson
from .check import check_lessons
from .easing import EASINGS, ease
from .errors import LessonError, Problem
from .markdown import markdown_problems, markdown_safe
from .model import (
    Advance,
    Annotation,
    Breathing,
    CameraMove,
    Lesson,
    Point,
    Quiz,
    Readouts,
    Step,
    StylusTouch,
    Target,
    ViewChange,
)
from .parse import load_lesson, parse_lesson
from .state import BreathingState, StepState

__all__ = [
    "EASINGS",
    "LESSONS_DIR",
    "QUIZ_ANSWER_S",
    "READING_WORDS_PER_MINUTE",
    "Advance",
    "Annotation",
    "Breathing",
    "BreathingState",
    "CameraMove",
    "Lesson",
    "LessonError",
    "Point",
    "Problem",
    "Quiz",
    "Readouts",
    "Step",
    "StepBudget",
    "StepState",
    "StylusTouch",
    "Target",
    "ViewChange",
    "check_lessons",
    "ease",
    "find_lessons",
    "lesson_budget",
    "lesson_duration_s",
    "lesson_names",
    "load_lesson",
    "markdown_problems",
    "markdown_safe",
    "parse_lesson",
    "resolve_lesson",
    "step_budget",
]
