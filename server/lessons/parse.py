"""TOML text -> :class:`Lesson`, collecting every problem in one pass and raising them together."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from .errors import LessonError, Problem
from .fields import Table, describe
from .model import Lesson, Step
from .sections import (
    check_markdown,
    parse_advance,
    parse_annotations,
    parse_breathing,
    parse_camera,
    parse_quiz,
    parse_readouts,
    parse_stylus,
    parse_view,
)
from .state import resolve_states

__all__ = ["LESSON_KEYS", "STEP_KEYS", "load_lesson", "parse_lesson"]

LESSON_KEYS = ("title", "audience", "language", "description", "sources", "step")
STEP_KEYS = (
    "title",
    "text",
    "camera",
    "view",
    "annotation",
    "breathing",
    "readouts",
    "stylus",
    "quiz",
    "advance",
)
MAX_TITLE_CHARS = 120
# BCP 47 in the shape lessons need: a language and optional subtags ("en", "en-GB", "pt-BR").
_LANGUAGE_TAG = re.compile(r"[A-Za-z]{2,3}(-[A-Za-z0-9]{2,8})*")
_TOML_POSITION = re.compile(r"\s*\(at line (\d+), column (\d+)\)$")


def load_lesson(path: str | Path) -> Lesson:
    """Read and check the lesson at ``path``; raises :class:`LessonError` listing every problem."""
    path = Path(path)
    try:
        # utf-8-sig: Windows editors (Notepad) start UTF-8 files with a byte-order mark TOML does not allow.
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise LessonError([Problem(str(path), "no such lesson file")]) from None
    except (OSError, UnicodeDecodeError) as error:
        raise LessonError([Problem(str(path), f"cannot be read: {error}")]) from None
    return parse_lesson(text, str(path), path=path)


def parse_lesson(text: str, source_name: str, *, path: Path | None = None) -> Lesson:
    """Check the lesson in ``text``; ``source_name`` names it in messages, its stem is the lesson's name."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise LessonError([_syntax_problem(source_name, str(error), text)]) from None
    problems: list[Problem] = []

    def report(key: str, message: str) -> None:
        problems.append(Problem(source_name, message, key))

    top = Table(data, "", report, LESSON_KEYS)
    title = top.text("title", required=True, one_line=True, max_length=MAX_TITLE_CHARS)
    check_markdown(title, "title", report)
    audience = top.text("audience", required=True, one_line=True, why=" (who the lesson is for)")
    check_markdown(audience, "audience", report)
    language = top.text("language", required=True, why=' (a language tag such as "en" or "en-GB")')
    if language is not None and not _LANGUAGE_TAG.fullmatch(language):
        report("language", f"{language!r} is not a language tag such as 'en' or 'en-GB'")
    description = top.text("description")
    check_markdown(description, "description", report)
    sources = top.strings("sources") or ()

    steps = _parse_steps(data.get("step"), source_name, report, problems)
    raw_steps = data["step"] if steps else []

    def report_for(number: int):
        def report_step(key: str, message: str) -> None:
            title = _title_for_messages(raw_steps[number - 1])
            problems.append(Problem(source_name, message, key, number, title))

        return report_step

    states = resolve_states(steps, report_for)
    if problems:
        # Lesson-level problems first, then each step's in order (the state checks run after parsing).
        raise LessonError(sorted(problems, key=lambda problem: problem.step or 0))
    return Lesson(
        name=Path(source_name).stem,
        source=source_name,
        path=path,
        title=title.strip(),
        audience=audience.strip(),
        language=language,
        description=description,
        sources=sources,
        steps=steps,
        states=states,
    )


def _parse_steps(value: object, source: str, report, problems: list[Problem]) -> tuple[Step, ...]:
    if value is None:
        report("step", "required key is missing (a lesson needs at least one [[step]])")
        return ()
    if not (isinstance(value, list) and all(isinstance(item, dict) for item in value)):
        report("step", f"expected an array of tables ([[step]]), got {describe(value)}")
        return ()
    if not value:
        report("step", "a lesson needs at least one [[step]]")
    return tuple(_parse_step(number, data, source, problems) for number, data in enumerate(value, start=1))


def _title_for_messages(data: dict) -> str | None:
    """The step's title as written, even one too long or malformed to keep, so messages can name it (on one
    line: a title spanning lines is itself a problem, and its message must not span them too)."""
    title = data.get("title")
    return " ".join(title.split()) if isinstance(title, str) and title.strip() else None


def _parse_step(number: int, data: dict, source: str, problems: list[Problem]) -> Step:
    step_title = _title_for_messages(data)

    def report(key: str, message: str) -> None:
        problems.append(Problem(source, message, key, number, step_title))

    t = Table(data, "", report, STEP_KEYS)
    title = t.text("title", one_line=True, max_length=MAX_TITLE_CHARS)
    check_markdown(title, "title", report)
    text = t.text("text")
    check_markdown(text, "text", report)
    if not t.has("title") and not t.has("text"):
        report("text", "a step needs a title or text (something for the student to read)")

    def section(name: str, parser):
        table = t.table(name)
        return None if table is None else parser(table, report)

    # Read in the order STEP_KEYS documents them, so each step's problems come out in that order.
    camera = section("camera", parse_camera)
    view = section("view", parse_view)
    annotations = parse_annotations(data["annotation"], report) if "annotation" in data else ()
    breathing = section("breathing", parse_breathing)
    readouts = section("readouts", parse_readouts)
    stylus = section("stylus", parse_stylus)
    quiz = section("quiz", parse_quiz)
    return Step(
        number=number,
        title=title.strip() if title else None,
        text=text,
        camera=camera,
        view=view,
        annotations=annotations,
        breathing=breathing,
        readouts=readouts,
        stylus=stylus,
        quiz=quiz,
        advance=parse_advance(data.get("advance"), quiz is not None, report),
    )


def _syntax_problem(source: str, message: str, text: str) -> Problem:
    position = _TOML_POSITION.search(message)
    if position:
        line, column = int(position.group(1)), int(position.group(2))
        message = message[: position.start()]
    else:
        # tomllib says "(at end of document)" when the file stops inside a construct.
        message = message.removesuffix(" (at end of document)") + " at the end of the file"
        line, column = max(1, len(text.splitlines())), None
    return Problem(source, f"invalid TOML: {message}", line=line, column=column)
