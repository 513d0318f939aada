"""``ribcage lesson check FILE...``: validate lessons without a browser, one problem per line."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from .budget import lesson_duration_s
from .catalogue import find_lessons, resolve_lesson
from .errors import LessonError
from .parse import load_lesson

__all__ = ["check_lessons"]


def check_lessons(names: Sequence[str], out: TextIO | None = None) -> int:
    """Check each lesson (a file, a folder of them, or a shipped lesson's name); 0 when all are
    valid, 1 otherwise.

    Each problem is one line, ``FILE: step N ("title"): key: message``; a valid lesson gets one
    ``FILE: ok`` line with its size, so a run over many files shows that each was read.
    """
    out = out or sys.stdout
    failed = False
    for name in _expand_folders(names):
        try:
            lesson = load_lesson(resolve_lesson(name))
        except LessonError as error:
            failed = True
            for problem in error.problems:
                print(problem, file=out)
            continue
        minutes = max(1, round(lesson_duration_s(lesson) / 60.0))
        steps, quizzes = _count(len(lesson.steps), "step"), _count(len(lesson.quizzes), "quiz")
        print(
            f"{lesson.source}: ok ({steps}, {quizzes}, about {minutes} min)",
            file=out,
        )
    return 1 if failed else 0


def _expand_folders(names: Sequence[str]) -> list[str]:
    """A folder stands for every lesson file in it."""
    expanded: list[str] = []
    for name in names:
        folder = Path(name)
        expanded += [str(path) for path in find_lessons(folder)] if folder.is_dir() else [name]
    return expanded


def _count(number: int, noun: str) -> str:
    plural = noun + ("zes" if noun.endswith("z") else "s")
    return f"{number} {noun if number == 1 else plural}"
