"""Lecture mode: a presenter steps a lesson and every browser follows, as the wire shows it.

Each step of ``tests/lesson_support.py``'s lesson sends the camera somewhere else and changes what is
visible, so the tests read a presenter's and a follower's camera and node messages step by step.
"""

from __future__ import annotations

import logging
import time

import pytest

from server.progress import ProgressStore, QuizAnswer
from server.lesson_text import MIN_REVIEW_S
from tests.lesson_support import (
    KEY,
    QUIZ_MOVES_ON,
    markdown_with,
    press,
    saved_lesson,
    setup_for,
    with_step_text,
)
from tests.server_support import eventually, settle

LUNG = "/thorax/lungs/left"
RIB = "/thorax/ribs/left/03"
ORANGE = [230, 159, 0]  # the first highlight colour (server.view_state.HIGHLIGHT_PALETTE)


@pytest.fixture
def lecture(app_factory, clients, tmp_path):
    """A key-mode server running the test lesson, with a presenter and a follower."""

    def start(**options):
        app = app_factory(presenter_key=KEY, lessons=setup_for(tmp_path, **options), stylus=False)
        presenter = clients(app)
        presenter.set_value(presenter.wait_gui("Presenter key").uuid, KEY)
        press(presenter, "Present")
        assert presenter.wait_until(lambda: presenter.has_gui("Next step ▶"), 30.0)
        follower = clients(app)
        assert follower.wait_until(lambda: bool(markdown_with(follower, "step 1 of 5")), 30.0)
        return app, presenter, follower

    return start


def last_position(client, after: int = 0):
    positions = [
        m["position"] for m in client.camera_messages[after:] if m["type"] == "SetCameraPositionMessage"
    ]
    return positions[-1] if positions else None


def settles_at(client, test, after: int = 0) -> bool:
    """The client's camera ends up where ``test(position)`` holds (a move streams many poses)."""
    return client.wait_until(lambda: (p := last_position(client, after)) is not None and test(p), 30.0)


def session_of(app, client_index: int):
    return app.sessions[sorted(app.sessions)[client_index]]


def test_stepping_moves_the_presenters_and_followers_cameras_and_views(lecture):
    app, presenter, follower = lecture()
    centre = app.centre
    # Step 1 (anterior, lungs hidden): the follower's shared scene hides the lungs, the presenter's
    # own full-detail scene too, and both cameras look from the front (+Y).
    assert follower.wait_until(lambda: follower.node(LUNG, owner="")["visible"] is False, 30.0)
    assert presenter.wait_until(lambda: presenter.node(LUNG)["visible"] is False, 30.0)
    assert settles_at(presenter, lambda p: p[1] - centre[1] > 0.3)
    labels = [node["props"]["text"] for (_, name), node in follower.nodes.items() if name.endswith("/label")]
    assert "Third rib" in labels
    assert any(name.endswith("/arrow") for _, name in follower.nodes)

    before_p, before_f = len(presenter.camera_messages), len(follower.camera_messages)
    press(presenter, "Next step ▶")
    # Step 2 (left, lungs shown, rib 3 highlighted): both cameras swing to the subject's left (-X).
    assert follower.wait_until(lambda: follower.node(LUNG, owner="")["visible"] is True, 30.0)
    assert follower.wait_until(lambda: follower.node(RIB, owner="")["props"].get("color") == ORANGE, 30.0)
    assert settles_at(presenter, lambda p: p[0] - centre[0] < -0.3, before_p)
    assert settles_at(follower, lambda p: p[0] - centre[0] < -0.3, before_f)
    assert markdown_with(follower, "step 2 of 5") and markdown_with(follower, "Which is right?")

    before_p, before_f = len(presenter.camera_messages), len(follower.camera_messages)
    presenter.trigger(presenter.find_command("Next lesson step"))  # Page Down
    assert settles_at(presenter, lambda p: p[0] - centre[0] > 0.3, before_p)
    assert settles_at(follower, lambda p: p[0] - centre[0] > 0.3, before_f)
    assert follower.wait_until(lambda: follower.node(RIB, owner="")["props"].get("color") != ORANGE, 30.0)

    presenter.trigger(presenter.find_command("Previous lesson step"))  # Page Up: back to step 2
    assert settles_at(follower, lambda p: p[0] - centre[0] < -0.3, before_f)
    assert eventually(lambda: app.lessons.index == 1)


def test_a_follower_forging_a_step_change_changes_nothing_and_is_logged(lecture, caplog):
    app, presenter, follower = lecture()
    settle(app)
    version = app.view_state.version
    with caplog.at_level(logging.WARNING, logger="ribcage.lecture"):
        follower.click(presenter.wait_gui("Next step ▶").uuid)
        follower.trigger(presenter.find_command("Next lesson step"))
        follower.set_value(presenter.find_gui("Lesson file").uuid, "broken")
        assert eventually(lambda: sum(app.guard.refused.values()) >= 3, 30.0)
        # Even a call that reached the runtime (as a forged message cannot) is refused for a follower.
        assert app.scheduler.call(lambda: app.lessons.run(session_of(app, 1), "next_step")) is False
        assert app.scheduler.call(lambda: app.lessons.run(session_of(app, 1), "stop_lesson")) is False
    settle(app)
    assert app.lessons.index == 0 and app.lessons.lesson.name == "good"
    assert app.view_state.version == version
    assert app.lessons.dispatch.refused == 2
    assert any("refused lesson action next_step from client" in r.getMessage() for r in caplog.records)
    assert any("targets control 'Next step ▶'" in r.getMessage() for r in caplog.records)


def test_a_broken_lesson_is_refused_with_its_reason_and_the_lecture_goes_on(lecture):
    app, presenter, follower = lecture()
    press(presenter, "Next step ▶")
    assert eventually(lambda: app.lessons.index == 1)
    settle(app)
    view, pattern, index = app.view_state, app.sim.pattern.name, app.lessons.index
    presenter.set_value(presenter.find_gui("Lesson file").uuid, "broken")
    press(presenter, "Start lesson")
    assert presenter.wait_until(lambda: bool(markdown_with(presenter, "Not loaded")), 30.0)
    (message,) = markdown_with(presenter, "Not loaded")
    # The problem, naming the file, step and key, shown as text: the lesson's "<b>" is escaped
    # (and markdown punctuation backslashed).
    plain = message.replace("\\", "")
    assert 'broken.toml: step 1 ("Bad camera"): camera.preset: unknown preset' in plain
    assert "&lt;b&gt;front&lt;/b&gt;" in message and "<b>" not in message
    settle(app)
    assert app.lessons.lesson.name == "good" and app.lessons.index == index
    assert app.view_state is view and app.sim.pattern.name == pattern
    assert follower.wait_until(lambda: bool(markdown_with(follower, "step 2 of 5")), 30.0)
    assert not markdown_with(follower, "Not loaded")  # the reason is the presenter's business


def test_lesson_text_with_html_reaches_the_panel_as_text(app_factory, clients, tmp_path):
    setup = setup_for(tmp_path)
    hostile = with_step_text(
        setup.lesson, 0, "**Bold** <script>alert(1)</script> ![x](https://example.org/x.png)"
    )
    app = app_factory(lessons=setup_for(tmp_path, lesson=hostile), stylus=False)
    client = clients(app)
    assert client.wait_until(lambda: bool(markdown_with(client, "**Bold**")), 30.0)
    (body,) = markdown_with(client, "**Bold**")
    assert "&lt;script>alert(1)&lt;/script>" in body and "<script>" not in body
    assert "!\\[x]" in body  # an image shows as text: the page fetches nothing


def test_a_choice_answer_is_scored_tallied_and_kept_across_a_restart(lecture, app_factory, clients, tmp_path):
    app, presenter, follower = lecture()
    follower.set_value(follower.wait_gui("Your name").uuid, "  Ana   Łukasz ")
    press(follower, "Keep my progress")
    kept = "Progress kept as **Ana Łukasz**"
    assert follower.wait_until(lambda: bool(markdown_with(follower, kept)), 30.0)
    press(presenter, "Next step ▶")
    press(follower, "B")
    assert follower.wait_until(lambda: bool(markdown_with(follower, "**Correct.**")), 30.0)
    assert markdown_with(follower, "B is right.")
    assert follower.wait_until(lambda: bool(markdown_with(follower, "**Score:** 1 of 1")), 30.0)
    assert presenter.wait_until(lambda: bool(markdown_with(presenter, "1 of 2 answered, 1 correct")), 30.0)
    (tally,) = markdown_with(presenter, "Class answers")
    assert "| B ✓ | 1 |" in tally and "| A | 0 |" in tally
    press(follower, "A")  # a second answer to the same question is not counted
    settle(app)
    assert app.lessons.answers[2][session_of(app, 1).id].picked == ("B",)
    app.stop()

    assert ProgressStore(tmp_path / "data").answers("ana łukasz", "good") == {2: QuizAnswer(2, "B", True)}
    restarted = app_factory(presenter_key=KEY, lessons=setup_for(tmp_path), stylus=False)
    again = clients(restarted)
    again.set_value(again.wait_gui("Your name").uuid, "ana łukasz")
    press(again, "Keep my progress")
    assert again.wait_until(lambda: bool(markdown_with(again, "**Score:** 1 of 1")), 30.0)


def test_a_name_with_markup_is_refused_with_a_reason(lecture):
    app, _presenter, follower = lecture()
    follower.set_value(follower.wait_gui("Your name").uuid, "<b>Bob</b>")
    press(follower, "Keep my progress")
    assert follower.wait_until(lambda: bool(markdown_with(follower, "A name can hold only")), 30.0)
    (status,) = markdown_with(follower, "A name can hold only")
    assert "'&lt;'" in status and "<b>" not in status
    assert app.lessons.browsers[session_of(app, 1).id].name is None


def test_a_click_quiz_is_answered_by_clicking_an_organ_in_the_scene(lecture):
    app, presenter, follower = lecture()
    press(presenter, "Next step ▶")
    press(presenter, "Next step ▶")
    assert follower.wait_until(lambda: bool(markdown_with(follower, "Click the right middle lobe")), 30.0)
    settle(app)
    # The follower clicks the shared scene's right middle lobe; the presenter its own scene's heart.
    click = {
        "instance_index": None,
        "ray_origin": (0, 1, 0),
        "ray_direction": (0, -1, 0),
        "screen_pos": (0.5, 0.5),
    }
    follower.send(
        "SceneNodeClickMessage", name="/thorax/lungs/right/middle", modifier=None, owner="", **click
    )
    presenter_id = str(session_of(app, 0).id)
    presenter.send("SceneNodeClickMessage", name="/thorax/heart", modifier=None, owner=presenter_id, **click)
    assert follower.wait_until(lambda: bool(markdown_with(follower, "**Correct.**")), 30.0)
    assert markdown_with(follower, "Right middle lobe")
    assert presenter.wait_until(lambda: bool(markdown_with(presenter, "**Not quite.**")), 30.0)
    assert presenter.wait_until(lambda: bool(markdown_with(presenter, "2 of 2 answered, 1 correct")), 30.0)
    press(presenter, "Next step ▶")
    # No click quiz, no click bindings.
    assert eventually(lambda: app.lessons.index == 3 and not app.lessons.clicks.active, 30.0)


def test_a_quiz_step_moves_on_by_itself_once_every_follower_has_answered(app_factory, clients, tmp_path):
    lesson = saved_lesson(tmp_path, QUIZ_MOVES_ON, "moves_on")
    app = app_factory(presenter_key=KEY, lessons=setup_for(tmp_path, lesson=lesson), stylus=False)
    presenter = clients(app)
    presenter.set_value(presenter.wait_gui("Presenter key").uuid, KEY)
    press(presenter, "Present")
    first, second = clients(app), clients(app)
    for follower in (first, second):
        assert follower.wait_until(lambda f=follower: bool(markdown_with(f, "step 1 of 2")), 30.0)
    assert presenter.wait_until(lambda: bool(markdown_with(presenter, "Moves on once the class")), 30.0)

    press(first, "A")
    assert first.wait_until(lambda: bool(markdown_with(first, "**Correct.**")), 30.0)
    settle(app)
    # One follower of two has answered: the lesson waits for the other.
    assert app.lessons.advance_at is None and app.lessons.index == 0

    before_last_answer = time.monotonic()
    press(second, "B")
    assert second.wait_until(lambda: bool(markdown_with(second, "**Not quite.**")), 30.0)
    settle(app)
    # The presenter's own answer is not awaited; the explanation gets its reading time.
    assert app.lessons.advance_at is not None
    assert app.lessons.advance_at >= before_last_answer + MIN_REVIEW_S
    assert eventually(lambda: app.lessons.index == 1, 30.0)
    assert first.wait_until(lambda: bool(markdown_with(first, "step 2 of 2")), 30.0)
    assert second.wait_until(lambda: bool(markdown_with(second, "step 2 of 2")), 30.0)


def test_a_step_holds_the_breath_presses_the_stylus_and_moves_on_by_itself(lecture):
    app, presenter, _follower = lecture()
    touches = []
    app.scripted_touch = touches.append  # the stylus's hook, as server/stylus.py will provide it
    for _ in range(3):
        press(presenter, "Next step ▶")
    assert eventually(lambda: app.lessons.index == 3, 30.0)
    assert eventually(lambda: app.sim.holding and app.sim.exaggeration == 3.0, 30.0)
    assert [touch.organ for touch in touches] == ["lung_L"] and touches[0].depth_mm == 5
    assert presenter.wait_until(lambda: bool(markdown_with(presenter, "Next step in")), 30.0)
    assert presenter.wait_until(lambda: bool(markdown_with(presenter, "Phase:")), 30.0)
    # after_s = 1.5: the lesson moves on to step 5, which resumes breathing.
    assert eventually(lambda: app.lessons.index == 4, 30.0)
    assert eventually(lambda: not app.sim.holding and not app.sim.paused, 30.0)
    assert app.sim.pattern.name == "deep"


def test_without_a_stylus_a_touch_step_says_so_and_fakes_nothing(lecture):
    app, presenter, _follower = lecture()
    assert app.stylus is None
    for _ in range(3):
        press(presenter, "Next step ▶")
    assert eventually(lambda: app.lessons.index == 3, 30.0)
    settle(app)
    assert "runs without the stylus" in app.lessons.touch_note
    assert app.sim.thorax.pressing == ()
    assert app.scheduler.job_errors == 0


def test_the_presenter_can_stop_and_start_a_lesson_from_the_picker(lecture):
    _app, presenter, follower = lecture()
    press(presenter, "Stop the lesson")
    assert follower.wait_until(lambda: bool(markdown_with(follower, "No lesson is running")), 30.0)
    assert not any(name.endswith("/label") for _, name in follower.nodes if "/lesson/" in name)
    presenter.set_value(presenter.find_gui("Lesson file").uuid, "good")
    press(presenter, "Start lesson")
    assert follower.wait_until(lambda: bool(markdown_with(follower, "step 1 of 5")), 30.0)


def test_followers_that_come_and_go_leave_no_lesson_state_behind(lecture, clients):
    app, _presenter, _follower = lecture()
    for _ in range(8):
        clients(app).close()
    assert eventually(lambda: len(app.sessions) == 2, 30.0)
    settle(app)
    assert set(app.lessons.browsers) == set(app.sessions)
