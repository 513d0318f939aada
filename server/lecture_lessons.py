"""Lecture mode: the presenter steps one lesson and every browser sees the same step.

Who owns what (all on the UI thread):

* this runtime owns the lesson, the step in force, when the step started and when it will advance,
  and the class's quiz answers (step -> browser -> :class:`~server.lesson_text.Answer`);
* a step's view and breathing go into the app's shared state (``app.view_state``, the simulation),
  exactly as the presenter's own controls would set them, so followers' scenes change through the
  broadcast stream and the presenter's controls show the new values;
* a step's camera move is a tween on each presenter's camera; followers that follow the presenter
  copy it (``RibcageApp._update_cameras``), so their cameras move with it; the field of view and the
  up direction, which following does not copy, are set on every following browser;
* each browser keeps its own panel, annotations and answers (:class:`Browser`); annotations are
  drawn in its ``client.scene`` at its own label scale.

Every action that changes the lecture (load, next, previous, stop) is ``shared``: the dispatcher
re-checks that the caller presents, so a follower forging one changes nothing and is logged. Quiz
answers and names change only the caller's own record. Timed steps and steps that end on the
class's answers advance by themselves.
"""

from __future__ import annotations

import logging
import sqlite3
import time
from dataclasses import dataclass, field

import numpy as np

from .actions import shared
from .camera import CameraPose, CameraTween
from .controls import REGION_TITLES
from .lesson_panel import LessonPanel
from .lesson_runtime import LessonDispatch, LessonSetup, QuizClicks, apply_breathing, checked_choice
from .lesson_scene import AnnotationLayer, camera_shot
from .lesson_text import (
    Answer,
    click_answer_name,
    load_error_text,
    numbers_text,
    review_seconds,
    score_text,
    step_body,
    step_header,
    tally_text,
)
from .lessons import Lesson, LessonError
from .progress import InvalidName, ProgressStore, normalise_name
from .readouts import CHARTS
from .text import escape_markdown

__all__ = ["Browser", "LectureLessons"]

log = logging.getLogger("ribcage.lecture")

TICK_HZ = 5.0
# Numbers beside the text change every frame; the panel shows them at this rate.
NUMBERS_EVERY_TICKS = 3
_ACTIONS = frozenset(
    {"load_lesson", "next_step", "previous_step", "stop_lesson", "answer_choice", "set_name"}
)


@dataclass
class Browser:
    """One browser's share of the lesson: its panel, its annotations and the name it gave."""

    session: object
    panel: LessonPanel
    annotations: AnnotationLayer
    name: str | None = None
    chart_shown: tuple[str, ...] = field(default=())


def _label_scale(session) -> float:
    labels = getattr(session, "labels", None)
    return float(labels.scale) if labels is not None else 1.0


class LectureLessons:
    presenters_allowed = True

    def __init__(self, app, setup: LessonSetup) -> None:
        self.app = app
        self.setup = setup
        self.library = setup.library()
        self.lesson: Lesson | None = None
        self.label: str | None = None
        self.index = 0
        self.step_started = 0.0
        self.advance_at: float | None = None
        self.answers: dict[int, dict[int, Answer]] = {}
        self.browsers: dict[int, Browser] = {}
        self.load_error = ""
        self.touch_note = ""
        self.dispatch = LessonDispatch(self, _ACTIONS, app.address_of)
        self.clicks = QuizClicks(app.scheduler.post, self._clicked)
        self._store: ProgressStore | None = None
        self._ticks = 0
        self._task = None

    # --- hooks the app calls (UI thread, except start) ----------------------------------------------

    def start(self) -> None:
        self._task = self.app.scheduler.every("lesson", TICK_HZ, self._tick)
        if self.setup.lesson is not None:
            lesson = self.setup.lesson
            self.app.scheduler.post(lambda: self._begin(lesson, self.library.label_of(lesson)))

    def stop(self) -> None:
        if self._task is not None:
            self.app.scheduler.cancel(self._task)
        if self._store is not None:
            self._store.close()

    def session_built(self, session) -> None:
        old = self.browsers.pop(session.id, None)
        if old is not None:
            old.annotations.clear()
        gui = session.client.gui
        role_line = session.widgets.get("role")
        panel = LessonPanel(
            gui,
            lambda action, args: self.app.scheduler.post(lambda: self.run(session, action, args)),
            role="presenter" if session.presenter else "follower",
            choices=tuple(self.library.entries()),
            order=role_line.order + 0.5 if role_line is not None else None,
            chosen=self.label,
        )
        browser = Browser(
            session, panel, AnnotationLayer(session.client.scene, self.app.model, _label_scale(session))
        )
        if old is not None:
            browser.name = old.name
        self.browsers[session.id] = browser
        panel.show_load_error(self.load_error if session.presenter else "")
        if self.lesson is None:
            self._show_idle(browser)
            return
        self._show(browser)
        self._place_late_camera(session)

    def session_closed(self, session) -> None:
        browser = self.browsers.pop(session.id, None)
        if browser is not None:
            browser.annotations.clear()
        # A follower who leaves no longer holds up a step that waits for the class's answers.
        self._check_answered()

    def run(self, session, action: str, args: tuple = ()) -> bool:
        """Run a lesson action for ``session`` (what the panel's widgets and hotkeys post)."""
        if session.id not in self.app.sessions:
            return False
        return self.dispatch.run(session, action, args)

    # --- presenter actions ----------------------------------------------------------------------

    @shared
    def load_lesson(self, session, label: str) -> None:
        try:
            lesson = self.library.load(str(label))
        except LessonError as error:
            log.warning("lesson %r refused for client %s:\n%s", label, session.id, error)
            self._show_load_error(load_error_text(str(label), error))
            return
        self.app.lead_id = session.id
        self._show_load_error("")
        self._begin(lesson, str(label))

    @shared
    def next_step(self, session) -> None:
        if self.lesson is not None and self.index + 1 < len(self.lesson.steps):
            self.app.lead_id = session.id
            self._enter(self.index + 1)

    @shared
    def previous_step(self, session) -> None:
        if self.lesson is not None and self.index > 0:
            self.app.lead_id = session.id
            self._enter(self.index - 1)

    @shared
    def stop_lesson(self, session) -> None:
        if self.lesson is None:
            return
        log.info("client %s stopped the lesson %s", session.id, self.lesson.name)
        self.lesson = None
        self.label = None
        self.clicks.clear()
        for browser in self.browsers.values():
            browser.annotations.clear()
            self._show_idle(browser)

    # --- every browser's own actions ------------------------------------------------------------

    def answer_choice(self, session, picked) -> None:
        quiz = self._quiz()
        ordered = checked_choice(quiz, picked, session.id)
        if ordered is not None:
            self._record(session, Answer(ordered, quiz.is_correct(ordered)))

    def set_name(self, session, raw) -> None:
        browser = self.browsers.get(session.id)
        if browser is None:
            return
        try:
            name = normalise_name(str(raw))
        except InvalidName as error:
            browser.panel.show_name_status(escape_markdown(str(error)))
            return
        browser.name = name
        try:
            self._save_browser(browser)
        except (sqlite3.Error, OSError) as error:
            log.error("progress could not be saved for client %s: %s", session.id, error)
            browser.name = None
            browser.panel.show_name_status(escape_markdown(f"Your progress cannot be kept here: {error}"))
            return
        browser.panel.show_name_status(
            f"Progress kept as **{escape_markdown(name)}**: type the same name after a reload to get it back."
        )
        self._show_score(browser)

    # --- the lesson ------------------------------------------------------------------------------

    def _begin(self, lesson: Lesson, label: str | None) -> None:
        self.lesson = lesson
        self.label = label
        self.answers = {}
        log.info("lesson %s started (%d steps)", lesson.name, len(lesson.steps))
        for browser in self.browsers.values():
            browser.panel.set_picker(label)
        self._enter(0)

    def _enter(self, index: int) -> None:
        app = self.app
        lesson = self.lesson
        step = lesson.steps[index]
        state = lesson.states[index]
        self.index = index
        self.step_started = time.monotonic()
        after = step.advance.after_s if step.advance.kind == "after" else None
        self.advance_at = self.step_started + after if after is not None else None
        app.set_view_state(app.view_state.with_changes(**state.view_changes()))
        try:
            apply_breathing(app, state.breathing)
        except ValueError as error:
            # A checked lesson should never get here; if the model refuses, the lecture goes on.
            log.error("%s of %s: breathing not applied: %s", step.label, lesson.name, error)
            app.error = str(error)
        if step.camera is not None:
            self._move_cameras(step.camera)
        self.touch_note = self._touch(step)
        for browser in self.browsers.values():
            self._show(browser)
        app.shared_changed()
        self._sync_clicks()
        self._save_steps()

    def _quiz(self):
        return self.lesson.steps[self.index].quiz if self.lesson is not None else None

    def _touch(self, step) -> str:
        """Press the stylus as the step says, if this server has one (a note for the presenter)."""
        if step.stylus is None or not hasattr(self.app, "scripted_touch"):
            return ""
        try:
            self.app.scripted_touch(step.stylus)
        except ValueError as error:
            log.warning("%s: scripted stylus press not made: %s", step.label, error)
            return f"The step's stylus press could not be made: {escape_markdown(str(error))}"
        return ""

    # --- cameras ---------------------------------------------------------------------------------

    def _move_cameras(self, move, *, only=None) -> None:
        app = self.app
        shot = camera_shot(move, app.model, app.sim.bus.latest(), app.centre, app.radius)
        sessions = [only] if only is not None else list(app.sessions.values())
        presenters = [s for s in app.sessions.values() if s.presenter]
        for session in sessions:
            following = not session.presenter and session.follow
            if session.presenter or (following and not presenters):
                camera = session.client.camera
                start = CameraPose(np.array(camera.position), np.array(camera.look_at))
                session.tween = CameraTween(start, shot.pose, shot.duration_s, easing=shot.easing)
            if session.presenter or following:
                # Following copies position and look-at only; the lens and the up go to each browser.
                camera = session.client.camera
                camera.up_direction = shot.up
                if shot.fov_rad is not None:
                    camera.fov = shot.fov_rad

    def _place_late_camera(self, session) -> None:
        """A browser arriving mid-lesson gets the camera the lesson has set by now."""
        if not session.presenter and self.app.presenters():
            return  # it follows the presenter's camera
        for index in range(self.index, -1, -1):
            move = self.lesson.steps[index].camera
            if move is not None:
                self._move_cameras(move, only=session)
                return

    # --- what each browser shows -----------------------------------------------------------------

    def _show_idle(self, browser: Browser) -> None:
        if browser.session.presenter:
            message = "No lesson is running. Choose one and press **Start lesson**."
        else:
            message = "No lesson is running; the presenter can start one."
        browser.panel.show_idle(message)
        browser.panel.show_score("")

    def _show(self, browser: Browser) -> None:
        lesson = self.lesson
        step = lesson.steps[self.index]
        state = lesson.states[self.index]
        panel = browser.panel
        panel.show_step(
            step_header(lesson, self.index),
            step_body(step),
            first=self.index == 0,
            last=self.index == len(lesson.steps) - 1,
        )
        panel.show_quiz(step.quiz, self.answers.get(step.number, {}).get(browser.session.id))
        panel.show_numbers(
            numbers_text(state.numbers, self.app.history.latest or {}) if state.numbers else ""
        )
        panel.show_status(self._status_text())
        self._show_tally(browser)
        self._show_score(browser)
        browser.annotations.show(step.annotations, self.app.sim.bus.latest())
        self._show_charts(browser, state.charts)

    def _show_charts(self, browser: Browser, charts: tuple[str, ...]) -> None:
        charts_widget = getattr(browser.session, "charts", None)
        if (
            not charts
            or charts_widget is None
            or charts_widget.selector is None
            or charts == browser.chart_shown
        ):
            return
        # A follower's panel holds one chart: it switches to the step's first.
        key = charts[0]
        charts_widget.show_only(key)
        charts_widget.selector.value = CHARTS[key].title
        browser.chart_shown = charts

    def _show_tally(self, browser: Browser) -> None:
        quiz = self._quiz()
        if not browser.session.presenter:
            return
        if quiz is None:
            browser.panel.show_tally(self.touch_note)
            return
        answers = self.answers.get(self.lesson.steps[self.index].number, {})
        text = tally_text(quiz, answers, len(self.app.sessions))
        browser.panel.show_tally("\n\n".join(t for t in (text, self.touch_note) if t))

    def _show_score(self, browser: Browser) -> None:
        if browser.session.presenter or self.lesson is None:
            return
        quizzes = len(self.lesson.quizzes)
        stored = None
        if browser.name is not None and self._store is not None:
            try:
                stored = self._store.answers(browser.name, self.lesson.name)
            except (sqlite3.Error, OSError) as error:
                log.error("scores of client %s not read: %s", browser.session.id, error)
        if stored is not None:
            correct, answered = sum(a.correct for a in stored.values()), len(stored)
        else:
            mine = [
                by_browser[browser.session.id]
                for by_browser in self.answers.values()
                if browser.session.id in by_browser
            ]
            correct, answered = sum(a.correct for a in mine), len(mine)
        browser.panel.show_score(score_text(correct, answered, quizzes))

    def _show_load_error(self, text: str) -> None:
        self.load_error = text
        for browser in self.browsers.values():
            if browser.session.presenter:
                browser.panel.show_load_error(text)

    def _status_text(self) -> str:
        lesson = self.lesson
        step = lesson.steps[self.index]
        last = self.index == len(lesson.steps) - 1
        if self.advance_at is not None and not last:
            remaining = max(0.0, self.advance_at - time.monotonic())
            return f"*Next step in {remaining:.0f} s.*"
        if last:
            return "*The last step of the lesson.*"
        if step.advance.kind == "quiz":
            return "*Moves on once the class has answered.*"
        return ""

    # --- quiz answers ----------------------------------------------------------------------------

    def _clicked(self, client_id: int, organ_id: str, region: str | None) -> None:
        session = self.app.sessions.get(client_id)
        quiz = self._quiz()
        if session is None or quiz is None or quiz.kind != "click":
            return
        spec = self.app.model.specs.get(organ_id)
        name = click_answer_name(
            spec.organ.name if spec else organ_id, REGION_TITLES.get(region) if region else None
        )
        self._record(session, Answer((name,), quiz.is_correct_click(organ_id, region)))

    def _record(self, session, answer: Answer) -> None:
        step = self.lesson.steps[self.index]
        answers = self.answers.setdefault(step.number, {})
        if session.id in answers:
            return  # one answer per browser per step: the first counts
        answers[session.id] = answer
        browser = self.browsers.get(session.id)
        if browser is not None:
            browser.panel.show_answer(step.quiz, answer)
            if browser.name is not None:
                try:
                    self._progress().record_answer(
                        browser.name, self.lesson.name, step.number, answer.text, answer.correct
                    )
                except (sqlite3.Error, OSError) as error:
                    log.error("answer of client %s not saved: %s", session.id, error)
            self._show_score(browser)
        for other in self.browsers.values():
            self._show_tally(other)
        self._check_answered()

    def _check_answered(self) -> None:
        if self.lesson is None or self.advance_at is not None:
            return
        step = self.lesson.steps[self.index]
        if step.quiz is None or step.advance.kind != "quiz":
            return
        answered = self.answers.get(step.number, {})
        followers = [s for s in self.app.sessions.values() if not s.presenter]
        everyone = all(s.id in answered for s in followers) if followers else bool(answered)
        if answered and everyone:
            self.advance_at = time.monotonic() + review_seconds(step.quiz)

    def _sync_clicks(self) -> None:
        quiz = self._quiz()
        if quiz is None or quiz.kind != "click":
            self.clicks.clear()
            return
        tiers = [self.app.broadcast] + [s.tier for s in self.app.sessions.values()]
        self.clicks.keep_only(tiers)

    # --- progress --------------------------------------------------------------------------------

    def _progress(self) -> ProgressStore:
        if self._store is None:
            self._store = ProgressStore(self.setup.data_dir)
        return self._store

    def _save_browser(self, browser: Browser) -> None:
        store = self._progress()
        if self.lesson is None:
            return
        store.save_step(browser.name, self.lesson.name, self.lesson.steps[self.index].number)
        for number, by_browser in self.answers.items():
            answer = by_browser.get(browser.session.id)
            if answer is not None:
                store.record_answer(browser.name, self.lesson.name, number, answer.text, answer.correct)

    def _save_steps(self) -> None:
        named = [b for b in self.browsers.values() if b.name is not None]
        if not named:
            return
        try:
            for browser in named:
                self._progress().save_step(
                    browser.name, self.lesson.name, self.lesson.steps[self.index].number
                )
        except (sqlite3.Error, OSError) as error:
            log.error("lesson progress not saved: %s", error)

    # --- the periodic task (UI thread) -----------------------------------------------------------

    def _tick(self) -> None:
        if self.lesson is None:
            return
        self._ticks += 1
        now = time.monotonic()
        if self.advance_at is not None and now >= self.advance_at and self.index + 1 < len(self.lesson.steps):
            self._enter(self.index + 1)
            return
        frame = self.app.sim.bus.latest()
        state = self.lesson.states[self.index]
        status = self._status_text()
        numbers = self._ticks % NUMBERS_EVERY_TICKS == 0 and state.numbers
        text = numbers_text(state.numbers, self.app.history.latest or {}) if numbers else ""
        for browser in list(self.browsers.values()):
            if not self.app._connected(browser.session):
                continue
            with browser.session.client.atomic():
                browser.panel.show_status(status)
                if numbers:
                    browser.panel.show_numbers(text)
                browser.annotations.follow(frame)
        self._sync_clicks()
