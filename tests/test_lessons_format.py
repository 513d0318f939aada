"""The lesson format's meaning: defaults, what carries over between steps, scoring, easing, budgets,
finding lessons, and that the names come from the modules that define them."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap

import pytest

from server.camera import TRANSITION_S, _ease
from server.lessons import (
    EASINGS,
    LESSONS_DIR,
    LessonError,
    ease,
    find_lessons,
    lesson_budget,
    lesson_duration_s,
    lesson_names,
    parse_lesson,
    resolve_lesson,
    vocabulary,
)
from server.view_state import ViewState

HEADER = 'title = "Test"\naudience = "tests"\nlanguage = "en"\n'


def lesson(body: str, name: str = "lessons/test.toml"):
    return parse_lesson(HEADER + textwrap.dedent(body), name)


def problems(body: str) -> list[str]:
    with pytest.raises(LessonError) as caught:
        lesson(body)
    return [f"{p.key}: {p.message}" for p in caught.value.problems]


# --- one step on its own -------------------------------------------------------------------------


def test_a_minimal_lesson_and_its_defaults():
    result = lesson("""
        [[step]]
        title = "Only"
        text = "Hello."
        [step.camera]
        preset = "anterior"
    """)
    assert result.name == "test"
    assert (result.title, result.audience, result.language) == ("Test", "tests", "en")
    (step,) = result.steps
    assert (step.number, step.title, step.text, step.label) == (1, "Only", "Hello.", 'step 1 ("Only")')
    assert step.advance.kind == "click" and step.advance.after_s is None
    camera = step.camera
    assert (camera.preset, camera.position, camera.look_at, camera.distance_m) == (
        "anterior",
        None,
        None,
        None,
    )
    assert (camera.up, camera.fov_deg, camera.duration_s, camera.easing) == (
        (0.0, 0.0, 1.0),
        None,
        TRANSITION_S,
        "ease-in-out",
    )
    assert len(result.states) == 1


def test_a_quiz_step_advances_on_its_answer_unless_told_otherwise():
    result = lesson("""
        [[step]]
        text = "Q."
        [step.quiz]
        kind = "click"
        question = "Click a rib."
        answers = ["ribs"]
        explanation = "Any rib."
        [[step]]
        text = "Timed."
        advance = { after_s = 12.5 }
    """)
    assert [(s.advance.kind, s.advance.after_s) for s in result.steps] == [("quiz", None), ("after", 12.5)]


def test_pattern_aliases_are_stored_as_the_pattern_id():
    result = lesson('[[step]]\ntext = "x"\n[step.breathing]\npattern = "eupnoea"\n')
    assert result.steps[0].breathing.pattern == "quiet"


# --- quiz scoring --------------------------------------------------------------------------------


def test_choice_quiz_scoring_single_and_select_all():
    result = lesson("""
        [[step]]
        text = "x"
        [step.quiz]
        kind = "choice"
        question = "Which ribs are false?"
        choices = ["Rib 2", "Rib 9", "Rib 11"]
        answers = ["Rib 9", "Rib 11"]
        explanation = "8 to 12."
    """)
    quiz = result.steps[0].quiz
    assert quiz.select_all_that_apply
    assert quiz.is_correct(["Rib 11", "Rib 9"])
    assert not quiz.is_correct(["Rib 9"])
    assert not quiz.is_correct(["Rib 9", "Rib 11", "Rib 2"])
    with pytest.raises(ValueError, match="is_correct_click"):
        quiz.is_correct_click("rib_L09")


def test_click_quiz_accepts_the_organ_its_group_or_its_region():
    result = lesson("""
        [[step]]
        text = "x"
        [step.quiz]
        kind = "click"
        question = "Click."
        answers = ["rib_L02", "cartilages", "central_tendon"]
        explanation = "x"
    """)
    quiz = result.steps[0].quiz
    assert not quiz.select_all_that_apply
    assert quiz.is_correct_click("rib_L02")
    assert not quiz.is_correct_click("rib_R02")
    assert quiz.is_correct_click("cartilage_R09")
    assert quiz.is_correct_click("diaphragm", region="central_tendon")
    assert not quiz.is_correct_click("diaphragm", region="costal_part")
    assert not quiz.is_correct_click("diaphragm")


# --- what carries over -----------------------------------------------------------------------------


def test_view_settings_carry_over_and_highlights_do_not():
    result = lesson("""
        [[step]]
        text = "one"
        [step.view]
        hide = ["lungs"]
        chest_wall_opacity = 0.3
        xray = true
        highlight = ["rib_L03", "sternum"]
        [[step]]
        text = "two"
        [step.view]
        labels = true
    """)
    first, second = (state.view for state in result.states)
    assert first.highlights == ("rib_L03", "sternum_manubrium", "sternum_body", "xiphoid")
    assert second.highlights == ()
    for view in (first, second):
        assert view.hidden_groups == frozenset({"intercostals", "lungs"})
        assert (view.chest_wall_opacity, view.xray, view.lung_opacity) == (
            0.3,
            True,
            ViewState().lung_opacity,
        )
    assert (first.labels, second.labels) == (False, True)


def test_the_more_specific_name_wins_whatever_the_order():
    result = lesson("""
        [[step]]
        text = "x"
        [step.view]
        show = ["rib_L03"]
        hide = ["ribs"]
    """)
    view = result.states[0].view
    assert "ribs" not in view.hidden_groups
    assert view.hidden_organs == frozenset(vocabulary.organs_in_group("ribs")) - {"rib_L03"}


def test_only_a_lobe_hides_everything_else_and_the_other_lobes():
    result = lesson('[[step]]\ntext = "x"\n[step.view]\nonly = ["lung_R_middle"]\n')
    view = result.states[0].view
    assert view.hidden_groups == frozenset(vocabulary.groups()) - {"lungs"}
    assert view.hidden_organs == frozenset({"lung_L"})
    assert view.hidden_regions == frozenset({"lung_R_upper", "lung_R_lower"})


def test_showing_an_organ_shows_its_regions_and_reset_restores_the_default_view():
    result = lesson("""
        [[step]]
        text = "x"
        [step.view]
        hide = ["central_tendon", "heart"]
        lung_opacity = 0.1
        [[step]]
        text = "y"
        [step.view]
        show = ["diaphragm"]
        [[step]]
        text = "z"
        [step.view]
        reset = true
    """)
    first, second, third = (state.view for state in result.states)
    assert first.hidden_regions == frozenset({"central_tendon"})
    assert first.hidden_groups == frozenset({"intercostals", "heart"})
    assert second.hidden_regions == frozenset()
    assert third == ViewState()


def test_view_changes_rebuild_the_whole_view_from_any_other():
    result = lesson(
        '[[step]]\ntext = "x"\n[step.view]\nhide = ["spine"]\nhighlight = ["heart"]\nxray = true\n'
    )
    state = result.states[0]
    somewhere_else = ViewState(labels=True, lung_opacity=0.9, version=7)
    rebuilt = somewhere_else.with_changes(**state.view_changes())
    assert rebuilt.version == 8
    assert dataclasses.replace(rebuilt, version=0) == state.view


def test_breathing_params_merge_into_the_pattern_in_effect_and_a_new_pattern_replaces_them():
    result = lesson("""
        [[step]]
        text = "a"
        [step.breathing]
        pattern = "cheyne_stokes"
        params = { cycle_s = 50 }
        speed = 2
        [[step]]
        text = "b"
        [step.breathing]
        params = { apnoea_s = 15, paralysis = "left" }
        [[step]]
        text = "c"
        [step.breathing]
        pattern = "quiet"
        params = { paralysis = "none" }
        exaggeration = 3
    """)
    a, b, c = (state.breathing for state in result.states)
    assert (a.pattern, dict(a.params), a.speed) == ("cheyne_stokes", {"cycle_s": 50.0}, 2.0)
    assert (b.pattern, dict(b.params)) == (
        "cheyne_stokes",
        {"cycle_s": 50.0, "apnoea_s": 15.0, "paralysis": "left"},
    )
    assert (c.pattern, dict(c.params), c.speed, c.exaggeration) == ("quiet", {"paralysis": None}, 2.0, 3.0)


def test_a_hold_pauses_a_new_pattern_releases_it_and_resuming_clears_it():
    result = lesson("""
        [[step]]
        text = "hold"
        [step.breathing]
        inspiration = -0.3
        [[step]]
        text = "new pattern, still paused"
        [step.breathing]
        pattern = "deep"
        [[step]]
        text = "hold again"
        [step.breathing]
        inspiration = 0.5
        [[step]]
        text = "resume"
        [step.breathing]
        paused = false
    """)
    states = [(s.breathing.pattern, s.breathing.paused, s.breathing.held_inspiration) for s in result.states]
    assert states == [("quiet", True, -0.3), ("deep", True, None), ("deep", True, 0.5), ("deep", False, None)]


def test_the_lesson_starts_from_the_same_state_every_time():
    state = lesson('[[step]]\ntext = "x"\n').states[0]
    assert state.view == ViewState()
    breathing = state.breathing
    assert (
        breathing.pattern,
        dict(breathing.params),
        breathing.paused,
        breathing.held_inspiration,
        breathing.exaggeration,
        breathing.speed,
    ) == ("quiet", {}, False, None, 1.0, 1.0)
    assert (state.charts, state.numbers) == ((), ())


def test_readout_choices_carry_over_field_by_field():
    result = lesson("""
        [[step]]
        text = "a"
        [step.readouts]
        charts = ["spirogram", "flow"]
        numbers = ["rate_bpm"]
        [[step]]
        text = "b"
        [step.readouts]
        charts = ["ribs"]
    """)
    assert [(s.charts, s.numbers) for s in result.states] == [
        (("spirogram", "flow"), ("rate_bpm",)),
        (("ribs",), ("rate_bpm",)),
    ]


def test_all_problems_of_a_step_are_reported_together():
    assert problems("""
        [[step]]
        title = "Many"
        [step.camera]
        preset = "front"
        fov_deg = 0
        [step.view]
        lung_opacity = 2
    """) == [
        "camera.preset: unknown preset 'front'; known: anterior, posterior, left, right, superior, oblique",
        "camera.fov_deg: 0 is out of range; allowed 1 < fov_deg < 179 degrees",
        "view.lung_opacity: 2 is out of range; allowed 0 <= lung_opacity <= 1",
    ]


# --- names come from the model ---------------------------------------------------------------------


def test_label_sets_are_the_ones_view_state_accepts():
    for label_set in vocabulary.LABEL_SETS:
        ViewState(label_set=label_set)
    with pytest.raises(ValueError):
        ViewState(label_set="some")


def test_readout_names_include_every_number_the_panel_shows():
    panel = {
        "lung_volume_ml",
        "target_volume_ml",
        "flow_ml_s",
        "pleural_pressure_cmh2o",
        "diaphragm_excursion_left_mm",
        "diaphragm_excursion_right_mm",
        "phase",
    }
    assert panel <= set(vocabulary.readout_names())


@pytest.mark.slow
def test_readout_names_are_exactly_what_a_real_thorax_reports():
    from anatomy.thorax import build_thorax

    assert tuple(build_thorax().readouts()) == vocabulary.readout_names()


def test_regions_are_the_face_regions_of_the_procedural_organs():
    assert vocabulary.regions() == (
        "lung_L_upper",
        "lung_L_lower",
        "lung_R_upper",
        "lung_R_middle",
        "lung_R_lower",
        "central_tendon",
        "costal_part",
        "crural_part",
        "sternal_part",
    )
    assert [vocabulary.region_owner(r) for r in ("lung_L_lower", "lung_R_middle", "sternal_part")] == [
        "lung_L",
        "lung_R",
        "diaphragm",
    ]


# --- easing ----------------------------------------------------------------------------------------


def test_easing_curves_exact_values():
    assert sorted(EASINGS) == ["ease-in", "ease-in-out", "ease-out", "linear"]
    assert [ease("linear", s) for s in (-1.0, 0.3, 2.0)] == [0.0, 0.3, 1.0]
    assert [ease("ease-in", s) for s in (0.0, 0.5, 1.0)] == [0.0, 0.25, 1.0]
    assert [ease("ease-out", s) for s in (0.0, 0.5, 1.0)] == [0.0, 0.75, 1.0]
    assert [ease("ease-in-out", s) for s in (0.0, 0.25, 0.5, 1.0)] == [0.0, 0.15625, 0.5, 1.0]


def test_the_default_easing_moves_like_the_preset_buttons():
    for s in (0.0, 0.1, 0.37, 0.5, 0.9, 1.0):
        assert ease(vocabulary.DEFAULT_EASING, s) == _ease(s)


# --- budget ----------------------------------------------------------------------------------------


def test_step_budget_exact_values():
    result = lesson("""
        [[step]]
        title = "Three words here"
        text = "Twelve more words to read, which at one hundred and eighty wpm."
        [step.camera]
        preset = "left"
        duration_s = 1.5
        [step.stylus]
        organ = "lung_L"
        depth_mm = 5
        duration_s = 4
        [[step]]
        text = "Question step."
        [step.camera]
        preset = "left"
        duration_s = 0
        [step.quiz]
        kind = "choice"
        question = "One two three?"
        choices = ["Four", "Five"]
        answers = ["Four"]
        explanation = "Six seven eight nine."
        [[step]]
        text = "A long text that will not be read in full before the step moves on by itself."
        advance = { after_s = 3 }
    """)
    first, second, third = lesson_budget(result)
    assert (first.camera_s, first.reading_s, first.stylus_s, first.quiz_s, first.total_s) == (
        1.5,
        5.0,
        4.0,
        0.0,
        10.5,
    )
    # 2 words of text; 3 + 2 + 4 = 9 words of quiz at 180 wpm, plus 20 s to answer.
    assert (second.reading_s, second.quiz_s, second.total_s) == (
        pytest.approx(2 / 3),
        23.0,
        pytest.approx(23 + 2 / 3),
    )
    assert third.total_s == 3.0
    assert lesson_duration_s(result) == pytest.approx(10.5 + 23 + 2 / 3 + 3.0)


# --- finding lessons -------------------------------------------------------------------------------


def test_shipped_lessons_are_found_by_name_or_path(tmp_path):
    assert resolve_lesson("tour") == LESSONS_DIR / "tour.toml"
    assert resolve_lesson(str(LESSONS_DIR / "diaphragm.toml")) == LESSONS_DIR / "diaphragm.toml"
    mine = tmp_path / "mine.toml"
    mine.write_text("")
    assert resolve_lesson(mine) == mine
    assert find_lessons() == tuple(LESSONS_DIR / f"{name}.toml" for name in lesson_names())
    assert lesson_names() == tuple(sorted(lesson_names()))


def test_an_unknown_name_lists_the_lessons_and_suggests_the_closest():
    with pytest.raises(LessonError) as caught:
        resolve_lesson("tuor")
    assert str(caught.value) == (
        f"tuor: no lesson by that name; did you mean 'tour'? Lessons in {LESSONS_DIR}: "
        + ", ".join(lesson_names())
    )
    with pytest.raises(LessonError) as caught:
        resolve_lesson("nothing/like/it.toml")
    assert str(caught.value) == "nothing/like/it.toml: no such lesson file"


# --- import cost -----------------------------------------------------------------------------------


def test_importing_and_loading_lessons_never_imports_viser():
    code = (
        "import sys\n"
        "import server.lessons as lessons\n"
        "heavy = [m for m in ('viser', 'numpy', 'numba', 'anatomy') if m in sys.modules]\n"
        "assert heavy == [], heavy\n"
        "for path in lessons.find_lessons():\n"
        "    lessons.load_lesson(path)\n"
        "assert 'viser' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=LESSONS_DIR.parent)
