"""`ribcage lesson check FILE...`: exit status 0 only when every lesson is valid, one line per problem."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.cli import main
from server.lessons import LESSONS_DIR, find_lessons

BROKEN = Path(__file__).parent / "data" / "lessons_broken"

VALID = """title = "Small"
audience = "tests"
language = "en"

[[step]]
title = "Only step"
text = "Read this."
[step.camera]
preset = "anterior"
"""


def run(capsys, *arguments: str) -> tuple[int, list[str], str]:
    status = main(["lesson", "check", *arguments])
    captured = capsys.readouterr()
    return status, captured.out.splitlines(), captured.err


def test_a_valid_lesson_exits_0_with_one_ok_line(tmp_path, capsys):
    path = tmp_path / "small.toml"
    path.write_text(VALID, encoding="utf-8")
    assert run(capsys, str(path)) == (0, [f"{path}: ok (1 step, 0 quizzes, about 1 min)"], "")


def test_every_shipped_lesson_checks_by_name(capsys):
    names = [path.stem for path in find_lessons()]
    status, lines, _ = run(capsys, *names)
    assert status == 0
    assert [line.split(": ok (")[0] for line in lines] == [
        str(LESSONS_DIR / f"{name}.toml") for name in names
    ]


def test_a_broken_lesson_exits_1_with_each_problem_on_its_own_line(capsys):
    path = BROKEN / "missing.toml"
    status, lines, _ = run(capsys, str(path))
    assert status == 1
    assert lines == [
        f"{path}: title: required key is missing",
        f"{path}: audience: required key is missing (who the lesson is for)",
        f"{path}: language: 'English' is not a language tag such as 'en' or 'en-GB'",
        f"{path}: step: required key is missing (a lesson needs at least one [[step]])",
    ]


def test_one_broken_lesson_among_valid_ones_fails_the_run_and_all_are_checked(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text(VALID, encoding="utf-8")
    syntax = BROKEN / "syntax.toml"
    status, lines, _ = run(capsys, str(syntax), str(good))
    assert status == 1
    assert lines == [
        f"{syntax}: line 5, column 14: invalid TOML: Invalid value",
        f"{good}: ok (1 step, 0 quizzes, about 1 min)",
    ]


def test_a_missing_file_and_an_unknown_name_are_errors(capsys):
    status, lines, _ = run(capsys, "no/such.toml", "tuor")
    assert status == 1
    assert lines[0] == "no/such.toml: no such lesson file"
    assert lines[1].startswith("tuor: no lesson by that name; did you mean 'tour'? Lessons in ")


def test_check_needs_at_least_one_file(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["lesson", "check"])
    assert exit_info.value.code == 2
    assert "FILE" in capsys.readouterr().err


def test_a_folder_checks_every_lesson_in_it(tmp_path, capsys):
    (tmp_path / "b.toml").write_text(VALID, encoding="utf-8")
    (tmp_path / "a.toml").write_text(VALID.replace('title = "Small"', "title = 3"), encoding="utf-8")
    status, lines, _ = run(capsys, str(tmp_path))
    assert status == 1
    assert lines == [
        f"{tmp_path / 'a.toml'}: title: expected a string, got the integer 3",
        f"{tmp_path / 'b.toml'}: ok (1 step, 0 quizzes, about 1 min)",
    ]


def test_a_file_saved_with_a_byte_order_mark_is_read(tmp_path, capsys):
    path = tmp_path / "notepad.toml"
    path.write_text(VALID, encoding="utf-8-sig")
    assert run(capsys, str(path))[0] == 0
