"""A browser's change to a widget, taken with the value the browser sent.

viser sets a handle's value on its event loop, then runs a plain callback later on its thread pool.
Our UI thread meanwhile syncs every presenter's widgets to the shared state with server-side
assignments. When such a sync landed between the two, a callback that read ``handle.value`` on the
pool got the synced, older value back and posted that: a presenter who moved two sliders within a
frame lost the second move. viser awaits a coroutine callback on the event loop straight after its
assignment, so the window a sync must hit shrinks from the pool's delay (milliseconds, more under
load) to the few instructions between the two (a thread switch just there is still possible).
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["on_browser_change"]


def on_browser_change(handle, act: Callable[[object], None]) -> None:
    """Call ``act(value)`` each time a browser changes ``handle``; server-side assignments are ignored.

    ``act`` runs on viser's event loop, so it must only hand work on (post it to the UI thread).
    """

    async def changed(event) -> None:
        if event.client is not None:
            act(handle.value)

    handle.on_update(changed)
