"""How long a lesson takes: a per-step estimate for planning a class, erring on the long side."""

from __future__ import annotations

import re
from dataclasses import dataclass

from .model import Lesson, Step

__all__ = ["QUIZ_ANSWER_S", "READING_WORDS_PER_MINUTE", "StepBudget", "lesson_budget", "lesson_duration_s"]

# Brysbaert (2019, J Mem Lang 109:104047) puts silent reading of English non-fiction at about 238
# words a minute; study text with a 3-D view to look at is read more slowly, so we take 180.
READING_WORDS_PER_MINUTE = 180.0
# Time to think and click, on top of reading the question, choices and explanation [estimate].
QUIZ_ANSWER_S = 20.0
_WORD = re.compile(r"[^\W_]+(?:['’-][^\W_]+)*")


def _reading_s(*texts: str | None) -> float:
    words = sum(len(_WORD.findall(text)) for text in texts if text)
    return 60.0 * words / READING_WORDS_PER_MINUTE


@dataclass(frozen=True)
class StepBudget:
    """Seconds one step is expected to take, and what they are made of."""

    step: int
    camera_s: float
    reading_s: float
    stylus_s: float
    quiz_s: float
    total_s: float


def step_budget(step: Step) -> StepBudget:
    camera = step.camera.duration_s if step.camera else 0.0
    reading = _reading_s(step.title, step.text)
    stylus = step.stylus.duration_s if step.stylus else 0.0
    quiz = 0.0
    if step.quiz is not None:
        quiz = _reading_s(step.quiz.question, step.quiz.explanation, *step.quiz.choices) + QUIZ_ANSWER_S
    if step.advance.kind == "after":
        # A timed step moves on when its time is up, whatever is left to read.
        total = step.advance.after_s or 0.0
    else:
        # The camera settles, then the student reads, watches the touch and answers.
        total = camera + reading + stylus + quiz
    return StepBudget(step.number, camera, reading, stylus, quiz, total)


def lesson_budget(lesson: Lesson) -> tuple[StepBudget, ...]:
    return tuple(step_budget(step) for step in lesson.steps)


def lesson_duration_s(lesson: Lesson) -> float:
    """The whole lesson's estimated length in seconds."""
    return sum(budget.total_s for budget in lesson_budget(lesson))
