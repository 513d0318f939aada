"""Two adjustments to viser 1.1.1's sending path, measured in ``bench/stream_bench.py``.

1. **Encode a broadcast message once, not once per browser.** viser turns every message of a
   window into a msgpack-ready dict (``Message.as_serializable_dict``, pure Python, ≈5 µs a message)
   separately for each connection. A shared window of ≈180 pose and bone messages then costs
   ≈0.9 ms per follower per update: with 30 followers at 20 Hz that is half a core, on the same GIL
   as the simulation. The dict of a message that carries no arrays does not depend on the
   connection, so it is kept on the message after the first encoding. Only the small update
   messages that are never changed after they are queued are memoised (poses, bones, visibility,
   array-free property updates, GUI value updates); creation messages are not, because viser keeps
   their props objects and mutates them on later updates.
2. **One frame per tick.** viser splits a window at 128 messages even inside ``atomic()``; a tick
   of the shared stream can exceed that and would reach the browser as two half-frames.
3. **Drop connections before stopping.** viser's ``stop`` closes each websocket with a close
   handshake, which a browser that has stopped reading never answers: the server thread then
   outlives ``stop`` by websockets' close timeout and its late disconnect callbacks hit a thread
   pool that is already shut down. :func:`drop_connections` aborts them first.

4. **Wake a connection's sender on its own event loop.** viser's ``AsyncMessageBuffer.push`` calls
   ``asyncio.Event.set()`` on the calling thread (the UI thread here) besides scheduling it on the
   event loop. ``asyncio.Event`` is not thread-safe: ``set`` walks the waiters while the loop adds and
   removes them, and a 10-minute soak with 30 browsers hit ``RuntimeError: deque mutated during
   iteration`` there once (that tick of the shared stream was cut short). Every push also has the loop
   set the event (at once, or when the atomic block ends), so :func:`install_loop_safe_events` makes the
   buffers' events hand a set from any other thread to their loop instead of running it there.

All four depend on viser internals, which is why viser is pinned (``pyproject.toml``);
``tests/test_server_wire.py`` checks the encoded bytes are the same with and without (1).
"""

from __future__ import annotations

import asyncio
import time

from viser.infra import _async_message_buffer as infra_buffer
from viser.infra import _messages as infra_messages

__all__ = ["MAX_WINDOW_MESSAGES", "LoopSafeEvent", "drop_connections", "install_encoding_cache",
           "install_loop_safe_events", "raise_window_limit"]

MAX_WINDOW_MESSAGES = 2048
_CACHED_TYPES = frozenset(
    {
        "SetOrientationMessage",
        "SetPositionMessage",
        "SetBoneOrientationMessage",
        "SetBonePositionMessage",
        "SetSceneNodeVisibilityMessage",
        "SceneNodeUpdateMessage",
        "GuiUpdateMessage",
    }
)
_ATTRIBUTE = "_ribcage_encoded"
_installed = False


def install_encoding_cache() -> None:
    """Memoise the encoded dict of array-free update messages (idempotent)."""
    global _installed
    if _installed:
        return
    original = infra_messages.Message.as_serializable_dict

    def as_serializable_dict(self, binary_buffers=None):
        cached = self.__dict__.get(_ATTRIBUTE)
        if cached is not None:
            return cached
        before = None if binary_buffers is None else len(binary_buffers)
        encoded = original(self, binary_buffers)
        # A message that put arrays into binary_buffers has a connection-specific placeholder index.
        if type(self).__name__ in _CACHED_TYPES and (binary_buffers is None or len(binary_buffers) == before):
            self.__dict__[_ATTRIBUTE] = encoded
        return encoded

    as_serializable_dict.__wrapped__ = original
    infra_messages.Message.as_serializable_dict = as_serializable_dict
    _installed = True


class LoopSafeEvent(asyncio.Event):
    """An ``asyncio.Event`` whose ``set`` from a thread other than its loop's is run on that loop."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._home = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._home:
            super().set()
            return
        try:
            self._home.call_soon_threadsafe(super().set)
        except RuntimeError:  # the loop has closed: nobody is left to wake
            pass


def install_loop_safe_events() -> None:
    """Give every viser message buffer created from now on a :class:`LoopSafeEvent` (idempotent)."""
    buffer_class = infra_buffer.AsyncMessageBuffer
    if getattr(buffer_class.__init__, "_ribcage_loop_safe", False):
        return
    original = buffer_class.__init__

    def __init__(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self.message_event = LoopSafeEvent(self.event_loop)

    __init__._ribcage_loop_safe = True
    __init__.__wrapped__ = original
    buffer_class.__init__ = __init__


def raise_window_limit(buffer) -> None:
    """Let one window (one websocket frame) hold up to ``MAX_WINDOW_MESSAGES`` messages."""
    buffer.max_window_size = MAX_WINDOW_MESSAGES


def drop_connections(server, timeout_s: float = 5.0) -> bool:
    """Abort every browser's connection and wait until viser has released them (True if it has)."""
    websock = server._websock_server
    loop = websock._background_event_loop
    if loop is None or loop.is_closed():
        return True

    def abort_all() -> None:
        for connection in tuple(websock._live_connections.values()):
            connection.transport.abort()

    try:
        loop.call_soon_threadsafe(abort_all)
    except RuntimeError:  # the loop has just closed
        return True
    deadline = time.monotonic() + timeout_s
    while websock._live_connections and time.monotonic() < deadline:
        time.sleep(0.01)
    return not websock._live_connections
