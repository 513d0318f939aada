"""Where lessons live, and turning what a user typed (a lesson's name or a file) into a file."""

from __future__ import annotations

from pathlib import Path

from . import vocabulary
from .errors import LessonError, Problem

__all__ = ["LESSONS_DIR", "find_lessons", "lesson_names", "resolve_lesson"]

LESSONS_DIR = Path(__file__).resolve().parents[2] / "lessons"
"""The shipped lessons: ``lessons/`` at the top of the repository."""


def find_lessons(folder: str | Path = LESSONS_DIR) -> tuple[Path, ...]:
    """Every lesson file (``*.toml``) directly in ``folder``, sorted by name."""
    return tuple(sorted(Path(folder).glob("*.toml")))


def lesson_names(folder: str | Path = LESSONS_DIR) -> tuple[str, ...]:
    return tuple(path.stem for path in find_lessons(folder))


def resolve_lesson(name_or_path: str | Path, folder: str | Path = LESSONS_DIR) -> Path:
    """The lesson file for a shipped lesson's name ("tour") or for a path ("my/lesson.toml").

    Anything with a directory part or a ``.toml`` suffix is a path; anything else a name looked up
    in ``folder``. Raises :class:`LessonError` naming the available lessons when there is none.
    """
    text = str(name_or_path)
    candidate = Path(text)
    if isinstance(name_or_path, Path) or candidate.suffix == ".toml" or len(candidate.parts) > 1:
        if candidate.is_file():
            return candidate
        raise LessonError([Problem(text, "no such lesson file")])
    folder = Path(folder)
    names = lesson_names(folder)
    if text in names:
        return folder / f"{text}.toml"
    hint = vocabulary.suggestion(text, names, list_up_to=0) or "."
    available = ", ".join(names) if names else "none"
    raise LessonError([Problem(text, f"no lesson by that name{hint} Lessons in {folder}: {available}")])
