"""Typed reading of TOML tables that reports every problem with its key path instead of stopping.

A ``Table`` wraps one TOML table: each getter returns the value (or None when the key is absent or
wrong) and reports what is wrong through the table's reporter, so one pass over a lesson collects
all of its problems. Keys the table does not allow are reported when it is made.
"""

from __future__ import annotations

import datetime
import math
import re
import unicodedata
from collections.abc import Callable, Iterable

from . import vocabulary
from .model import Point

__all__ = ["POINT_LIMIT_M", "Reporter", "Table", "check_name", "describe", "join_key", "key_name"]

Reporter = Callable[[str, str], None]
"""report(key_path, message)"""

# The thorax spans about ±0.3 m; a coordinate this far out is almost certainly millimetres.
POINT_LIMIT_M = 2.0


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def key_name(name: str) -> str:
    """A key as TOML writes it: bare when it can be, else quoted with its control characters escaped, so
    a key holding a line break cannot split a problem over two lines (one problem per line is promised)."""
    if _BARE_KEY.fullmatch(name):
        return name
    escaped = []
    for char in name:
        if char in '"\\':
            escaped.append("\\" + char)
        elif unicodedata.category(char) in ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"):
            escaped.append(f"\\u{ord(char):04X}" if ord(char) <= 0xFFFF else f"\\U{ord(char):08X}")
        else:
            escaped.append(char)
    return '"' + "".join(escaped) + '"'


def join_key(path: str, name: str) -> str:
    return f"{path}.{key_name(name)}" if path else key_name(name)


def describe(value: object) -> str:
    """A TOML value as a reader would name it in an error message."""
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, str):
        shown = value if len(value) <= 40 else value[:37] + "..."
        return f"a string ({shown!r})"
    if isinstance(value, int):
        return f"the integer {value}"
    if isinstance(value, float):
        return f"the number {value:g}"
    if isinstance(value, list):
        return f"an array of {len(value)} item{'s' if len(value) != 1 else ''}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, (datetime.date, datetime.time)):
        return "a date/time"
    return type(value).__name__


def is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def range_text(
    name: str, low: float | None, high: float | None, low_open: bool, high_open: bool, unit: str
) -> str:
    short = name.rsplit(".", 1)[-1]
    unit_text = f" {unit}" if unit else ""
    if low is None:
        return f"{short} {'<' if high_open else '<='} {high:g}{unit_text}"
    if high is None:
        return f"{short} {'>' if low_open else '>='} {low:g}{unit_text}"
    return f"{low:g} {'<' if low_open else '<='} {short} {'<' if high_open else '<='} {high:g}{unit_text}"


def check_range(
    value: float,
    name: str,
    low: float | None,
    high: float | None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> str | None:
    """The error message for ``value`` outside the range, or None when it is inside."""
    too_low = low is not None and (value <= low if low_open else value < low)
    too_high = high is not None and (value >= high if high_open else value > high)
    if math.isfinite(value) and not too_low and not too_high:
        return None
    return f"{value:g} is out of range; allowed {range_text(name, low, high, low_open, high_open, unit)}"


_KIND_WORDS = {
    frozenset({"organ"}): "organ",
    frozenset({"organ", "group"}): "organ or group",
    frozenset({"organ", "region"}): "organ or region",
    frozenset({"organ", "group", "region"}): "organ, group or region",
}


def check_name(value: str, kinds: Iterable[str]) -> str | None:
    """The error message when ``value`` is none of the allowed kinds of anatomical name, else None.

    Organ ids and groups are checked first because they are cheap; face regions are loaded (with
    the geometry package) only when a name is neither.
    """
    kinds = frozenset(kinds)
    if "organ" in kinds and value in vocabulary.organ_ids():
        return None
    if "group" in kinds and value in vocabulary.groups():
        return None
    known: list[str] = []
    if "organ" in kinds:
        known += vocabulary.organ_ids()
    if "group" in kinds:
        known += vocabulary.groups()
    if "region" in kinds:
        if value in vocabulary.regions():
            return None
        known += vocabulary.regions()
    hint = vocabulary.suggestion(value, known, list_up_to=0)
    wanted = _KIND_WORDS[kinds]
    # A real name of a kind this key does not take deserves saying so, not "unknown".
    if "group" not in kinds and value in vocabulary.groups():
        return f"{value!r} is a group; this key takes an {wanted} id{hint}"
    if "region" not in kinds and value in vocabulary.regions():
        return f"{value!r} is a face region; this key takes an {wanted} id{hint}"
    return f"unknown {wanted} {value!r}{hint}"


class Table:
    """One TOML table at key path ``path``, read through typed getters that report problems."""

    def __init__(self, data: dict, path: str, report: Reporter, allowed: Iterable[str]) -> None:
        self.data = data
        self.path = path
        self.report = report
        allowed = tuple(allowed)
        for key in data:
            if key not in allowed:
                hint = vocabulary.suggestion(key, allowed, list_up_to=0) or "; allowed: " + ", ".join(allowed)
                report(self.key(key), f"unknown key{hint}")

    def key(self, name: str) -> str:
        return join_key(self.path, name)

    def has(self, name: str) -> bool:
        return name in self.data

    def _get(self, name: str, required: bool, why: str = "") -> object:
        if name not in self.data:
            if required:
                self.report(self.key(name), f"required key is missing{why}")
            return None
        return self.data[name]

    def _wrong(self, name: str, expected: str, value: object) -> None:
        self.report(self.key(name), f"expected {expected}, got {describe(value)}")

    def text(
        self,
        name: str,
        *,
        required: bool = False,
        one_line: bool = False,
        max_length: int | None = None,
        why: str = "",
    ) -> str | None:
        value = self._get(name, required, why)
        if value is None:
            return None
        if not isinstance(value, str):
            self._wrong(name, "a string", value)
            return None
        if not value.strip():
            self.report(self.key(name), "is empty")
            return None
        if one_line and "\n" in value.strip():
            self.report(self.key(name), "must be one line")
            return None
        if max_length is not None and len(value) > max_length:
            self.report(self.key(name), f"is {len(value)} characters long; allowed at most {max_length}")
            return None
        return value

    def number(
        self,
        name: str,
        *,
        required: bool = False,
        low: float | None = None,
        high: float | None = None,
        low_open: bool = False,
        high_open: bool = False,
        unit: str = "",
        why: str = "",
    ) -> float | None:
        value = self._get(name, required, why)
        if value is None:
            return None
        if not is_number(value):
            self._wrong(name, "a number", value)
            return None
        problem = check_range(
            float(value), self.key(name), low, high, low_open=low_open, high_open=high_open, unit=unit
        )
        if problem:
            self.report(self.key(name), problem)
            return None
        return float(value)

    def boolean(self, name: str) -> bool | None:
        value = self._get(name, False)
        if value is None:
            return None
        if not isinstance(value, bool):
            self._wrong(name, "true or false", value)
            return None
        return value

    def choice(self, name: str, choices: Iterable[str], what: str, *, required: bool = False) -> str | None:
        value = self._get(name, required)
        if value is None:
            return None
        if not isinstance(value, str):
            self._wrong(name, "a string", value)
            return None
        choices = tuple(choices)
        if value not in choices:
            self.report(self.key(name), f"unknown {what} {value!r}{vocabulary.suggestion(value, choices)}")
            return None
        return value

    def strings(
        self,
        name: str,
        *,
        required: bool = False,
        check: Callable[[str], str | None] | None = None,
        allow_empty: bool = True,
        why: str = "",
    ) -> tuple[str, ...] | None:
        """An array of strings, each checked by ``check`` (returns an error message or None); items
        that fail are reported and left out, duplicates too."""
        value = self._get(name, required, why)
        if value is None:
            return None
        if not isinstance(value, list):
            self._wrong(name, "an array of strings", value)
            return None
        if not value and not allow_empty:
            self.report(self.key(name), "is empty")
            return None
        kept: list[str] = []
        for index, item in enumerate(value, start=1):
            item_key = f"{self.key(name)}[{index}]"
            if not isinstance(item, str):
                self.report(item_key, f"expected a string, got {describe(item)}")
                continue
            if not item.strip():
                self.report(item_key, "is empty")
                continue
            if item in kept:
                self.report(item_key, f"{item!r} is listed twice")
                continue
            problem = check(item) if check else None
            if problem:
                self.report(item_key, problem)
                continue
            kept.append(item)
        return tuple(kept)

    def point(self, name: str, *, required: bool = False, why: str = "") -> Point | None:
        value = self._get(name, required, why)
        if value is None:
            return None
        return self._point_value(name, value)

    def _point_value(self, name: str, value: object) -> Point | None:
        if not (isinstance(value, list) and len(value) == 3 and all(is_number(v) for v in value)):
            self._wrong(name, "a point [x, y, z] of three numbers (metres)", value)
            return None
        point = tuple(float(v) for v in value)
        if not all(math.isfinite(v) and abs(v) <= POINT_LIMIT_M for v in point):
            self.report(
                self.key(name),
                f"[{', '.join(f'{v:g}' for v in point)}] is out of range; each coordinate is in metres, "
                f"allowed -{POINT_LIMIT_M:g} <= x, y, z <= {POINT_LIMIT_M:g}",
            )
            return None
        return point  # type: ignore[return-value]

    def target(
        self,
        name: str,
        *,
        required: bool = False,
        kinds: Iterable[str] = ("organ",),
        words: tuple[str, ...] = (),
        why: str = "",
    ) -> str | Point | None:
        """An organ id (or other allowed kind of name), one of the special ``words``, or a point."""
        value = self._get(name, required, why)
        if value is None:
            return None
        if isinstance(value, str):
            if value in words:
                return value
            problem = check_name(value, kinds)
            if problem:
                self.report(self.key(name), problem)
                return None
            return value
        if isinstance(value, list):
            return self._point_value(name, value)
        expected = " or ".join((f"an {_KIND_WORDS[frozenset(kinds)]} id",) + tuple(repr(w) for w in words))
        self._wrong(name, f"{expected} or a point [x, y, z]", value)
        return None

    def table(self, name: str) -> dict | None:
        value = self._get(name, False)
        if value is None:
            return None
        if not isinstance(value, dict):
            self._wrong(name, "a table", value)
            return None
        return value
