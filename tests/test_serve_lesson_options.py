"""``ribcage serve``'s lesson options are checked before anything is built (no thorax, no port)."""

from __future__ import annotations

import pytest

from server.cli import main


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--lesson", "tuor"],
            "--lesson tuor: the lesson cannot run:\ntuor: no lesson by that name; did you mean 'tour'?",
        ),
        (
            ["--lesson", "tests/data/lessons_broken/images.toml"],
            'images.toml: step 1 ("A spirogram"): text: image \'![a spirogram]',
        ),
        (["--max-students", "3"], "--max-students needs --self-paced"),
        (["--self-paced", "--max-students", "0"], "--max-students 0: at least one student"),
    ],
)
def test_a_lesson_that_cannot_run_stops_serve_with_the_reason(argv, message, capsys):
    assert main(["serve", *argv]) == 2
    assert message in capsys.readouterr().err
