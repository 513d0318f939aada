"""The lesson parser's promises over random documents (hypothesis).

``server.lessons.parse_lesson(text, source)``, whatever the text:

* raises nothing but ``LessonError``: a broken lesson is a list of problems, never a traceback;
* every problem names the source it came from, on one line, as ``ribcage lesson check`` prints it;
* a valid document reads the same however it is written: the shipped lessons, and random valid lessons,
  written back out as TOML (every table inline, every string escaped) give the same ``Lesson``, and
  a random valid lesson keeps the titles, texts and quiz it was built from.

The documents: random TOML-ish text, random lesson-shaped tables (the real keys and names mixed with
random ones, values of every TOML type), and mutations of the shipped lessons, both of their text and of
their data. Under ``CI=true`` the examples are derandomized, so a failure reproduces from the log.
"""

from __future__ import annotations

import datetime
import math
import os
import tomllib

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.lessons import LESSONS_DIR, LessonError, find_lessons, parse_lesson, vocabulary
from server.lessons.easing import EASINGS
from server.lessons.parse import LESSON_KEYS, STEP_KEYS
from server.lessons.sections import (
    ANNOTATION_KEYS,
    BREATHING_KEYS,
    CAMERA_KEYS,
    QUIZ_KEYS,
    READOUTS_KEYS,
    STYLUS_KEYS,
    VIEW_KEYS,
)

SOURCE = "fuzz/lesson-under-test.toml"
SETTINGS = settings(max_examples=150, deadline=None, derandomize=os.environ.get("CI") == "true",
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SHIPPED = {path.stem: path.read_text(encoding="utf-8") for path in find_lessons(LESSONS_DIR)}
SECTION_KEYS = {"camera": CAMERA_KEYS, "view": VIEW_KEYS, "breathing": BREATHING_KEYS,
                "readouts": READOUTS_KEYS, "stylus": STYLUS_KEYS, "quiz": QUIZ_KEYS}


# --- writing TOML ----------------------------------------------------------------------------------
# The standard library reads TOML but does not write it; this writer puts every table inline, so a
# document is one line per top-level key, and escapes every string.


def toml_string(text: str) -> str:
    out = []
    for char in text:
        if char in '"\\':
            out.append("\\" + char)
        elif ord(char) < 0x20 or ord(char) == 0x7F:
            out.append(f"\\u{ord(char):04X}")
        else:
            out.append(char)
    return '"' + "".join(out) + '"'


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, (datetime.date, datetime.time)):
        return value.isoformat()
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(item) for item in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_string(key)} = {toml_value(item)}" for key, item in value.items()) + "}"
    raise TypeError(f"no TOML for {type(value).__name__}")


def toml_text(document: dict) -> str:
    return "".join(f"{toml_string(key)} = {toml_value(value)}\n" for key, value in document.items())


def test_the_writer_round_trips_through_the_standard_reader():
    document = {"a": [1, 2.5, -0.0, "x\ny\"\\\x00é"], "b": {"c": {"": True}, "d": []},
                "e": datetime.date(2024, 2, 29), "f": [{"g": float("inf")}], "h": -(2**63)}
    assert tomllib.loads(toml_text(document)) == document


# --- random documents ------------------------------------------------------------------------------

def _names() -> list[str]:
    """Every name a lesson may use, and the words its keys take, so random tables reach deep checks."""
    words = ["centre", "click", "quiz", "after", "choice", "key", "all", "en", "en-GB", "quiet"]
    return sorted(set(vocabulary.organ_ids()) | set(vocabulary.groups()) | set(vocabulary.regions())
                  | set(vocabulary.camera_presets()) | set(vocabulary.pattern_names()) | set(EASINGS)
                  | set(vocabulary.charts()) | set(vocabulary.readout_names()) | set(words))


NAMES = _names()
KNOWN_KEYS = sorted(set(LESSON_KEYS) | set(STEP_KEYS) | {k for keys in SECTION_KEYS.values() for k in keys}
                    | set(ANNOTATION_KEYS) | {"after_s", "rate_bpm", "tidal_volume_ml"})

_text = st.text(st.characters(exclude_categories=("Cs",)), max_size=30)
_keys = st.one_of(st.sampled_from(KNOWN_KEYS), _text)
_numbers = st.one_of(
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.5, 1.5, 30, 31, 50, 179, 0.05, 4.0, 1e-9, 2.0, 2.0001]),
)
_scalars = st.one_of(
    st.booleans(), _numbers, _text, st.sampled_from(NAMES),
    st.dates(), st.times(), st.datetimes(),
)
toml_values = st.recursive(
    _scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=4),
        st.dictionaries(_keys, children, max_size=4),
    ),
    max_leaves=12,
)
_points = st.lists(_numbers, min_size=0, max_size=4)


@st.composite
def sections(draw, keys) -> dict:
    """A table with some of ``keys`` (and now and then a stranger), each holding a plausible or random value."""
    chosen = draw(st.lists(st.one_of(st.sampled_from(keys), _text), max_size=len(keys) + 1, unique=True))
    value = st.one_of(st.sampled_from(NAMES), _numbers, st.booleans(), _points,
                      st.lists(st.sampled_from(NAMES), max_size=4), toml_values)
    return {key: draw(value) for key in chosen}


@st.composite
def steps(draw) -> dict:
    step = draw(sections(("title", "text", "advance")))
    for name in draw(st.lists(st.sampled_from(sorted(SECTION_KEYS)), max_size=4, unique=True)):
        step[name] = draw(st.one_of(sections(SECTION_KEYS[name]), toml_values))
    if draw(st.booleans()):
        step["annotation"] = draw(st.one_of(st.lists(sections(ANNOTATION_KEYS), max_size=3), toml_values))
    return step


@st.composite
def lesson_shaped(draw) -> dict:
    document = draw(sections(("title", "audience", "language", "description", "sources")))
    if draw(st.integers(0, 9)):
        document["step"] = draw(st.one_of(st.lists(steps(), max_size=4), toml_values))
    return document


_toml_pieces = st.one_of(
    st.sampled_from(['[[step]]', '[step.camera]', '[step.view]', '[[step.annotation]]', 'title = "T"',
                     'audience = "A"', 'language = "en"', 'text = """', '"""', "preset = 'left'", '= ', ' = ',
                     '[', ']', '{', '}', '"', "'", ',', '\n', '#', '.', '1979-05-27', 'inf', 'nan', '+', '-']),
    st.sampled_from(KNOWN_KEYS), st.sampled_from(NAMES), _text,
)
tomlish_text = st.lists(_toml_pieces, max_size=40).map("".join)


def _paths(value, prefix=()):
    """Every key path into a TOML document (tables by key, arrays by index)."""
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        yield (*prefix, key)
        yield from _paths(item, (*prefix, key))


@st.composite
def mutated_data(draw) -> dict:
    """A shipped lesson with one to three of its values replaced, deleted, renamed or added to."""
    document = tomllib.loads(SHIPPED[draw(st.sampled_from(sorted(SHIPPED)))])
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(document))
        path = draw(st.sampled_from(paths))
        parent = document
        for key in path[:-1]:
            parent = parent[key]
        key = path[-1]
        action = draw(st.sampled_from(["replace", "delete", "rename", "add"]))
        if action == "replace":
            parent[key] = draw(st.one_of(toml_values, st.sampled_from(NAMES), _points))
        elif action == "delete":
            del parent[key]
        elif action == "rename" and isinstance(parent, dict):
            parent[draw(_keys)] = parent.pop(key)
        elif isinstance(parent, dict):
            parent[draw(_keys)] = draw(toml_values)
        else:
            parent.insert(key, draw(toml_values))
    return document


@st.composite
def mutated_text(draw) -> str:
    """A shipped lesson's text with a slice cut, repeated or replaced by TOML-ish text."""
    text = SHIPPED[draw(st.sampled_from(sorted(SHIPPED)))]
    for _ in range(draw(st.integers(1, 3))):
        start = draw(st.integers(0, len(text)))
        stop = draw(st.integers(start, min(len(text), start + 200)))
        action = draw(st.sampled_from(["cut", "repeat", "replace"]))
        if action == "cut":
            text = text[:start] + text[stop:]
        elif action == "repeat":
            text = text[:stop] + text[start:stop] + text[stop:]
        else:
            text = text[:start] + draw(tomlish_text) + text[stop:]
    return text


# --- the promises ----------------------------------------------------------------------------------


def parse_or_problems(text: str):
    """The lesson, or the problems; anything but a LessonError fails the test with its traceback."""
    try:
        return parse_lesson(text, SOURCE), ()
    except LessonError as error:
        assert error.problems, "a LessonError without problems"
        for problem in error.problems:
            assert problem.source == SOURCE, problem
            line = str(problem)
            assert line.startswith(SOURCE + ": "), line
            assert "\n" not in line and "\r" not in line, f"a problem spans lines: {line!r}"
        return None, error.problems


@SETTINGS
@given(text=st.one_of(tomlish_text, _text, st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
def test_random_text_gives_a_lesson_or_problems_naming_the_source(text):
    parse_or_problems(text)


@SETTINGS
@given(document=lesson_shaped())
def test_random_lesson_shaped_tables_give_a_lesson_or_problems_naming_the_source(document):
    parse_or_problems(toml_text(document))


@SETTINGS
@given(document=mutated_data())
def test_shipped_lessons_with_changed_values_give_a_lesson_or_problems_naming_the_source(document):
    parse_or_problems(toml_text(document))


@SETTINGS
@given(text=mutated_text())
def test_shipped_lessons_with_changed_text_give_a_lesson_or_problems_naming_the_source(text):
    parse_or_problems(text)


def test_each_shipped_lesson_reads_the_same_written_any_way():
    for name, text in SHIPPED.items():
        written = toml_text(tomllib.loads(text))
        assert written != text
        assert parse_lesson(written, SOURCE) == parse_lesson(text, SOURCE), name


# --- valid documents -------------------------------------------------------------------------------

_words = st.text(st.sampled_from("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 .,;:?'-()"),
                 max_size=40)
_line = _words.filter(str.strip)
_paragraphs = st.lists(_line, min_size=1, max_size=4).map("\n".join)


@st.composite
def valid_steps(draw) -> dict:
    step: dict = {"title": draw(_line)} if draw(st.booleans()) else {}
    if not step or draw(st.booleans()):
        step["text"] = draw(_paragraphs)
    if draw(st.booleans()):
        step["camera"] = {"preset": draw(st.sampled_from(sorted(vocabulary.camera_presets()))),
                          "duration_s": draw(st.floats(0.0, 30.0)),
                          "easing": draw(st.sampled_from(sorted(EASINGS)))}
    if draw(st.booleans()):
        step["view"] = {"chest_wall_opacity": draw(st.floats(0.0, 1.0)), "xray": draw(st.booleans()),
                        "labels": draw(st.booleans())}
    if draw(st.booleans()):
        low, high = vocabulary.speed_range()
        step["breathing"] = {"pattern": draw(st.sampled_from(vocabulary.pattern_names())),
                             "paused": draw(st.booleans()), "speed": draw(st.floats(low, high))}
    if draw(st.booleans()):
        choices = draw(st.lists(_line, min_size=2, max_size=8, unique_by=str.strip))
        step["quiz"] = {"kind": "choice", "question": draw(_paragraphs), "choices": choices,
                        "answers": draw(st.lists(st.sampled_from(choices), min_size=1, unique=True)),
                        "explanation": draw(_paragraphs)}
    step["advance"] = draw(st.sampled_from(["click", "quiz"] if "quiz" in step else ["click"])
                           | st.builds(lambda s: {"after_s": s}, st.floats(0.5, 3600.0)))
    return step


@st.composite
def valid_lessons(draw) -> dict:
    count = draw(st.integers(1, 4))
    document = {"title": draw(_line), "audience": draw(_line),
                "language": draw(st.sampled_from(["en", "en-GB", "pt-BR", "de"]))}
    if draw(st.booleans()):
        document["description"] = draw(_paragraphs)
    document["step"] = [draw(valid_steps()) for _ in range(count)]
    return document


@SETTINGS
@given(document=valid_lessons())
def test_a_valid_lesson_keeps_what_it_was_written_with_and_reads_the_same_rewritten(document):
    text = toml_text(document)
    lesson, problems = parse_or_problems(text)
    assert not problems, "\n".join(map(str, problems))
    assert (lesson.title, lesson.audience, lesson.language) == (
        document["title"].strip(), document["audience"].strip(), document["language"])
    assert lesson.name == "lesson-under-test" and lesson.source == SOURCE
    assert len(lesson.steps) == len(document["step"])
    for step, written in zip(lesson.steps, document["step"]):
        assert step.title == (written["title"].strip() if "title" in written else None)
        assert step.text == written.get("text")
        if "quiz" in written:
            assert step.quiz.choices == tuple(written["quiz"]["choices"])
            assert step.quiz.answers == tuple(written["quiz"]["answers"])
    assert parse_lesson(toml_text(tomllib.loads(text)), SOURCE) == lesson
