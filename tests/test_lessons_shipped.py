"""Every shipped lesson validates, meets the issue's bar (six steps or more, a camera and text in
each, two quizzes or more, sources), does what its title says, and quotes the model's own numbers.
The format document's example validates and the document names every key."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from anatomy.kinematics import SOURCE_EXTRAPOLATED, rib_motion_table
from anatomy.patterns import make_pattern
from server.lessons import LESSONS_DIR, find_lessons, load_lesson, parse_lesson, vocabulary
from server.lessons.easing import EASINGS
from server.lessons.parse import LESSON_KEYS, STEP_KEYS
from server.lessons.sections import (
    ANNOTATION_KEYS,
    BREATHING_KEYS,
    CAMERA_KEYS,
    QUIZ_KEYS,
    READOUTS_KEYS,
    STYLUS_KEYS,
    VIEW_KEYS,
)

SHIPPED = {"tour", "rib_motion", "diaphragm", "spirogram", "abnormal", "touch"}
DOCS = Path(__file__).resolve().parents[1] / "docs" / "lessons.md"


def shipped(name: str):
    return load_lesson(LESSONS_DIR / f"{name}.toml")


def test_the_six_lessons_are_shipped_under_short_names():
    names = {path.stem for path in find_lessons()}
    assert names == SHIPPED
    assert all(re.fullmatch(r"[a-z][a-z_]{2,15}", name) for name in names)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_lesson_validates_and_meets_the_bar(name):
    lesson = shipped(name)
    assert len(lesson.steps) >= 6
    for step in lesson.steps:
        assert step.camera is not None, step.label
        assert step.text and step.text.strip(), step.label
        assert step.title, step.label
    assert len(lesson.quizzes) >= 2
    assert all(quiz.explanation.strip() for quiz in lesson.quizzes)
    assert lesson.sources
    assert lesson.language == "en-GB"


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_lesson_names_its_sources_in_the_file_header(name):
    header = []
    for line in (LESSONS_DIR / f"{name}.toml").read_text(encoding="utf-8").splitlines():
        if not line.startswith("#"):
            break
        header.append(line)
    assert any("Sources" in line or "sources" in line.lower() for line in header), name
    assert len(header) >= 5, name


def _patterns(lesson) -> set[str]:
    return {step.breathing.pattern for step in lesson.steps if step.breathing and step.breathing.pattern}


def test_the_abnormal_patterns_lesson_runs_each_pattern_it_names():
    lesson = shipped("abnormal")
    assert {"cheyne_stokes", "kussmaul", "biot", "apnoea", "apneustic"} <= _patterns(lesson)
    assert any(state.breathing.params.get("paralysis") == "left" for state in lesson.states)
    assert lesson.states[-1].breathing.params == {}


def test_the_spirogram_lesson_shows_the_spirogram_and_a_forced_vital_capacity():
    lesson = shipped("spirogram")
    assert {"quiet", "deep", "forced_vital_capacity"} <= _patterns(lesson)
    assert all("spirogram" in state.charts for state in lesson.states)
    holds = [state.breathing.held_inspiration for state in lesson.states if state.breathing.held_inspiration]
    volumes = make_pattern("quiet").volumes
    assert holds == [1.0, pytest.approx(-volumes.erv_ml / volumes.ic_ml, abs=1e-3)]


def test_the_spirogram_lesson_quotes_the_model_s_forced_vital_capacity():
    fvc = make_pattern("forced_vital_capacity")
    text = next(step.text for step in shipped("spirogram").steps if step.title == "Forced vital capacity")
    assert f"FVC is {fvc.fvc_ml / 1000:.1f} L" in text
    assert f"FEV1 {fvc.fev1_ml / 1000:.1f} L" in text
    assert f"**{fvc.fev1_fvc_ratio:.2f}**" in text
    assert f"{fvc.peak_expiratory_flow_ml_s / 1000:.1f} L/s" in text


def test_the_rib_lesson_quotes_the_model_s_rib_angles():
    table = rib_motion_table()
    text = "\n".join(step.text for step in shipped("rib_motion").steps)
    for number in (2, 5, 6, 7):
        motion = table[("left", number)]
        assert f"{motion.pump_tlc_deg:.1f}°" in text, number
        assert f"{motion.bucket_tlc_deg:.1f}°" in text, number


def test_the_rib_lesson_s_design_choice_question_accepts_exactly_the_unmeasured_ribs():
    table = rib_motion_table()
    unmeasured = {
        f"rib_{side[0].upper()}{number:02d}"
        for (side, number), motion in table.items()
        if motion.source == SOURCE_EXTRAPOLATED
    }
    quiz = next(
        step.quiz for step in shipped("rib_motion").steps if step.title == "Question: data or design?"
    )
    assert set(quiz.answers) == unmeasured


def test_the_diaphragm_lesson_isolates_and_asks_for_the_central_tendon():
    lesson = shipped("diaphragm")
    hidden = [state.view.hidden_regions for state in lesson.states]
    assert frozenset({"costal_part", "crural_part", "sternal_part"}) in hidden
    assert any(step.quiz and step.quiz.answers == ("central_tendon",) for step in lesson.steps)
    assert any(state.breathing.params.get("posture") == "supine" for state in lesson.states)


def test_the_touch_tour_presses_bone_cartilage_lung_and_diaphragm():
    lesson = shipped("touch")
    touched = [step.stylus.organ for step in lesson.steps if step.stylus]
    assert [vocabulary.group_of(organ) for organ in touched] == [
        "ribs",
        "cartilages",
        "lungs",
        "diaphragm",
        "lungs",
    ]


def test_the_tour_covers_each_part_of_the_cage():
    lesson = shipped("tour")
    highlighted = {organ for state in lesson.states for organ in state.view.highlights}
    groups = {vocabulary.group_of(organ) for organ in highlighted}
    assert {"ribs", "cartilages", "sternum", "spine"} <= groups


# --- the format document ---------------------------------------------------------------------------


def test_the_documented_complete_example_validates():
    text = DOCS.read_text(encoding="utf-8")
    section = text.split("## A complete example", 1)[1]
    example = re.search(r"```toml\n(.*?)```", section, re.DOTALL).group(1)
    lesson = parse_lesson(example, "docs/example.toml")
    assert len(lesson.steps) == 3


def test_the_document_names_every_key_and_choice():
    text = DOCS.read_text(encoding="utf-8")
    keys = (
        LESSON_KEYS
        + STEP_KEYS
        + CAMERA_KEYS
        + VIEW_KEYS
        + ANNOTATION_KEYS
        + BREATHING_KEYS
        + READOUTS_KEYS
        + STYLUS_KEYS
        + QUIZ_KEYS
    )
    names = (
        keys
        + tuple(vocabulary.camera_presets())
        + tuple(EASINGS)
        + vocabulary.charts()
        + vocabulary.pattern_names()
    )
    missing = [name for name in names if f"`{name}`" not in text]
    assert missing == []
