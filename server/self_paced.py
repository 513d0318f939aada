"""Self-paced mode (``ribcage serve --self-paced``): every browser runs its own lesson.

Each student has their own step, camera, view, quiz score and breathing thorax, drawn in their own
``client.scene`` nodes (a bounded-detail :class:`~server.scene.SceneTier`, which shadows the shared
broadcast for that browser only). Nobody presents; every action changes only the caller's own run.

Cost, and the default cap, measured on this 2-core machine while other work shared it
(``python -m bench.self_paced_bench --students 0,4,8``):

* a thorax per student would cost a whole simulation each: building one took 4.9 s, a step 25 ms
  here (6 ms on an idle core, ``ribcage bench thorax``), so at 60 Hz one student would take a
  third of a core to a whole core, and two cores hold two or three;
* instead, the one simulation renders *breath tables* (``server/breath_table.py``): the settled
  shapes at evenly spaced lung volumes of a step's pattern, once per (pattern, parameters,
  exaggeration, held breath), shared by every student on it, each at their own point in the pattern.
  A quiet breath's table took 0.9 s to render (11 entries, 3.8 MB), a deep breath's 6.7 s (32, 11
  MB), once, in the simulation's own process; any number of students then use it;
* what remains per student is streaming their own copy: interpolating a frame from the table
  (0.4 ms) and sending it through their bounded-detail tier (bone fits, and ~150 pose and bone
  messages that viser queues and encodes one by one). Measured with the simulation in its own
  process and raw websocket students in another: about 4 ms of server CPU per student frame, 105-125
  KB/s per student; the server process used 1 % of a core with no student, 47 % with 4 (streams at
  19.7 Hz), 67 % with 8, when the streams fell to 14.8 Hz: the server's Python threads run on one
  core at a time (the GIL), so that is where it saturates.

``DEFAULT_MAX_STUDENTS`` (6, in ``server/lesson_runtime.py``) keeps every student at the full rate
with room left for clicks, connections and table swaps (6 x 11 % of a core at 20 Hz); past it a new
browser is told the class is full, and is let in when a student leaves. ``--max-students`` raises it
on a machine with nothing else to do; past what the server sustains, every student's stream slows
(8 students: 15 frames a second) rather than anything failing.

What a table cannot show is what depends on history rather than lung volume: a stylus press's dent
and its relaxation. That would need a simulation of the student's own; self-paced mode does not run
one, so a step's scripted stylus press happens in lecture mode only.

A step that changes the breathing pattern starts the student's pattern at its beginning (t = 0: the
start of a breath at FRC), so a manoeuvre such as a forced vital capacity is seen from its start.
"""

from __future__ import annotations

import logging
import sqlite3
import time
from dataclasses import dataclass, field

import numpy as np

from .breath_table import BreathKey, BreathTable, BreathTables
from .camera import CameraPose, CameraTween
from .controls import REGION_TITLES
from .labels import LabelLayer
from .lesson_panel import LessonPanel
from .lesson_runtime import DEFAULT_MAX_STUDENTS, LessonDispatch, LessonSetup, QuizClicks, checked_choice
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
)
from .lessons import Lesson, LessonError
from .panels import ChartSet, camera_buttons
from .progress import InvalidName, ProgressStore, normalise_name
from .readouts import ReadoutHistory, chart_data, chart_series, on_pattern_scale
from .scene import SceneTier
from .text import escape_markdown
from .view_state import ViewState

__all__ = ["DEFAULT_MAX_STUDENTS", "STUDENT_RATE_HZ", "SelfPacedLessons", "Student"]

log = logging.getLogger("ribcage.self_paced")

# A student's stream runs at the followers' rate: smooth enough for a breath, a fifth of the frames
# the simulation makes.
STUDENT_RATE_HZ = 20.0
TICK_HZ = 5.0
NUMBERS_EVERY_TICKS = 3
# A student's charts keep this much history (the lecture's shared history keeps 120 s).
HISTORY_S = 60.0
STUDENT_DETAIL = "bounded"
_ACTIONS = frozenset({"load_lesson", "next_step", "previous_step", "answer_choice", "set_name"})
_CAMERA_KEYS = ("1", "2", "3", "4", "5", "6")


def full_message(cap: int) -> str:
    return (
        f"**This self-paced class is full.** {cap} students are working through lessons on this server, "
        f"its limit (`--max-students {cap}`). This page lets you in by itself when someone leaves; "
        f"or ask your teacher to raise the limit."
    )


@dataclass
class Student:
    """One browser's own run of a lesson."""

    session: object
    panel: LessonPanel
    tier: SceneTier
    labels: LabelLayer
    annotations: AnnotationLayer
    charts_folder: object
    history: ReadoutHistory = field(default_factory=lambda: ReadoutHistory(HISTORY_S))
    charts: ChartSet | None = None
    chart_keys: tuple[str, ...] = ()
    lesson: Lesson | None = None
    label: str | None = None
    index: int = 0
    step_started: float = 0.0
    advance_at: float | None = None
    view: ViewState = field(default_factory=ViewState)
    key: BreathKey | None = None
    table: BreathTable | None = None
    pending: BreathKey | None = None
    paused: bool = False
    speed: float = 1.0
    clock: float = 0.0
    last_wall: float = 0.0
    seq: int = 0
    frame: object = None
    shown_table: BreathTable | None = None
    """The table ``frame`` was taken from."""
    answers: dict[int, Answer] = field(default_factory=dict)
    name: str | None = None
    note: str = ""


class SelfPacedLessons:
    presenters_allowed = False

    def __init__(self, app, setup: LessonSetup) -> None:
        self.app = app
        self.setup = setup
        self.cap = setup.max_students if setup.max_students is not None else DEFAULT_MAX_STUDENTS
        self.library = setup.library()
        self.students: dict[int, Student] = {}
        self.waiting: list = []
        # Per browser: its role line (the lesson panel goes just under it) and, while it waits,
        # the "class is full" message.
        self._role_lines: dict[int, object] = {}
        self._full_notes: dict[int, object] = {}
        post = app.scheduler.post
        self.tables = BreathTables(
            app.sim,
            on_ready=lambda key: post(lambda: self._table_ready(key)),
            on_failed=lambda key, message: post(lambda: self._table_failed(key, message)),
        )
        self.dispatch = LessonDispatch(self, _ACTIONS, app.address_of)
        self.clicks = QuizClicks(post, self._clicked)
        self._store: ProgressStore | None = None
        self._tasks: list = []
        self._ticks = 0

    # --- hooks the app calls ---------------------------------------------------------------------

    def start(self) -> None:
        # Nobody watches the shared simulation: it only renders breath tables, between idle steps.
        self.app.sim.set_paused(True)
        self.tables.start()
        if self.setup.lesson is not None:
            self._prepare(self.setup.lesson)
        scheduler = self.app.scheduler
        self._tasks = [
            scheduler.every("self-paced streams", STUDENT_RATE_HZ, self._stream),
            scheduler.every("self-paced lessons", TICK_HZ, self._tick),
        ]

    def stop(self) -> None:
        for task in self._tasks:
            self.app.scheduler.cancel(task)
        self.tables.stop()
        if self._store is not None:
            self._store.close()

    def session_built(self, session) -> None:
        self.students.pop(session.id, None)  # a rebuilt panel starts the browser's run again
        self._role_lines[session.id] = self._reset_panel(session)
        if len(self.students) >= self.cap:
            self.waiting.append(session)
            self._full_notes[session.id] = session.client.gui.add_markdown(
                full_message(self.cap), order=self._role_lines[session.id].order + 0.5
            )
            log.warning("self-paced class full (%d students): client %s waits", self.cap, session.id)
            return
        self._admit(session)

    def session_closed(self, session) -> None:
        self.waiting = [s for s in self.waiting if s.id != session.id]
        self._role_lines.pop(session.id, None)
        self._full_notes.pop(session.id, None)
        if self.students.pop(session.id, None) is None:
            return
        # Its scene and GUI went with the connection; only the server's references remain.
        while self.waiting and len(self.students) < self.cap:
            waiting = self.waiting.pop(0)
            if waiting.id not in self.app.sessions or not self.app._connected(waiting):
                continue
            with waiting.client.atomic():
                note = self._full_notes.pop(waiting.id, None)
                if note is not None:
                    note.remove()
                self._admit(waiting)
            waiting.client.flush()
            log.info("client %s left the queue for a self-paced seat", waiting.id)

    def run(self, session, action: str, args: tuple = ()) -> bool:
        if session.id not in self.students:
            return False
        return self.dispatch.run(session, action, args)

    # --- building a student's page ---------------------------------------------------------------

    def _reset_panel(self, session):
        """Replace the lecture panel ``build_gui`` made (a student has no presenter to follow); the
        new role line's handle."""
        gui = session.client.gui
        gui.reset()
        session.widgets.clear()
        session.controls = None
        session.charts = None
        session.follow = False
        if session.labels is not None:
            # The app's label layer shows the shared view; a student's labels follow their own.
            session.labels.clear()
            session.labels = None
        return gui.add_markdown(
            "**Self-paced lesson.** You work through it at your own pace: your steps, camera and "
            "answers change nothing for anyone else."
        )

    def _admit(self, session) -> None:
        gui = session.client.gui
        chosen = self.library.label_of(self.setup.lesson) if self.setup.lesson is not None else None
        panel = LessonPanel(
            gui,
            lambda action, args: self.app.scheduler.post(lambda: self.run(session, action, args)),
            role="student",
            choices=tuple(self.library.entries()),
            order=self._role_lines[session.id].order + 0.5,
            chosen=chosen,
        )
        charts_folder = gui.add_folder("Charts", expand_by_default=True, visible=False)
        with gui.add_folder("Camera", expand_by_default=False):
            camera_buttons(gui, lambda name: self.app.run_action(session, "camera_preset", (name,)))
        for key, name in zip(_CAMERA_KEYS, ("anterior", "posterior", "left", "right", "superior", "oblique")):
            command = gui.add_command(f"Camera: {name} view", hotkey=key)
            command.on_trigger(
                lambda event, name=name: self.app.run_action(session, "camera_preset", (name,))
            )
        tier = SceneTier(session.client.scene, self.app.model, STUDENT_DETAIL)
        frame = self.app.sim.bus.latest()
        tier.build(ViewState(), frame)
        student = Student(
            session,
            panel,
            tier,
            LabelLayer(session.client.scene, self.app.model),
            AnnotationLayer(session.client.scene, self.app.model),
            charts_folder,
            frame=frame,
            last_wall=time.monotonic(),
        )
        self.students[session.id] = student
        if self.setup.lesson is not None:
            self._begin(student, self.setup.lesson, chosen)
        else:
            panel.show_idle("Choose a lesson and press **Start lesson**.")

    # --- a student's actions (their own run only) -------------------------------------------------

    def load_lesson(self, session, label: str) -> None:
        student = self.students[session.id]
        try:
            lesson = self.library.load(str(label))
        except LessonError as error:
            log.warning("lesson %r refused for client %s:\n%s", label, session.id, error)
            student.panel.show_load_error(load_error_text(str(label), error))
            return
        student.panel.show_load_error("")
        self._begin(student, lesson, str(label))

    def next_step(self, session) -> None:
        student = self.students[session.id]
        if student.lesson is not None and student.index + 1 < len(student.lesson.steps):
            self._enter(student, student.index + 1)

    def previous_step(self, session) -> None:
        student = self.students[session.id]
        if student.lesson is not None and student.index > 0:
            self._enter(student, student.index - 1)

    def answer_choice(self, session, picked) -> None:
        student = self.students[session.id]
        quiz = self._quiz(student)
        ordered = checked_choice(quiz, picked, session.id)
        if ordered is not None:
            self._record(student, Answer(ordered, quiz.is_correct(ordered)))

    def set_name(self, session, raw) -> None:
        student = self.students[session.id]
        try:
            name = normalise_name(str(raw))
        except InvalidName as error:
            student.panel.show_name_status(escape_markdown(str(error)))
            return
        resumed = None
        try:
            store = self._progress()
            if student.lesson is not None:
                # Answers given before the name count too, unless the name had answered already.
                stored = store.answers(name, student.lesson.name)
                for number, answer in student.answers.items():
                    if number not in stored:
                        store.record_answer(name, student.lesson.name, number, answer.text, answer.correct)
                resumed = store.step_of(name, student.lesson.name)
                student.name = name
                self._load_answers(student)
        except (sqlite3.Error, OSError) as error:
            log.error("progress could not be kept for client %s: %s", session.id, error)
            student.panel.show_name_status(escape_markdown(f"Your progress cannot be kept here: {error}"))
            return
        student.name = name
        student.panel.show_name_status(
            f"Progress kept as **{escape_markdown(name)}**: type the same name after a reload to carry on."
        )
        if student.lesson is not None:
            if (
                resumed is not None
                and resumed - 1 != student.index
                and 0 < resumed <= len(student.lesson.steps)
            ):
                self._enter(student, resumed - 1)
            else:
                self._save_step(student)
                self._show(student)

    # --- a student's lesson ----------------------------------------------------------------------

    def _prepare(self, lesson: Lesson) -> None:
        """Queue the breath tables of every step, in step order, so that a student stepping through
        rarely waits (a deep breath's table takes the simulation several seconds)."""
        for state in lesson.states:
            self.tables.request(BreathKey.of(state.breathing))

    def _begin(self, student: Student, lesson: Lesson, label: str | None) -> None:
        self._prepare(lesson)
        student.lesson = lesson
        student.label = label
        student.answers = {}
        student.panel.set_picker(label)
        start = 0
        if student.name is not None:
            try:
                self._load_answers(student)
                stored = self._progress().step_of(student.name, lesson.name)
            except (sqlite3.Error, OSError) as error:
                log.error("progress of client %s not read: %s", student.session.id, error)
                stored = None
            if stored is not None and 0 < stored <= len(lesson.steps):
                start = stored - 1
        self._enter(student, start)

    def _enter(self, student: Student, index: int) -> None:
        lesson = student.lesson
        step = lesson.steps[index]
        state = lesson.states[index]
        student.index = index
        student.step_started = time.monotonic()
        after = step.advance.after_s if step.advance.kind == "after" else None
        student.advance_at = student.step_started + after if after is not None else None
        student.view = student.view.with_changes(**state.view_changes())
        self._set_breathing(student, BreathKey.of(state.breathing), state.breathing)
        if step.camera is not None:
            self._move_camera(student, step.camera)
        student.annotations.show(step.annotations, student.frame)
        self._set_charts(student, state.charts)
        self._show(student)
        self._save_step(student)
        self._sync_clicks()

    def _set_breathing(self, student: Student, key: BreathKey, breathing) -> None:
        previous = student.key
        if previous is None or (previous.pattern, previous.params) != (key.pattern, key.params):
            student.clock = 0.0  # a new pattern starts at its beginning
        student.key = key
        student.paused = bool(breathing.paused)
        student.speed = float(breathing.speed)
        table = self.tables.request(key)
        if table is not None:
            student.table, student.pending, student.note = table, None, ""
        else:
            student.pending = key
            student.note = "*Preparing this step's breathing…*"

    def _move_camera(self, student: Student, move) -> None:
        session = student.session
        shot = camera_shot(move, self.app.model, student.frame, self.app.centre, self.app.radius)
        camera = session.client.camera
        start = CameraPose(np.array(camera.position), np.array(camera.look_at))
        session.tween = CameraTween(start, shot.pose, shot.duration_s, easing=shot.easing)
        camera.up_direction = shot.up
        if shot.fov_rad is not None:
            camera.fov = shot.fov_rad

    def _set_charts(self, student: Student, keys: tuple[str, ...]) -> None:
        if keys == student.chart_keys:
            return
        # A chart set's folders are its own: the whole folder is made again for the new charts.
        order = student.charts_folder.order
        student.charts_folder.remove()
        student.charts = None
        student.chart_keys = keys
        student.charts_folder = student.session.client.gui.add_folder(
            "Charts", order=order, expand_by_default=True, visible=bool(keys)
        )
        if keys:
            with student.charts_folder:
                student.charts = ChartSet(
                    student.session.client.gui,
                    self.app.scheduler.post,
                    keys=keys,
                    selectable=False,
                    series_for=lambda key, student=student: self._series(student, key),
                )

    def _volumes_and_fvc(self, student: Student):
        pattern = student.table.pattern if student.table is not None else self.app.sim.pattern
        fev1, fvc = getattr(pattern, "fev1_ml", None), getattr(pattern, "fvc_ml", None)
        return pattern.volumes, ((float(fev1), float(fvc)) if fev1 is not None and fvc is not None else None)

    def _series(self, student: Student, key: str) -> tuple:
        volumes, fvc = self._volumes_and_fvc(student)
        return chart_series(key, volumes, fvc)

    def _quiz(self, student: Student):
        return student.lesson.steps[student.index].quiz if student.lesson is not None else None

    def _show(self, student: Student) -> None:
        lesson = student.lesson
        step = lesson.steps[student.index]
        panel = student.panel
        panel.show_step(
            step_header(lesson, student.index),
            step_body(step),
            first=student.index == 0,
            last=student.index == len(lesson.steps) - 1,
        )
        panel.show_quiz(step.quiz, student.answers.get(step.number))
        self._show_numbers(student)
        panel.show_status(self._status(student))
        correct = sum(a.correct for a in student.answers.values())
        panel.show_score(score_text(correct, len(student.answers), len(lesson.quizzes)))

    def _show_numbers(self, student: Student) -> None:
        keys = student.lesson.states[student.index].numbers
        frame = student.frame
        readouts = on_pattern_scale(frame.readouts, frame.frc_ml) if frame is not None else {}
        student.panel.show_numbers(numbers_text(keys, readouts) if keys else "")

    def _status(self, student: Student) -> str:
        lesson = student.lesson
        step = lesson.steps[student.index]
        parts = [student.note] if student.note else []
        if student.index == len(lesson.steps) - 1:
            parts.append("*The last step of the lesson.*")
        elif student.advance_at is not None:
            parts.append(f"*Next step in {max(0.0, student.advance_at - time.monotonic()):.0f} s.*")
        elif step.advance.kind == "quiz" and step.number not in student.answers:
            parts.append("*Moves on once you have answered.*")
        return "\n\n".join(parts)

    # --- answers and progress --------------------------------------------------------------------

    def _clicked(self, client_id: int, organ_id: str, region: str | None) -> None:
        student = self.students.get(client_id)
        quiz = self._quiz(student) if student is not None else None
        if quiz is None or quiz.kind != "click":
            return
        spec = self.app.model.specs.get(organ_id)
        name = click_answer_name(
            spec.organ.name if spec else organ_id, REGION_TITLES.get(region) if region else None
        )
        self._record(student, Answer((name,), quiz.is_correct_click(organ_id, region)))

    def _record(self, student: Student, answer: Answer) -> None:
        step = student.lesson.steps[student.index]
        if step.number in student.answers:
            return  # the first answer counts
        student.answers[step.number] = answer
        student.panel.show_answer(step.quiz, answer)
        if (
            step.advance.kind == "quiz"
            and student.advance_at is None
            and student.index + 1 < len(student.lesson.steps)
        ):
            student.advance_at = time.monotonic() + review_seconds(step.quiz)
        if student.name is not None:
            try:
                self._progress().record_answer(
                    student.name, student.lesson.name, step.number, answer.text, answer.correct
                )
            except (sqlite3.Error, OSError) as error:
                log.error("answer of client %s not saved: %s", student.session.id, error)
        correct = sum(a.correct for a in student.answers.values())
        student.panel.show_score(score_text(correct, len(student.answers), len(student.lesson.quizzes)))

    def _load_answers(self, student: Student) -> None:
        stored = self._progress().answers(student.name, student.lesson.name)
        for number, answer in stored.items():
            student.answers[number] = Answer(
                tuple(answer.answer.split(", ")) if answer.answer else (), answer.correct
            )

    def _save_step(self, student: Student) -> None:
        if student.name is None or student.lesson is None:
            return
        try:
            self._progress().save_step(
                student.name, student.lesson.name, student.lesson.steps[student.index].number
            )
        except (sqlite3.Error, OSError) as error:
            log.error("progress of client %s not saved: %s", student.session.id, error)

    def _progress(self) -> ProgressStore:
        if self._store is None:
            self._store = ProgressStore(self.setup.data_dir)
        return self._store

    def _sync_clicks(self) -> None:
        tiers = [
            s.tier
            for s in self.students.values()
            if (quiz := self._quiz(s)) is not None and quiz.kind == "click" and s.tier is not None
        ]
        self.clicks.keep_only(tiers)

    # --- breath tables ---------------------------------------------------------------------------

    def _table_ready(self, key: BreathKey) -> None:
        table = self.tables.get(key)
        if table is None:
            return
        for student in self.students.values():
            if student.pending == key:
                student.table, student.pending, student.note = table, None, ""
                if student.lesson is not None:
                    student.panel.show_status(self._status(student))

    def _table_failed(self, key: BreathKey, message: str) -> None:
        for student in self.students.values():
            if student.pending == key:
                student.pending = None
                student.note = escape_markdown(f"This step's breathing could not be prepared: {message}")
                if student.lesson is not None:
                    student.panel.show_status(self._status(student))

    # --- periodic tasks (UI thread) --------------------------------------------------------------

    def _stream(self) -> None:
        now = time.monotonic()
        for student in list(self.students.values()):
            session = student.session
            elapsed, student.last_wall = now - student.last_wall, now
            table = student.table
            if table is None or not self.app._connected(session):
                continue
            moving = not student.paused and table.key.held is None
            if moving:
                student.clock += elapsed * student.speed
            if moving or student.shown_table is not table:
                # A still student keeps its frame (and seq): the tier then sends nothing.
                student.seq += 1
                student.frame = table.frame_at(
                    student.clock, student.seq, paused=student.paused, speed=student.speed
                )
                student.shown_table = table
                if moving:
                    student.history.add_frame(student.frame)
            with session.client.atomic():
                student.tier.apply_view(student.view)
                student.tier.apply_frame(student.frame)
                student.labels.apply(student.view, student.frame)
                student.annotations.follow(student.frame)
            session.client.flush()

    def _tick(self) -> None:
        self._ticks += 1
        now = time.monotonic()
        for student in list(self.students.values()):
            if student.lesson is None or not self.app._connected(student.session):
                continue
            last = student.index + 1 >= len(student.lesson.steps)
            if student.advance_at is not None and now >= student.advance_at and not last:
                self._enter(student, student.index + 1)
                continue
            with student.session.client.atomic():
                student.panel.show_status(self._status(student))
                if self._ticks % NUMBERS_EVERY_TICKS == 0:
                    self._show_numbers(student)
                    if student.charts is not None:
                        volumes, fvc = self._volumes_and_fvc(student)
                        student.charts.update(
                            lambda key, s=student, v=volumes, f=fvc: chart_data(key, s.history, v, f)
                        )
