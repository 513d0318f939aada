"""What went wrong during a soak: log records at WARNING and above, and exceptions no one caught.

One :class:`LogTally` runs in the server process; another in the simulation's child process, installed by
:func:`build_counted_thorax` (the factory the benchmark gives ``SimProcess``, so the thorax is built and
stepped exactly as ``ribcage serve`` does it) and read back with :func:`child_tally` through
``SimProcess.apply``. Both are module-level so they pickle across the process boundary.
"""

from __future__ import annotations

import logging
import sys
import threading
from collections import Counter

__all__ = ["LogTally", "build_counted_thorax", "child_tally"]

#: Messages kept word for word (the rest are only counted).
KEPT_MESSAGES = 20


class LogTally(logging.Handler):
    """Counts WARNING+ records by level and logger, and uncaught exceptions in threads."""

    def __init__(self) -> None:
        super().__init__(level=logging.WARNING)
        self.counts: Counter = Counter()
        self.thread_exceptions = 0
        self.messages: list[str] = []
        self._previous_hook = None

    def emit(self, record: logging.LogRecord) -> None:
        self.counts[(record.levelname, record.name)] += 1
        if len(self.messages) < KEPT_MESSAGES:
            text = f"{record.levelname} {record.name}: {record.getMessage()}"
            if record.exc_info and record.exc_info[1] is not None:
                text += f" [{type(record.exc_info[1]).__name__}: {record.exc_info[1]}]"
            self.messages.append(text)

    def install(self) -> LogTally:
        """Hear every logger (on the root) and every thread's uncaught exception."""
        logging.getLogger().addHandler(self)
        self._previous_hook = threading.excepthook

        def hook(args) -> None:
            self.thread_exceptions += 1
            if len(self.messages) < KEPT_MESSAGES:
                self.messages.append(f"uncaught in thread {getattr(args.thread, 'name', '?')}: "
                                     f"{args.exc_type.__name__}: {args.exc_value}")
            self._previous_hook(args)

        threading.excepthook = hook
        return self

    def uninstall(self) -> None:
        logging.getLogger().removeHandler(self)
        if self._previous_hook is not None:
            threading.excepthook = self._previous_hook

    def summary(self) -> dict:
        errors = sum(n for (level, _), n in self.counts.items() if level in ("ERROR", "CRITICAL"))
        warnings = sum(n for (level, _), n in self.counts.items() if level == "WARNING")
        return {
            "errors": errors,
            "warnings": warnings,
            "thread_exceptions": self.thread_exceptions,
            "by_logger": {f"{level} {name}": n for (level, name), n in sorted(self.counts.items())},
            "messages": list(self.messages),
        }


_child: LogTally | None = None


def build_counted_thorax(**kwargs):
    """``anatomy.build_thorax(**kwargs)`` with a :class:`LogTally` listening in this (the child) process."""
    global _child
    from anatomy import build_thorax

    if _child is None:
        # The child has no logging set up: print what it logs as `ribcage serve`'s child would.
        logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                            format="%(asctime)s [simulation] %(name)s: %(message)s")
        _child = LogTally().install()
    return build_thorax(**kwargs)


def child_tally(_thorax) -> dict:
    """The child's :meth:`LogTally.summary` (run there by ``SimProcess.apply``)."""
    return _child.summary() if _child is not None else {}
