"""Students' progress in SQLite: names are checked, statements are parameterised, data survives."""

from __future__ import annotations

import dataclasses
import sqlite3

import pytest

from server.progress import (
    DATA_DIR_ENV,
    MAX_NAME_LENGTH,
    InvalidName,
    ProgressStore,
    QuizAnswer,
    default_data_dir,
    normalise_name,
)


@pytest.mark.parametrize(
    ("raw", "stored"),
    [
        ("  Ana   Lucía ", "Ana Lucía"),
        ("O'Neill", "O'Neill"),
        ("Zoë-Jane", "Zoë-Jane"),
        ("李明", "李明"),
        ("J. R.", "J. R."),
    ],
)
def test_names_are_tidied(raw, stored):
    assert normalise_name(raw) == stored


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        ("", "Type a name first"),
        ("   ", "Type a name first"),
        ("x" * (MAX_NAME_LENGTH + 1), f"at most {MAX_NAME_LENGTH} characters"),
        ("Robert'); DROP TABLE answers;--", "not ')', ';'"),
        ("<b>Bob</b>", "not '/', '<', '>'"),
        ("Bob\u200b", "U+200B"),
        ("-Bob", "must start with a letter or a digit"),
    ],
)
def test_bad_names_are_refused_saying_why(raw, reason):
    with pytest.raises(InvalidName) as caught:
        normalise_name(raw)
    assert reason in str(caught.value)


def test_progress_and_first_answers_survive_a_new_store(tmp_path):
    store = ProgressStore(tmp_path / "nested" / "data")
    assert store.step_of("Ana", "tour") is None
    store.save_step("Ana", "tour", 3)
    store.save_step("Ana", "tour", 4)
    # Text that would break a formatted statement is stored as it is.
    hostile = "B' OR '1'='1'; --"
    assert store.record_answer("Ana", "tour", 2, hostile, False) is True
    assert store.record_answer("ana", "tour", 2, "A", True) is False  # the first answer counts
    store.close()
    again = ProgressStore(tmp_path / "nested" / "data")
    assert again.step_of("ANA", "tour") == 4
    assert again.answers("Ana", "tour") == {2: QuizAnswer(2, hostile, False)}
    assert again.answers("Ana", "spirogram") == {} and again.step_of("Bea", "tour") is None
    tables = (
        sqlite3.connect(again.path).execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall()
    )
    assert sorted(name for (name,) in tables) == ["answers", "progress"]


def test_the_data_folder_comes_from_the_environment_or_the_users_share_folder(monkeypatch, tmp_path):
    monkeypatch.setenv(DATA_DIR_ENV, str(tmp_path / "here"))
    assert default_data_dir() == tmp_path / "here"
    monkeypatch.delenv(DATA_DIR_ENV)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert default_data_dir() == tmp_path / ".local" / "share" / "ribcage"


def test_a_store_written_by_a_newer_version_is_refused(tmp_path):
    ProgressStore(tmp_path).save_step("Ana", "tour", 1)
    connection = sqlite3.connect(tmp_path / "progress.sqlite3")
    connection.execute("PRAGMA user_version = 99")
    connection.commit()
    connection.close()
    with pytest.raises(RuntimeError, match="newer Ribcage"):
        ProgressStore(tmp_path).step_of("Ana", "tour")


def test_a_data_folder_that_cannot_be_written_is_reported_to_the_student(app_factory, clients, tmp_path):
    from tests.lesson_support import markdown_with, press, setup_for

    blocked = tmp_path / "file-not-folder"
    blocked.write_text("x")
    setup = dataclasses.replace(setup_for(tmp_path, self_paced=True), data_dir=blocked / "data")
    app = app_factory(lessons=setup, stylus=False)
    client = clients(app)
    client.set_value(client.wait_gui("Your name").uuid, "Ana")
    press(client, "Keep my progress")
    assert client.wait_until(lambda: bool(markdown_with(client, "Your progress cannot be kept here")), 30.0)
    assert app.scheduler.job_errors == 0
