"""Running lessons in the viewer: what lecture and self-paced mode share.

``RibcageApp(lessons=LessonSetup(...))`` makes the app build one runtime (``setup.runtime(app)``):
:class:`~server.lecture_lessons.LectureLessons` by default, where the presenter steps one lesson for
everyone, or :class:`~server.self_paced.SelfPacedLessons`, where every browser runs its own. The app
calls four hooks on it, all on the UI thread: ``start()``, ``session_built(session)`` after a
browser's panel is (re)built, ``session_closed(session)`` and ``stop()``; and it asks
``presenters_allowed`` when a browser connects.

This module holds the pieces both use:

* :class:`LessonLibrary`: the lessons a picker offers, each loaded (and so checked) afresh when
  chosen, so a lesson edited between classes is checked again and a broken one is refused with its
  problems while whatever ran before goes on;
* :class:`LessonDispatch`: the one place a browser's lesson action is checked and run, following
  ``server/actions.py``: an action marked :func:`~server.actions.shared` changes what everyone sees
  and is refused (counted, logged with the browser's address, and told) unless the caller presents;
* :class:`QuizClicks`: "click the structure" answers, from viser click bindings on the organ meshes
  of the scene tiers that browsers see;
* :func:`apply_breathing`: a step's breathing, through the same simulation calls the GUI controls
  make, so it drives a :class:`~server.sim_process.SimProcess` and a test's
  :class:`~server.sim_loop.SimLoop` alike.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .lessons import LESSONS_DIR, BreathingState, Lesson, LessonError, Problem, find_lessons, load_lesson

__all__ = [
    "DEFAULT_MAX_STUDENTS",
    "MAX_STUDENTS_MEASUREMENT",
    "LessonDispatch",
    "LessonLibrary",
    "LessonSetup",
    "QuizClicks",
    "apply_breathing",
]

log = logging.getLogger("ribcage.lecture")

# Self-paced mode's default cap on concurrent students, from the measurement in server/self_paced.py
# (python -m bench.self_paced_bench). Kept here, with the sentence the command's help prints, so that
# `ribcage --help` imports no viewer.
DEFAULT_MAX_STUDENTS = 6
# "%%": argparse formats help text with %.
MAX_STUDENTS_MEASUREMENT = (
    "measured on a 2-core machine: each student's own stream costs about 4 ms of server CPU a frame, "
    "11 %% of a core at 20 frames/s, and the server's Python runs on one core at a time; 4 students "
    "kept 20 frames/s at 47 %% of a core, 8 fell to 15 frames/s"
)


@dataclass(frozen=True)
class LessonSetup:
    """How an app runs lessons (``ribcage serve --lesson NAME [--self-paced [--max-students N]]``).

    Args:
        lesson: a loaded lesson to start at once (the command line checks it before the thorax is
            built); None starts with the picker only.
        folders: folders whose ``*.toml`` the picker offers (the lesson's own folder is added).
        self_paced: every browser runs its own copy of the lesson (``server/self_paced.py``).
        max_students: self-paced only: concurrent students; a browser past it gets a message.
        data_dir: where progress is kept (``server/progress.py``); None: ``$RIBCAGE_DATA_DIR`` or
            ``~/.local/share/ribcage``, created only once a student enters a name.
    """

    lesson: Lesson | None = None
    folders: tuple[Path, ...] = (LESSONS_DIR,)
    self_paced: bool = False
    max_students: int | None = None
    data_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.max_students is not None and self.max_students < 1:
            raise ValueError(f"max_students={self.max_students!r} must be at least 1")

    def runtime(self, app):
        """The runtime for ``app`` (imported here: each mode pulls in only what it needs)."""
        if self.self_paced:
            from .self_paced import SelfPacedLessons

            return SelfPacedLessons(app, self)
        from .lecture_lessons import LectureLessons

        return LectureLessons(app, self)

    def library(self) -> LessonLibrary:
        folders = list(self.folders)
        if self.lesson is not None and self.lesson.path is not None:
            folders.append(self.lesson.path.parent)
        return LessonLibrary(folders)


class LessonLibrary:
    """The lesson files a picker offers, by label (the file's stem; "stem (folder)" on a clash)."""

    def __init__(self, folders) -> None:
        self.folders = tuple(dict.fromkeys(Path(folder).resolve() for folder in folders))

    def entries(self) -> dict[str, Path]:
        found: dict[str, Path] = {}
        for folder in self.folders:
            for path in find_lessons(folder):
                label = path.stem if path.stem not in found else f"{path.stem} ({folder.name})"
                found.setdefault(label, path)
        return found

    def label_of(self, lesson: Lesson) -> str | None:
        for label, path in self.entries().items():
            if lesson.path is not None and path.resolve() == lesson.path.resolve():
                return label
        return None

    def load(self, label: str) -> Lesson:
        """The lesson behind ``label``, read and checked now; :class:`LessonError` if it cannot run."""
        path = self.entries().get(label)
        if path is None:
            raise LessonError([Problem(label, "no such lesson in the lessons folder (was it renamed?)")])
        return load_lesson(path)


# --- role-checked actions -----------------------------------------------------------------------


@dataclass
class LessonDispatch:
    """Runs ``handler.<action>(session, *args)``; an action marked ``shared`` needs a presenter.

    ``handler`` is the runtime; only the names in ``actions`` can be called, so a forged action name
    reaches nothing else.
    """

    handler: object
    actions: frozenset[str]
    address_of: Callable[[int], str]
    refused: int = 0
    unknown: int = 0

    def run(self, session, action: str, args: tuple = ()) -> bool:
        if action not in self.actions:
            self.unknown += 1
            log.warning("unknown lesson action %r from client %s", action, session.id)
            return False
        method = getattr(self.handler, action)
        if getattr(method, "shared", False) and not session.presenter:
            self.refused += 1
            log.warning(
                "refused lesson action %s from client %s (%s): only a presenter may change the lecture",
                action,
                session.id,
                self.address_of(session.id),
            )
            session.notify("Only the presenter can change that.", "This browser is following the lecture.")
            return False
        method(session, *args)
        return True


# --- click-the-structure answers ----------------------------------------------------------------


class QuizClicks:
    """Click bindings on every organ mesh of the given scene tiers, while a click quiz is asked.

    viser calls a binding on its thread pool with the clicking browser's id; ``on_click(client_id,
    organ_id, region)`` is posted to the UI thread from there. A grouped organ's meshes are its face
    regions (a lung's lobes, the diaphragm's parts), so the region clicked comes with the organ.
    """

    def __init__(self, post: Callable[[Callable[[], None]], None], on_click) -> None:
        self._post = post
        self._on_click = on_click
        self._bound: dict[int, tuple[object, list]] = {}

    def _binding(self, organ_id: str, region: str | None):
        def clicked(event) -> None:
            client_id = event.client_id
            self._post(lambda: self._on_click(client_id, organ_id, region))

        return clicked

    def bind(self, tier) -> None:
        if tier is None or id(tier) in self._bound or not tier.built:
            return
        bindings = []
        for handle, organ_id, region in tier.part_handles():
            callback = self._binding(organ_id, region)
            handle.on_click(callback)
            bindings.append((handle, callback))
        self._bound[id(tier)] = (tier, bindings)

    def keep_only(self, tiers) -> None:
        """Bind ``tiers`` and drop the bindings of every other tier (a presenter's tier may have
        been replaced since: a display preset or stream detail change rebuilds it)."""
        wanted = {id(tier): tier for tier in tiers if tier is not None and tier.built}
        for key in list(self._bound):
            if key not in wanted:
                self._unbind(key)
        for tier in wanted.values():
            self.bind(tier)

    def clear(self) -> None:
        for key in list(self._bound):
            self._unbind(key)

    def _unbind(self, key: int) -> None:
        tier, bindings = self._bound.pop(key)
        if not tier.built:
            return  # its nodes are gone, and their bindings with them
        for handle, callback in bindings:
            try:
                handle.remove_click_callback(callback)
            except Exception:  # a removed node: nothing left to unbind
                log.debug("unbinding a click failed", exc_info=True)

    @property
    def active(self) -> bool:
        return bool(self._bound)


# --- breathing ------------------------------------------------------------------------------------


def apply_breathing(app, wanted: BreathingState) -> None:
    """Make the shared simulation breathe as ``wanted`` says, changing only what differs, through
    the calls the presenter's controls make (``ValueError`` from the simulation propagates)."""
    sim = app.sim
    params = dict(wanted.params)
    same_pattern = sim.pattern.name == wanted.pattern and dict(app.explicit) == params
    # A held breath is released by setting the pattern again (Thorax.set_pattern resumes).
    if not same_pattern or (sim.holding and wanted.held_inspiration is None):
        sim.command("set_pattern", wanted.pattern, **params)
        app.explicit = params
        app.error = None
        app.scrub_origin = None
        app.pattern_changed()
    if abs(sim.exaggeration - wanted.exaggeration) > 1e-9:
        sim.command("set_exaggeration", float(wanted.exaggeration))
    if abs(sim.speed - wanted.speed) > 1e-9:
        sim.set_speed(float(wanted.speed))
    if wanted.held_inspiration is not None:
        sim.set_paused(True)
        sim.command("set_inspiration", float(wanted.held_inspiration), settle=True)
    elif sim.paused != wanted.paused:
        sim.set_paused(bool(wanted.paused))


def checked_choice(quiz, picked, session_id: int) -> tuple[str, ...] | None:
    """A choice quiz's answer from a browser, in the quiz's order, or None (logged) when it is not one:
    a forged or stale message may name choices the question does not have."""
    if quiz is None or quiz.kind != "choice":
        return None
    chosen = tuple(str(choice) for choice in (picked if isinstance(picked, (list, tuple)) else (picked,)))
    if not chosen or not set(chosen) <= set(quiz.choices):
        log.warning("client %s sent an answer that is not among the choices: %r", session_id, chosen)
        return None
    return tuple(choice for choice in quiz.choices if choice in chosen)
