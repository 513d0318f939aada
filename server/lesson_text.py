"""The words of the lesson panel, as markdown strings (pure functions, tested without a browser).

Everything a lesson author wrote goes through ``server.lessons.markdown_safe`` (the lesson's markdown
fields) or ``server.text.escape_markdown`` (titles, choices, names: plain text), so nothing in a
lesson reaches viser's markdown widget as HTML, script or a picture.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass

from .lessons import READING_WORDS_PER_MINUTE, Lesson, LessonError, Quiz, Step, markdown_safe
from .text import escape_markdown

__all__ = [
    "MIN_REVIEW_S",
    "Answer",
    "answer_text",
    "click_answer_name",
    "load_error_text",
    "numbers_text",
    "quiz_question",
    "review_seconds",
    "score_text",
    "step_body",
    "step_header",
    "tally_text",
]

# After a quiz is answered, a step that advances on the answer waits this long at least, so the
# explanation can be read before the view moves on.
MIN_REVIEW_S = 5.0
_WORD = re.compile(r"[^\W_]+")

# How the numbers a step names are shown: title, unit, decimals (keys of Thorax.readouts()).
_NUMBER_FORMATS = {
    "lung_volume_ml": ("Lung volume", "mL", 0),
    "lung_volume_above_frc_ml": ("Volume above FRC", "mL", 0),
    "target_volume_ml": ("Target volume", "mL", 0),
    "flow_ml_s": ("Flow", "mL/s", 0),
    "pleural_pressure_cmh2o": ("Pleural pressure", "cmH2O", 1),
    "diaphragm_excursion_mm": ("Diaphragm excursion", "mm", 1),
    "diaphragm_excursion_left_mm": ("Left dome excursion", "mm", 1),
    "diaphragm_excursion_right_mm": ("Right dome excursion", "mm", 1),
    "rate_bpm": ("Rate", "breaths/min", 1),
    "tidal_volume_ml": ("Tidal volume", "mL", 0),
    "minute_ventilation_l_min": ("Minute ventilation", "L/min", 2),
    "phase": ("Phase", "", None),
}


@dataclass(frozen=True)
class Answer:
    """One browser's answer to one step's quiz: what it picked (choices, or the clicked structure's
    display name) and whether that was right."""

    picked: tuple[str, ...]
    correct: bool

    @property
    def text(self) -> str:
        return ", ".join(self.picked)


def step_header(lesson: Lesson, index: int) -> str:
    step = lesson.steps[index]
    title = f": {escape_markdown(step.title)}" if step.title else ""
    return f"**{escape_markdown(lesson.title)}** · step {index + 1} of {len(lesson.steps)}{title}"


def step_body(step: Step) -> str:
    return markdown_safe(step.text or "")


def quiz_question(quiz: Quiz) -> str:
    hint = ""
    if quiz.kind == "click":
        hint = "\n\n*Click the structure in the 3-D view.*"
    elif quiz.select_all_that_apply:
        hint = "\n\n*Select all that apply, then submit.*"
    return f"**Question.** {markdown_safe(quiz.question)}{hint}"


def answer_text(quiz: Quiz, answer: Answer) -> str:
    """What a browser is told once it has answered."""
    verdict = "**Correct.**" if answer.correct else "**Not quite.**"
    picked = f" You answered: {escape_markdown(answer.text)}." if answer.picked else ""
    right = ""
    if not answer.correct and quiz.kind == "choice":
        right = f" The answer: {escape_markdown(', '.join(quiz.answers))}."
    return f"{verdict}{picked}{right}\n\n{markdown_safe(quiz.explanation)}"


def click_answer_name(organ_name: str, region_title: str | None) -> str:
    return f"{organ_name} ({region_title})" if region_title else organ_name


def tally_text(quiz: Quiz, answers: dict[int, Answer], browsers: int) -> str:
    """The class's answers so far, for the presenter: how many answered, and how often each choice."""
    counts: Counter = Counter()
    for answer in answers.values():
        if quiz.kind == "choice":
            counts.update(answer.picked)
        else:
            counts[answer.text] += 1
    correct = sum(1 for answer in answers.values() if answer.correct)
    lines = [f"**Class answers:** {len(answers)} of {browsers} answered, {correct} correct."]
    if quiz.kind == "choice":
        rows = [(choice, counts.get(choice, 0), choice in quiz.answers) for choice in quiz.choices]
    else:
        rows = [(name, count, None) for name, count in counts.most_common()]
    if rows:
        lines.append("| Answer | Count |\n|---|---|")
        lines[-1] += "".join(
            f"\n| {escape_markdown(name)}{' ✓' if right else ''} | {count} |" for name, count, right in rows
        )
    return "\n\n".join(lines)


def score_text(correct: int, answered: int, quizzes: int) -> str:
    if quizzes == 0:
        return ""
    if answered == 0:
        return f"**Score:** no answers yet ({quizzes} questions in this lesson)."
    return f"**Score:** {correct} of {answered} answered correctly ({quizzes} questions in this lesson)."


def numbers_text(keys: tuple[str, ...], readouts: dict) -> str:
    """The readouts a step names, one per line; a key the model does not report reads "—"."""
    lines = []
    for key in keys:
        title, unit, decimals = _NUMBER_FORMATS.get(key, (key.replace("_", " ").capitalize(), "", 2))
        value = readouts.get(key)
        if value is None:
            shown = "—"
        elif isinstance(value, (tuple, list)):  # e.g. "faults": the organs held after a numerical failure
            shown = escape_markdown(", ".join(str(item) for item in value) or "none")
        elif decimals is None or isinstance(value, str):
            shown = escape_markdown(value)
        else:
            shown = f"{float(value):.{decimals}f} {unit}".rstrip()
        lines.append(f"- {escape_markdown(title)}: {shown}")
    return "\n".join(lines)


def load_error_text(label: str, error: LessonError | str) -> str:
    """Why a lesson was refused, every problem on its own line, shown as text."""
    problems = error.problems if isinstance(error, LessonError) else (error,)
    lines = [f"**Not loaded:** {escape_markdown(label)}. The lesson running before (if any) goes on."]
    lines += [f"- {escape_markdown(str(problem))}" for problem in problems]
    return "\n".join(lines)


def review_seconds(quiz: Quiz) -> float:
    """Time to read a quiz's explanation at the lessons' reading rate, at least ``MIN_REVIEW_S``."""
    words = len(_WORD.findall(quiz.explanation))
    return max(MIN_REVIEW_S, 60.0 * words / READING_WORDS_PER_MINUTE)
