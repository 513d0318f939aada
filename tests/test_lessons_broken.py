"""Broken lessons give exactly the promised messages: one per problem, all in one pass, each naming
the file, the step and the key, with a suggestion when a name is close to a valid one."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.lessons import LessonError, parse_lesson

BROKEN = Path(__file__).parent / "data" / "lessons_broken"

# Each file's problems, in order, without the "lessons_broken/NAME: " that starts every line.
EXPECTED = {
    "syntax.toml": [
        "line 5, column 14: invalid TOML: Invalid value",
    ],
    "unterminated.toml": [
        "line 8: invalid TOML: Unterminated string at the end of the file",
    ],
    "missing.toml": [
        "title: required key is missing",
        "audience: required key is missing (who the lesson is for)",
        "language: 'English' is not a language tag such as 'en' or 'en-GB'",
        "step: required key is missing (a lesson needs at least one [[step]])",
    ],
    "unknown_keys.toml": [
        "titel: unknown key; did you mean 'title'?",
        "step 1 (\"The sternum\"): camrea: unknown key; did you mean 'camera'?",
        "step 1 (\"The sternum\"): camera.presett: unknown key; did you mean 'preset'?",
        (
            'step 1 ("The sternum"): camera.zoom: unknown key; allowed: preset, position, look_at, '
            "distance_m, up, fov_deg, duration_s, easing"
        ),
        'step 1 ("The sternum"): camera: needs a preset or a position',
        "step 1 (\"The sternum\"): view.hied: unknown key; did you mean 'hide'?",
        (
            'step 1 ("The sternum"): quiz.hint: unknown key; allowed: kind, question, choices, answers, '
            "explanation"
        ),
    ],
    "types.toml": [
        "title: expected a string, got the integer 3",
        "sources: expected an array of strings, got a string ('one source')",
        (
            'step 1 ("Types"): camera.up: expected a point [x, y, z] of three numbers (metres), got an array '
            "of 2 items"
        ),
        "step 1 (\"Types\"): camera.fov_deg: expected a number, got a string ('wide')",
        "step 1 (\"Types\"): view.show: expected an array of strings, got a string ('ribs')",
        'step 1 ("Types"): view.hide[2]: expected a string, got the integer 3',
        "step 1 (\"Types\"): view.labels: expected true or false, got a string ('yes')",
        (
            'step 1 ("Types"): breathing.params.rate_bpm: expected a number or a string, got an array of 1 '
            "item"
        ),
        'step 1 ("Types"): breathing.paused: expected true or false, got the integer 1',
        "step 1 (\"Types\"): stylus.at: expected 'centre' or a point [x, y, z], got a string ('middle')",
        "step 1 (\"Types\"): stylus.depth_mm: expected a number, got a string ('5')",
        (
            "step 1 (\"Types\"): advance: expected 'click', 'quiz' or a table { after_s = N }, got the "
            "integer 20"
        ),
    ],
    "names.toml": [
        "step 1 (\"The sternum\"): camera.preset: unknown preset 'anteror'; did you mean 'anterior'?",
        (
            "step 1 (\"The sternum\"): camera.look_at: 'sternum' is a group; this key takes an organ id; did "
            "you mean 'sternum_body'?"
        ),
        (
            "step 1 (\"The sternum\"): camera.easing: unknown easing 'smooth'; known: linear, ease-in, "
            "ease-out, ease-in-out"
        ),
        (
            "step 1 (\"The sternum\"): view.hide[1]: unknown organ, group or region 'rib_L13'; did you mean "
            "'rib_L12'?"
        ),
        (
            "step 1 (\"The sternum\"): view.hide[2]: unknown organ, group or region 'rib'; did you mean "
            "'ribs'?"
        ),
        (
            "step 1 (\"The sternum\"): view.hide[3]: unknown organ, group or region 'lung_R_midle'; did you "
            "mean 'lung_R_middle'?"
        ),
        (
            "step 1 (\"The sternum\"): view.highlight[1]: 'lung_R_middle' is a face region; the viewer "
            "highlights whole organs (use 'lung_R')"
        ),
        "step 1 (\"The sternum\"): view.label_set: unknown label set 'every'; known: key, all",
        (
            "step 1 (\"The sternum\"): breathing.pattern: unknown breathing pattern 'cheyne_stoke'; did you "
            "mean 'cheyne_stokes'?"
        ),
        ("step 1 (\"The sternum\"): readouts.charts[1]: unknown chart 'spirogam'; did you mean 'spirogram'?"),
        (
            "step 1 (\"The sternum\"): readouts.numbers[1]: unknown readout 'tidal_volume'; did you mean "
            "'tidal_volume_ml'?"
        ),
        (
            "step 1 (\"The sternum\"): stylus.organ: 'lungs' is a group; this key takes an organ id; did you "
            "mean 'lung_R'?"
        ),
    ],
    "values.toml": [
        ('step 1 ("Impossible"): camera.distance_m: 0.01 is out of range; allowed 0.05 <= distance_m <= 4 m'),
        'step 1 ("Impossible"): camera.fov_deg: 190 is out of range; allowed 1 < fov_deg < 179 degrees',
        'step 1 ("Impossible"): camera.duration_s: -1 is out of range; allowed 0 <= duration_s <= 30 s',
        (
            'step 1 ("Impossible"): view.chest_wall_opacity: 1.5 is out of range; allowed 0 <= '
            "chest_wall_opacity <= 1"
        ),
        'step 1 ("Impossible"): view.lung_opacity: -0.1 is out of range; allowed 0 <= lung_opacity <= 1',
        (
            'step 1 ("Impossible"): annotation[1].at: [0, 94, -75] is out of range; each coordinate is in '
            "metres, allowed -2 <= x, y, z <= 2"
        ),
        (
            'step 1 ("Impossible"): breathing.exaggeration: 20 is out of range; allowed 1 <= exaggeration <= '
            "10"
        ),
        'step 1 ("Impossible"): breathing.speed: 0 is out of range; allowed 0.1 <= speed <= 4 × real time',
        'step 1 ("Impossible"): stylus.depth_mm: -3 is out of range; allowed 0 < depth_mm <= 50 mm',
        'step 1 ("Impossible"): stylus.duration_s: 0 is out of range; allowed 0 < duration_s <= 30 s',
        'step 1 ("Impossible"): advance.after_s: 0 is out of range; allowed 0 < after_s <= 3600 s',
        (
            'step 1 ("Impossible"): breathing.inspiration: 1.2 is out of range; allowed -0.314 (residual '
            "volume) <= inspiration <= 1 (total lung capacity) for the male, upright subject of the quiet "
            "pattern"
        ),
    ],
    "quiz.toml": [
        'step 1 ("No correct answer"): quiz.answers: a quiz needs at least one correct answer',
        (
            'step 2 ("Not a choice"): quiz.explanation: required key is missing (what the student reads '
            "after answering)"
        ),
        (
            "step 2 (\"Not a choice\"): quiz.answers[1]: 'rib 12' is not one of the choices; did you mean "
            "'Rib 12'?"
        ),
        'step 3 ("One choice"): quiz.choices: has 1 choice; allowed 2 to 8',
        (
            'step 4 ("Click with choices"): quiz.choices: a click quiz has no choices: the student clicks a '
            "structure in the 3-D view"
        ),
        "step 5 (\"Advance on no quiz\"): advance: 'quiz' needs a [step.quiz] in this step",
        "step 6 (\"Unknown kind\"): quiz.kind: unknown quiz kind 'truefalse'; known: choice, click",
        "step 6 (\"Unknown kind\"): advance: 'after' needs a time: advance = { after_s = 20 }",
    ],
    "structure.toml": [
        'step 1 ("Two cameras"): camera.position: cannot be combined with camera.preset; use one of them',
        (
            'step 1 ("Two cameras"): camera.look_at: required key is missing (a camera at a position needs a '
            "point to look at)"
        ),
        (
            'step 2 ("Position without a target"): camera.look_at: required key is missing (a camera at a '
            "position needs a point to look at)"
        ),
        (
            'step 2 ("Position without a target"): camera.distance_m: only allowed with camera.preset (a '
            "position fixes the distance itself)"
        ),
        (
            'step 3 ("Rolled"): camera.up: is parallel to the viewing direction, so the camera\'s roll is '
            "undefined"
        ),
        "step 3 (\"Rolled\"): view.hide[1]: 'lungs' is also in view.show",
        (
            'step 4 ("Only and show"): view.only: cannot be combined with view.show or view.hide (only shows '
            "what it lists and hides the rest)"
        ),
        (
            'step 4 ("Only and show"): breathing.inspiration: cannot hold the breath in a step that resumes '
            "breathing (paused = false); use one of them"
        ),
        "step 5: text: a step needs a title or text (something for the student to read)",
    ],
    "history.toml": [
        (
            "step 2 (\"Use what is hidden\"): view.highlight[1]: 'rib_L03' is hidden at this step; show it "
            "first"
        ),
        (
            "step 2 (\"Use what is hidden\"): view.highlight[2]: every organ of 'lungs' is hidden at this "
            "step; show it first"
        ),
        (
            "step 2 (\"Use what is hidden\"): annotation[1].at: 'lung_L' is hidden at this step, so its "
            "label would not show; show it first"
        ),
        (
            "step 2 (\"Use what is hidden\"): stylus.organ: 'rib_L06' is hidden at this step, so the stylus "
            "cannot touch it; show it first"
        ),
        (
            "step 2 (\"Use what is hidden\"): quiz.answers[1]: 'lung_L' is hidden at this step, so no "
            "student can click it; show it first"
        ),
        (
            "step 2 (\"Use what is hidden\"): quiz.answers[2]: 'lung_R_middle' is hidden at this step, so no "
            "student can click it; show it first"
        ),
        (
            'step 3 ("Parameters of the pattern in effect"): breathing.params.cycle_s: cycle_s=200 is out of '
            "range; allowed 45 <= cycle_s <= 90 s"
        ),
        (
            'step 3 ("Parameters of the pattern in effect"): breathing.params.cycle: unknown parameter of '
            "the cheyne_stokes pattern; did you mean 'cycle_s'?"
        ),
        (
            'step 4 ("Supine range"): breathing.inspiration: -0.2 is out of range; allowed -0.122 (residual '
            "volume) <= inspiration <= 1 (total lung capacity) for the male, supine subject of the quiet "
            "pattern"
        ),
        (
            'step 5 ("Beyond capacity"): breathing.params: tidal_volume_ml=5000 reaches 5000 mL above FRC, '
            "beyond the inspiratory capacity 3500 mL of this subject; allowed 0 < tidal_volume_ml <= 3500 mL"
        ),
    ],
    "images.toml": [
        (
            "step 1 (\"A spirogram\"): text: image '![a spirogram](https://example.org/spirogram.png)' "
            "is not shown: the viewer shows no pictures, so that the page fetches nothing from the internet "
            "and reads no files; describe it in words or show it in the 3-D view"
        ),
        (
            "step 1 (\"A spirogram\"): quiz.question: image '![trace](figures/trace.png)' is not shown: "
            "the viewer shows no pictures, so that the page fetches nothing from the internet and reads no "
            "files; describe it in words or show it in the 3-D view"
        ),
    ],
    "html.toml": [
        (
            "title: HTML '<b>' is not rendered, the viewer shows it as text; write markdown instead "
            "(**bold**, *italic*, - lists)"
        ),
        (
            "title: HTML '</b>' is not rendered, the viewer shows it as text; write markdown instead "
            "(**bold**, *italic*, - lists)"
        ),
        (
            "step 1 (\"Scripts\"): text: HTML '<script>' is not rendered, the viewer shows it as text; write "
            "markdown instead (**bold**, *italic*, - lists)"
        ),
        (
            "step 1 (\"Scripts\"): text: HTML '</script>' is not rendered, the viewer shows it as text; "
            "write markdown instead (**bold**, *italic*, - lists)"
        ),
        "step 1 (\"Scripts\"): text: entity '&amp;' is shown as typed; write the character itself",
        (
            "step 1 (\"Scripts\"): text: link to 'javascript:alert(1)' is shown as text; only links starting "
            "http://, https:// or mailto: work"
        ),
        (
            "step 1 (\"Scripts\"): quiz.question: HTML '<img src=x onerror=alert(1)>' is not rendered, the "
            "viewer shows it as text; write markdown instead (**bold**, *italic*, - lists)"
        ),
        (
            "step 1 (\"Scripts\"): quiz.explanation: link to 'data:text/html,hi' is shown as text; only "
            "links starting http://, https:// or mailto: work"
        ),
        (
            "step 1 (\"Scripts\"): quiz.choices[1]: HTML '<i>' is not rendered, the viewer shows it as text; "
            "write markdown instead (**bold**, *italic*, - lists)"
        ),
    ],
}


def problems_of(name: str) -> list[str]:
    path = BROKEN / name
    with pytest.raises(LessonError) as caught:
        parse_lesson(path.read_text(encoding="utf-8"), f"lessons_broken/{name}")
    return [str(problem) for problem in caught.value.problems]


def test_every_broken_lesson_has_expected_messages():
    assert sorted(EXPECTED) == sorted(path.name for path in BROKEN.glob("*.toml"))


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_broken_lesson_gives_exactly_the_promised_messages(name):
    assert problems_of(name) == [f"lessons_broken/{name}: {message}" for message in EXPECTED[name]]


def test_the_exception_text_is_the_problems_one_per_line():
    path = BROKEN / "missing.toml"
    with pytest.raises(LessonError) as caught:
        parse_lesson(path.read_text(encoding="utf-8"), "lessons_broken/missing.toml")
    assert str(caught.value) == "\n".join(
        f"lessons_broken/missing.toml: {m}" for m in EXPECTED["missing.toml"]
    )


def test_a_problem_carries_its_parts_separately():
    path = BROKEN / "names.toml"
    with pytest.raises(LessonError) as caught:
        parse_lesson(path.read_text(encoding="utf-8"), "lessons/tour.toml")
    first = caught.value.problems[0]
    assert (first.source, first.step, first.step_title, first.key) == (
        "lessons/tour.toml",
        1,
        "The sternum",
        "camera.preset",
    )
    assert first.message == "unknown preset 'anteror'; did you mean 'anterior'?"
    assert str(first) == (
        "lessons/tour.toml: step 1 (\"The sternum\"): camera.preset: unknown preset 'anteror'; "
        "did you mean 'anterior'?"
    )


def test_malformed_toml_reports_line_and_column_without_a_traceback():
    text = 'title = "x"\naudience = "y"\nlanguage = "en"\n[[step]\ntitle = "t"\n'
    with pytest.raises(LessonError) as caught:
        parse_lesson(text, "bad.toml")
    (problem,) = caught.value.problems
    assert (problem.line, problem.column) == (4, 7)
    assert (
        str(problem)
        == "bad.toml: line 4, column 7: invalid TOML: Expected ']]' at the end of an array declaration"
    )


def test_a_duplicate_key_is_a_syntax_error_too():
    with pytest.raises(LessonError) as caught:
        parse_lesson('title = "a"\ntitle = "b"\n', "dup.toml")
    assert [str(p) for p in caught.value.problems] == [
        "dup.toml: line 2, column 12: invalid TOML: Cannot overwrite a value"
    ]
