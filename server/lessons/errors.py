"""Problems found in a lesson file, and the one exception that carries them all."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LessonError", "Problem"]


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a lesson, located as precisely as the file allows.

    ``step`` counts from 1 (None for the lesson's own keys); ``key`` is the dotted key path inside
    the step or the lesson, array items counted from 1 (``view.hide[2]``); ``line`` and ``column``
    are set only for TOML syntax errors, where no key path exists yet.
    """

    source: str
    message: str
    key: str = ""
    step: int | None = None
    step_title: str | None = None
    line: int | None = None
    column: int | None = None

    def __str__(self) -> str:
        parts = [self.source]
        if self.line is not None:
            parts.append(f"line {self.line}, column {self.column}" if self.column else f"line {self.line}")
        if self.step is not None:
            parts.append(
                f'step {self.step} ("{self.step_title}")' if self.step_title else f"step {self.step}"
            )
        if self.key:
            parts.append(self.key)
        parts.append(self.message)
        return ": ".join(parts)


class LessonError(ValueError):
    """A lesson that cannot be used; ``problems`` lists every reason found, in file order."""

    def __init__(self, problems) -> None:
        self.problems: tuple[Problem, ...] = tuple(problems)
        if not self.problems:
            raise ValueError("LessonError needs at least one problem")
        super().__init__("\n".join(str(problem) for problem in self.problems))
