"""Helpers for the viewer's tests (the fixtures that use them are in ``tests/conftest.py``).

The server runs against the test double (``tests/thorax_double.py``); ``make_thorax`` is the one
place to switch it to ``anatomy.build_thorax`` (about 4-7 s per build with a warm cache, so a
switch wants a session-scoped build, and the contract has no reset).
"""

from __future__ import annotations

import time

from server.app import RibcageApp
from tests.thorax_double import build_thorax_double

__all__ = ["eventually", "make_thorax", "presenter_and_follower", "settle"]


def make_thorax():
    return build_thorax_double()


def eventually(predicate, timeout_s: float = 30.0, interval_s: float = 0.02) -> bool:
    """Poll ``predicate`` until it holds (the UI thread applies GUI actions asynchronously)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return bool(predicate())


def settle(app: RibcageApp) -> None:
    """Wait until the UI thread has run everything posted so far."""
    app.scheduler.call(lambda: None)


def presenter_and_follower(app: RibcageApp, connect, key: str):
    """On a key-mode ``app``: a browser that entered ``key`` and presents, and one that follows.
    ``connect`` is the ``clients`` fixture."""
    presenter = connect(app)
    presenter.set_value(presenter.wait_gui("Presenter key").uuid, key)
    presenter.click(presenter.find_gui("Present").uuid)
    assert presenter.wait_until(lambda: presenter.has_gui("Pause"), 30.0)
    follower = connect(app)
    assert eventually(lambda: len(app.followers()) == 1)
    return presenter, follower
