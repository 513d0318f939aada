"""The lesson panel of one browser: picker, step text, quiz, navigation, name and score.

Built in the browser's own ``client.gui`` (never ``server.gui``, see ``server/lecture.py``), in a
folder placed just under the role line. What a browser gets depends on its role:

* presenter (lecture mode): the lesson picker, Previous / Next (buttons and Page Up / Page Down, the
  keys a presentation clicker sends), Stop, the step's text and question, and the class's answers;
* follower (lecture mode): the step's text, the question to answer for itself, its result and
  score, and a name to keep its progress under;
* student (self-paced): all of a follower's, plus its own picker and Previous / Next.

A widget's callback only posts ``run(action, args)``; the lesson runtime checks the role and acts on
the UI thread. Callbacks ignore server-side syncs (``event.client`` is None). Every text shown comes
from ``server/lesson_text.py``, which makes lesson strings inert.
"""

from __future__ import annotations

from collections.abc import Callable

from .lesson_text import Answer, answer_text, quiz_question
from .lessons import Quiz

__all__ = ["NEXT_KEY", "PREVIOUS_KEY", "ROLES", "LessonPanel"]

ROLES = ("presenter", "follower", "student")
# Presentation clickers send Page Down / Page Up; the arrows already scrub the breath.
NEXT_KEY = "pagedown"
PREVIOUS_KEY = "pageup"
NO_LESSON = "(choose a lesson)"


class LessonPanel:
    """The widgets; ``run(action, args)`` posts a lesson action for this browser."""

    def __init__(
        self,
        gui,
        run: Callable[[str, tuple], None],
        *,
        role: str,
        choices: tuple[str, ...],
        order: float | None = None,
        chosen: str | None = None,
    ) -> None:
        if role not in ROLES:
            raise ValueError(f"role={role!r} is not one of {ROLES}")
        self.gui = gui
        self.run = run
        self.role = role
        self._choices = choices
        self._quiz_folder = None
        self._quiz_inputs: list = []
        self._build(order, chosen)

    # --- building ------------------------------------------------------------------------------

    def _on_click(self, handle, action: str, args: Callable[[], tuple] = tuple):
        def clicked(event) -> None:
            if event.client is not None:
                self.run(action, args())

        handle.on_click(clicked)
        return handle

    def _build(self, order: float | None, chosen: str | None) -> None:
        gui = self.gui
        steers = self.role in ("presenter", "student")
        self.folder = gui.add_folder("Lesson", order=order, expand_by_default=True)
        with self.folder:
            if steers:
                options = (NO_LESSON, *self._choices)
                self.picker = gui.add_dropdown(
                    "Lesson file",
                    options,
                    initial_value=chosen if chosen in options else NO_LESSON,
                    hint="Lessons from the lessons folder; checked again when started",
                )
                self._on_click(
                    gui.add_button("Start lesson", hint="Load the chosen lesson and go to its first step"),
                    "load_lesson",
                    lambda: (self.picker.value,),
                )
                self.load_error = gui.add_markdown("", visible=False)
            self.header = gui.add_markdown("")
            self.body = gui.add_markdown("")
            self.numbers = gui.add_markdown("", visible=False)
            self._quiz_anchor = gui.add_markdown("", visible=False)
            self.result = gui.add_markdown("", visible=False)
            if self.role == "presenter":
                self.tally = gui.add_markdown("", visible=False)
            if steers:
                self.previous = self._on_click(
                    gui.add_button("◀ Previous step", hint="Back one step (Page Up)", disabled=True),
                    "previous_step",
                )
                self.next = self._on_click(
                    gui.add_button("Next step ▶", hint="On to the next step (Page Down)", disabled=True),
                    "next_step",
                )
            self.status = gui.add_markdown("", visible=False)
            if self.role != "presenter":
                self.score = gui.add_markdown("", visible=False)
                self.name = gui.add_text(
                    "Your name", "", hint="Type a name to keep your progress and scores on this server"
                )
                self._on_click(
                    gui.add_button("Keep my progress", hint="Saves your step and answers under this name"),
                    "set_name",
                    lambda: (self.name.value,),
                )
                self.name_status = gui.add_markdown("", visible=False)
            if self.role == "presenter":
                self.stop = self._on_click(
                    gui.add_button(
                        "Stop the lesson", hint="Leave the lesson; the view stays as it is", disabled=True
                    ),
                    "stop_lesson",
                )
        if steers:
            for label, key, action in (
                ("Next lesson step", NEXT_KEY, "next_step"),
                ("Previous lesson step", PREVIOUS_KEY, "previous_step"),
            ):
                command = gui.add_command(label, hotkey=key)
                command.on_trigger(lambda event, action=action: self.run(action, ()))

    # --- showing -------------------------------------------------------------------------------

    @staticmethod
    def _text(handle, content: str) -> None:
        if handle.content != content:
            handle.content = content
        visible = bool(content)
        if handle.visible != visible:
            handle.visible = visible

    def show_idle(self, message: str) -> None:
        """No lesson: ``message`` says what to do."""
        self._text(self.header, message)
        self._text(self.body, "")
        self.show_numbers("")
        self._clear_quiz()
        self._text(self.result, "")
        if self.role == "presenter":
            self._text(self.tally, "")
            self.stop.disabled = True
        if self.role != "follower":
            self.previous.disabled = True
            self.next.disabled = True
        self.show_status("")

    def show_step(self, header: str, body: str, *, first: bool, last: bool) -> None:
        self._text(self.header, header)
        self._text(self.body, body)
        if self.role != "follower":
            self.previous.disabled = first
            self.next.disabled = last
        if self.role == "presenter":
            self.stop.disabled = False

    def show_numbers(self, content: str) -> None:
        self._text(self.numbers, content)

    def show_status(self, content: str) -> None:
        self._text(self.status, content)

    def show_load_error(self, content: str) -> None:
        if self.role != "follower":
            self._text(self.load_error, content)

    def show_name_status(self, content: str) -> None:
        if self.role != "presenter":
            self._text(self.name_status, content)

    def show_score(self, content: str) -> None:
        if self.role != "presenter":
            self._text(self.score, content)

    def show_tally(self, content: str) -> None:
        if self.role == "presenter":
            self._text(self.tally, content)

    def set_picker(self, label: str | None) -> None:
        if self.role != "follower":
            options = self.picker.options
            self.picker.value = label if label in options else NO_LESSON

    # --- the quiz ------------------------------------------------------------------------------

    def _clear_quiz(self) -> None:
        if self._quiz_folder is not None:
            self._quiz_folder.remove()
            self._quiz_folder = None
        self._quiz_inputs = []
        self._text(self.result, "")

    def show_quiz(self, quiz: Quiz | None, answer: Answer | None) -> None:
        """Ask ``quiz`` (None: the step has none); ``answer``: this browser's, if it has answered."""
        self._clear_quiz()
        if quiz is None:
            return
        gui = self.gui
        # Inside the lesson folder, just after the anchor: between the step's text and the result.
        with self.folder:
            self._quiz_folder = gui.add_folder("Question", order=self._quiz_anchor.order + 0.5)
        with self._quiz_folder:
            gui.add_markdown(quiz_question(quiz))
            if quiz.kind == "choice" and not quiz.select_all_that_apply:
                for choice in quiz.choices:
                    button = gui.add_button(choice)
                    self._on_click(button, "answer_choice", lambda choice=choice: ((choice,),))
                    self._quiz_inputs.append(button)
            elif quiz.kind == "choice":
                boxes = [gui.add_checkbox(choice, False) for choice in quiz.choices]
                submit = gui.add_button("Submit answer")
                self._on_click(
                    submit,
                    "answer_choice",
                    lambda: (tuple(c for c, box in zip(quiz.choices, boxes) if box.value),),
                )
                self._quiz_inputs += [*boxes, submit]
        if answer is not None:
            self.show_answer(quiz, answer)

    def show_answer(self, quiz: Quiz, answer: Answer) -> None:
        for handle in self._quiz_inputs:
            handle.disabled = True
        self._text(self.result, answer_text(quiz, answer))
