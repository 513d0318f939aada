"""Small lessons for the runtime's tests, and helpers to read a wire client's lesson panel."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from server.lesson_runtime import LessonSetup
from server.lessons import load_lesson

__all__ = [
    "KEY",
    "QUIZ_MOVES_ON",
    "lesson_folder",
    "markdown_with",
    "press",
    "saved_lesson",
    "setup_for",
    "with_step_text",
]

KEY = "lesson-key-42"

# Five steps: each moves the camera somewhere else and changes what is visible, so a test can tell
# the steps apart from what a browser is sent. The quiz steps advance on a click: the tests step
# by hand, and the default (move on a few seconds after everyone answered) raced them on a slow
# machine. QUIZ_MOVES_ON tests that default.
GOOD = """
title = "Test lesson"
audience = "tests"
language = "en"

[[step]]
title = "Front"
text = "The **ribs** from the front."
[step.camera]
preset = "anterior"
duration_s = 0.3
[step.view]
hide = ["lungs"]
[[step.annotation]]
text = "Third rib"
at = "rib_L03"
arrow_to = [-0.03, 0.09, -0.07]

[[step]]
title = "Left"
text = "Now from the left."
advance = "click"
[step.camera]
preset = "left"
duration_s = 0.3
[step.view]
show = ["lungs"]
highlight = ["rib_L03"]
[step.quiz]
kind = "choice"
question = "Which is right?"
choices = ["A", "B", "C"]
answers = ["B"]
explanation = "B is right."

[[step]]
title = "Right"
text = "And from the right."
advance = "click"
[step.camera]
preset = "right"
duration_s = 0.3
[step.quiz]
kind = "click"
question = "Click the right middle lobe."
answers = ["lung_R_middle"]
explanation = "The small middle lobe."

[[step]]
title = "Hold"
text = "Held at total lung capacity."
advance = { after_s = 1.5 }
[step.breathing]
pattern = "deep"
inspiration = 1.0
exaggeration = 3
[step.readouts]
numbers = ["lung_volume_ml", "phase"]
[step.stylus]
organ = "lung_L"
depth_mm = 5
duration_s = 1

[[step]]
title = "Breathe"
text = "Breathing again."
[step.breathing]
paused = false
"""

# A quiz step with the default advance: it moves on by itself once every follower (lecture) or
# the student (self-paced) has answered, after time to read the explanation.
QUIZ_MOVES_ON = """
title = "Quiz moves on"
audience = "tests"
language = "en"

[[step]]
title = "Ask"
[step.quiz]
kind = "choice"
question = "Which is right?"
choices = ["A", "B"]
answers = ["A"]
explanation = "A is right."

[[step]]
title = "After"
text = "The next step."
"""

# Refused when loaded: the message names the problem, and its text must reach the GUI escaped.
BROKEN = """
title = "Broken"
audience = "tests"
language = "en"

[[step]]
title = "Bad camera"
[step.camera]
preset = "<b>front</b>"
"""


def with_step_text(lesson, index: int, text: str):
    """``lesson`` with step ``index``'s text replaced, unchecked: what the runtime must survive if a
    lesson ever reached it without ``ribcage lesson check`` (which refuses HTML)."""
    steps = list(lesson.steps)
    steps[index] = dataclasses.replace(steps[index], text=text)
    return dataclasses.replace(lesson, steps=tuple(steps))


def lesson_folder(root: Path) -> Path:
    folder = root / "lessons"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "good.toml").write_text(GOOD, encoding="utf-8")
    (folder / "broken.toml").write_text(BROKEN, encoding="utf-8")
    return folder


def saved_lesson(root: Path, text: str, name: str):
    """``text`` written to ``root/lessons/name.toml`` and loaded, for ``setup_for(root, lesson=...)``."""
    path = lesson_folder(root) / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return load_lesson(path)


def setup_for(root: Path, **options) -> LessonSetup:
    folder = lesson_folder(root)
    options.setdefault("lesson", load_lesson(folder / "good.toml"))
    return LessonSetup(folders=(folder,), data_dir=root / "data", **options)


def markdown_with(client, text: str) -> list[str]:
    """Every markdown element's content in ``client``'s panel that contains ``text``."""
    with client._condition:
        contents = [
            e.props.get("_markdown", "") for e in client.gui.values() if e.kind == "GuiMarkdownMessage"
        ]
    return [content for content in contents if text in content]


def press(client, label: str) -> None:
    """Click the button labelled ``label`` in ``client``'s panel (waiting for it to arrive)."""
    client.click(client.wait_gui(label, "GuiButtonMessage").uuid)
