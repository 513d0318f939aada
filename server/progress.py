"""Students' progress through lessons, kept across reloads and server restarts in one SQLite file.

A student who types a name gets back the step they reached in each lesson and the quiz answers they
gave. Names are a convenience, not an account: there is no password, so anyone may type anyone's
name; the store holds nothing more sensitive than which step of which lesson a name reached and which
answers it gave (the first answer to each question is the one scored, so reloading and trying again
does not raise a score).

The file is ``progress.sqlite3`` in the data folder: ``$RIBCAGE_DATA_DIR`` if set, else
``~/.local/share/ribcage`` (see :func:`default_data_dir`). Every statement is parameterised. One
connection is shared by the UI thread and tests under a lock; SQLite serialises writers anyway, and
each call is a single short transaction.
"""

from __future__ import annotations

import os
import sqlite3
import threading
import time
import unicodedata
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DATA_DIR_ENV",
    "MAX_NAME_LENGTH",
    "InvalidName",
    "ProgressStore",
    "QuizAnswer",
    "default_data_dir",
    "normalise_name",
]

DATA_DIR_ENV = "RIBCAGE_DATA_DIR"
DATABASE_NAME = "progress.sqlite3"
MAX_NAME_LENGTH = 40
# Besides letters and digits (any script: Zoë, Łukasz, 李明), names may hold these joiners.
_NAME_PUNCTUATION = frozenset(" -'.’")
_SCHEMA_VERSION = 1
_SCHEMA = (
    """
    CREATE TABLE IF NOT EXISTS progress (
        student TEXT NOT NULL,
        lesson TEXT NOT NULL,
        step INTEGER NOT NULL,
        updated_at REAL NOT NULL,
        PRIMARY KEY (student, lesson)
    )
    """,
    """
    CREATE TABLE IF NOT EXISTS answers (
        student TEXT NOT NULL,
        lesson TEXT NOT NULL,
        step INTEGER NOT NULL,
        answer TEXT NOT NULL,
        correct INTEGER NOT NULL,
        answered_at REAL NOT NULL,
        PRIMARY KEY (student, lesson, step)
    )
    """,
)


class InvalidName(ValueError):
    """A name the store will not take; the message says why, for the student to read."""


def default_data_dir() -> Path:
    """``$RIBCAGE_DATA_DIR``, else ``~/.local/share/ribcage`` (the XDG data home's usual place)."""
    configured = os.environ.get(DATA_DIR_ENV)
    return Path(configured).expanduser() if configured else Path.home() / ".local" / "share" / "ribcage"


def normalise_name(raw: str) -> str:
    """The name as stored: NFC, runs of spaces made one, trimmed; raises :class:`InvalidName`.

    The checks keep a name printable on a projector and meaningful as a key: no control or
    invisible characters (which would make two names look the same), no markup characters.
    """
    name = " ".join(unicodedata.normalize("NFC", str(raw)).split())
    if not name:
        raise InvalidName("Type a name first (letters, digits, spaces, hyphens or apostrophes).")
    if len(name) > MAX_NAME_LENGTH:
        raise InvalidName(f"A name can have at most {MAX_NAME_LENGTH} characters; this one has {len(name)}.")
    bad = sorted({c for c in name if not (c.isalnum() or c in _NAME_PUNCTUATION)})
    if bad:
        shown = ", ".join(repr(c) if c.isprintable() else f"U+{ord(c):04X}" for c in bad)
        raise InvalidName(
            f"A name can hold only letters, digits, spaces, hyphens, apostrophes and full stops, not {shown}."
        )
    if not name[0].isalnum():
        raise InvalidName("A name must start with a letter or a digit.")
    return name


def _key(name: str) -> str:
    # "Ana" and "ana" are one student: people do not type their name the same way twice.
    return name.casefold()


@dataclass(frozen=True)
class QuizAnswer:
    step: int
    answer: str
    correct: bool


class ProgressStore:
    """The progress database in ``data_dir`` (created on first use, with its folder)."""

    def __init__(self, data_dir: str | Path | None = None) -> None:
        self.data_dir = Path(data_dir) if data_dir is not None else default_data_dir()
        self.path = self.data_dir / DATABASE_NAME
        self._lock = threading.Lock()
        self._connection: sqlite3.Connection | None = None

    def _connect(self) -> sqlite3.Connection:
        if self._connection is None:
            self.data_dir.mkdir(parents=True, exist_ok=True)
            connection = sqlite3.connect(self.path, check_same_thread=False, timeout=5.0)
            version = connection.execute("PRAGMA user_version").fetchone()[0]
            if version > _SCHEMA_VERSION:
                connection.close()
                raise RuntimeError(
                    f"{self.path} was written by a newer Ribcage (schema {version}); "
                    f"this one reads schema {_SCHEMA_VERSION}"
                )
            with connection:
                for statement in _SCHEMA:
                    connection.execute(statement)
                connection.execute(f"PRAGMA user_version = {_SCHEMA_VERSION}")
            self._connection = connection
        return self._connection

    def close(self) -> None:
        with self._lock:
            if self._connection is not None:
                self._connection.close()
                self._connection = None

    # --- steps -------------------------------------------------------------------------------

    def save_step(self, name: str, lesson: str, step: int) -> None:
        """Remember that ``name`` is at ``step`` (1-based) of ``lesson``."""
        with self._lock, self._connect() as connection:
            connection.execute(
                "INSERT INTO progress (student, lesson, step, updated_at) VALUES (?, ?, ?, ?) "
                "ON CONFLICT (student, lesson) DO UPDATE SET step = excluded.step, "
                "updated_at = excluded.updated_at",
                (_key(name), lesson, int(step), time.time()),
            )

    def step_of(self, name: str, lesson: str) -> int | None:
        with self._lock:
            row = (
                self._connect()
                .execute("SELECT step FROM progress WHERE student = ? AND lesson = ?", (_key(name), lesson))
                .fetchone()
            )
        return int(row[0]) if row else None

    # --- quiz answers ------------------------------------------------------------------------

    def record_answer(self, name: str, lesson: str, step: int, answer: str, correct: bool) -> bool:
        """Keep ``name``'s first answer to the quiz of ``step``; True if this one was the first."""
        with self._lock, self._connect() as connection:
            cursor = connection.execute(
                "INSERT INTO answers (student, lesson, step, answer, correct, answered_at) "
                "VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT (student, lesson, step) DO NOTHING",
                (_key(name), lesson, int(step), str(answer), int(bool(correct)), time.time()),
            )
            return cursor.rowcount == 1

    def answers(self, name: str, lesson: str) -> dict[int, QuizAnswer]:
        """Step number -> the first answer ``name`` gave to that step's quiz."""
        with self._lock:
            rows = (
                self._connect()
                .execute(
                    "SELECT step, answer, correct FROM answers "
                    "WHERE student = ? AND lesson = ? ORDER BY step",
                    (_key(name), lesson),
                )
                .fetchall()
            )
        return {int(step): QuizAnswer(int(step), answer, bool(correct)) for step, answer, correct in rows}
