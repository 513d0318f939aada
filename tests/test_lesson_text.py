"""The lesson panel's words: every lesson string made inert, tallies and numbers as a teacher reads them."""

from __future__ import annotations

from server.lesson_text import (
    MIN_REVIEW_S,
    Answer,
    answer_text,
    load_error_text,
    numbers_text,
    review_seconds,
    score_text,
    tally_text,
)
from server.lessons import LessonError, Problem, Quiz

CHOICE = Quiz("choice", "Which <b>one</b>?", ("B",), "Because **B** <script>x</script>", ("A", "B", "C <i>"))
CLICK = Quiz("click", "Click the heart.", ("heart",), "The heart.")


def test_an_answer_shows_the_verdict_the_right_choice_and_the_explanation_as_text():
    wrong = answer_text(CHOICE, Answer(("C <i>",), False))
    assert wrong.startswith("**Not quite.** You answered: C &lt;i&gt;. The answer: B.")
    assert "**B** &lt;script>x&lt;/script>" in wrong and "<" not in wrong.replace("&lt;", "")
    assert answer_text(CHOICE, Answer(("B",), True)).startswith("**Correct.** You answered: B.")


def test_the_tally_counts_each_choice_and_marks_the_right_one():
    answers = {1: Answer(("B",), True), 2: Answer(("A",), False), 3: Answer(("B",), True)}
    text = tally_text(CHOICE, answers, browsers=5)
    assert text.startswith("**Class answers:** 3 of 5 answered, 2 correct.")
    assert "| A | 1 |" in text and "| B ✓ | 2 |" in text and "| C &lt;i&gt; | 0 |" in text
    clicks = tally_text(CLICK, {1: Answer(("Heart",), True), 2: Answer(("Heart",), True)}, browsers=2)
    assert "| Heart | 2 |" in clicks


def test_numbers_are_shown_with_units_and_a_dash_for_what_the_model_lacks():
    text = numbers_text(
        ("lung_volume_ml", "phase", "rate_bpm"), {"lung_volume_ml": 2999.6, "phase": "in<spiration"}
    )
    assert text.splitlines() == ["- Lung volume: 3000 mL", "- Phase: in&lt;spiration", "- Rate: —"]


def test_a_load_error_lists_each_problem_escaped():
    error = LessonError([Problem("x.toml", "unknown preset '<b>'", key="camera.preset", step=1)])
    text = load_error_text("x <y>", error)
    assert text.splitlines()[0].startswith("**Not loaded:** x &lt;y&gt;.")
    assert "&lt;b&gt;" in text and "<b>" not in text


def test_scores_and_review_times():
    assert score_text(0, 0, 0) == ""
    assert score_text(0, 0, 2).startswith("**Score:** no answers yet")
    assert score_text(1, 2, 3).startswith("**Score:** 1 of 2 answered correctly")
    assert review_seconds(CLICK) == MIN_REVIEW_S
    long = Quiz("click", "q", ("heart",), " ".join(["word"] * 90))
    assert review_seconds(long) == 30.0  # 90 words at 180 a minute


def test_a_list_readout_such_as_the_held_organs_is_shown_as_names():
    assert numbers_text(("faults",), {"faults": ("lungs",)}) == "- Faults: lungs"
    assert numbers_text(("faults",), {"faults": ()}) == "- Faults: none"
