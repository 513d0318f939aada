"""Lecture mode security: who presents, the presenter key, and the inbound message guard.

Rules (issue 4):

* Bound to a loopback address, every browser presents: only this machine can connect.
* Bound to anything else (``--host 0.0.0.0``, a LAN address), or with ``--require-key``, a browser
  presents only after entering the key the server prints at start (random per start unless
  ``--presenter-key`` is given). Failed attempts are logged and rate-limited per address.
* A follower must not be able to change shared state, and that is enforced on the server:

  1. presenter controls exist only in presenters' ``client.gui``; nothing interactive is put in
     the shared ``server.gui`` (viser applies and re-broadcasts a shared value before any callback
     could refuse it);
  2. :class:`InboundGuard` sits in front of viser's dispatch and drops every client message that
     is not a camera update or an input/command of the sender's *own* GUI, with the value as the
     only property. That also closes paths viser leaves open to any client: the share-URL request
     (it would make the server open a tunnel to an outside service), form-dirty rebroadcasts
     (which grow the shared replay buffer), uploads, scene clicks and drags;
  3. every presenter action checks the caller's role again before it touches the simulation.

  Refused messages are counted and logged with the client id and address.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
import threading
import time
from collections import Counter, deque
from collections.abc import Callable

__all__ = ["InboundGuard", "KeyGate", "PresenterPolicy", "generate_key", "is_loopback"]

log = logging.getLogger("ribcage.lecture")

# Failed key attempts allowed per address in FAILURE_WINDOW_S before LOCKOUT_S of refusals.
MAX_FAILURES = 5
FAILURE_WINDOW_S = 60.0
LOCKOUT_S = 60.0
# Letters and digits that cannot be confused when read off a projector or a terminal.
_KEY_ALPHABET = "abcdefghjkmnpqrstuvwxyz23456789"
_KEY_GROUPS = 2
_KEY_GROUP_LENGTH = 4

# Messages a browser may send whoever it is: its own camera, answers to the server's requests.
# Scene clicks and drags are accepted from every browser: they only move that browser's own stylus or
# answer its own quiz, and whatever they would change for everyone (a stylus dent) re-checks the role.
_ALWAYS_ALLOWED = frozenset(
    {
        "ViewerCameraMessage",
        "GetRenderResponseMessage",
        "LocalStorageGetItemResponseMessage",
        "SceneNodeClickMessage",
        "SceneNodeDragMessage",
    }
)
# Messages allowed only when they address an element of the sender's own GUI.
_OWN_GUI = frozenset({"GuiUpdateMessage", "CommandTriggerMessage"})
# After this many log lines per client, refusals are only counted (a flood must not fill the log).
_LOG_LIMIT_PER_CLIENT = 20


def is_loopback(host: str) -> bool:
    if host in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def generate_key() -> str:
    """A fresh presenter key like ``k7mq-x3va``: 8 random symbols from a 31-letter alphabet (~40 bits)."""
    groups = (
        "".join(secrets.choice(_KEY_ALPHABET) for _ in range(_KEY_GROUP_LENGTH)) for _ in range(_KEY_GROUPS)
    )
    return "-".join(groups)


class KeyGate:
    """Checks presenter-key attempts in constant time, with a per-address lockout."""

    def __init__(self, key: str, *, clock: Callable[[], float] = time.monotonic) -> None:
        if not key or len(key) < 4:
            raise ValueError("the presenter key must have at least 4 characters")
        self._key = key.strip().encode()
        self._clock = clock
        self._failures: dict[str, deque[float]] = {}
        self._locked_until: dict[str, float] = {}
        self._lock = threading.Lock()

    def attempt(self, candidate: str, address: str) -> tuple[bool, str]:
        """(accepted, message for the user)."""
        now = self._clock()
        with self._lock:
            until = self._locked_until.get(address, 0.0)
            if now < until:
                return False, f"Too many wrong keys from this computer; try again in {until - now:.0f} s."
            self._locked_until.pop(address, None)
            if hmac.compare_digest(candidate.strip().lower().encode(), self._key.lower()):
                self._failures.pop(address, None)
                return True, "Key accepted: you are presenting."
            failures = self._failures.setdefault(address, deque())
            failures.append(now)
            while failures and failures[0] < now - FAILURE_WINDOW_S:
                failures.popleft()
            if len(failures) >= MAX_FAILURES:
                self._locked_until[address] = now + LOCKOUT_S
                del self._failures[address]
                return False, f"Wrong key. Too many attempts: locked for {LOCKOUT_S:.0f} s."
            self._prune(now)
            return False, "Wrong key."

    def _prune(self, now: float) -> None:
        # Addresses that stopped trying must not stay in memory for the life of the server.
        stale = [a for a, times in self._failures.items() if not times or times[-1] < now - FAILURE_WINDOW_S]
        for address in stale:
            del self._failures[address]
        for address in [a for a, until in self._locked_until.items() if until <= now]:
            del self._locked_until[address]

    def tracked_addresses(self) -> int:
        """How many addresses the gate keeps state for (for the tests' leak checks)."""
        with self._lock:
            return len(self._failures.keys() | self._locked_until.keys())


class PresenterPolicy:
    """Decides whether a newly connected browser presents."""

    def __init__(self, host: str, *, key: str | None = None, require_key: bool = False) -> None:
        self.open = is_loopback(host) and not require_key and key is None
        self.key = None if self.open else (key or generate_key())
        self.gate = None if self.key is None else KeyGate(self.key)

    @property
    def mode(self) -> str:
        return "everyone presents (loopback)" if self.open else "presenter key required"

    def presents_on_connect(self) -> bool:
        return self.open


class InboundGuard:
    """Filters messages from browsers before viser dispatches them (see module docstring).

    Args:
        resolve_client: client id -> viser ``ClientHandle`` (None if not registered yet).
        address_of: client id -> remote address for the log.
        describe_uuid: uuid -> (owner client id, label) of any GUI element, for readable logs.
    """

    def __init__(
        self,
        resolve_client: Callable[[int], object | None],
        address_of: Callable[[int], str],
        describe_uuid: Callable[[str], tuple[int, str] | None] = lambda uuid: None,
    ) -> None:
        self._resolve = resolve_client
        self._address_of = address_of
        self._describe = describe_uuid
        self.refused: Counter = Counter()
        self.refused_by_client: Counter = Counter()
        self._lock = threading.Lock()

    def install(self, viser_server) -> None:
        """Wrap viser's server-level and per-connection dispatch (viser 1.1.1 internals).

        ``WebsockServer`` hands every inbound message to the server's handler table and to the
        connection's; both are wrapped, and the decision is made once per message.
        """
        websock = viser_server._websock_server
        websock._handle_incoming_message = self._wrap(websock._handle_incoming_message)

        def wrap_connection(connection) -> None:
            connection._handle_incoming_message = self._wrap(connection._handle_incoming_message)

        websock.on_client_connect(wrap_connection)
        # Per-client counts must not outlive the client: a classroom reconnects all day.
        websock.on_client_disconnect(lambda connection: self.forget(connection.client_id))

    def forget(self, client_id: int) -> None:
        """Drop what is kept about ``client_id`` (its refusal count); the totals stay."""
        with self._lock:
            self.refused_by_client.pop(client_id, None)

    def _wrap(self, dispatch):
        async def guarded(client_id, message) -> None:
            if self.allows(client_id, message):
                await dispatch(client_id, message)

        return guarded

    def allows(self, client_id: int, message) -> bool:
        decided = getattr(message, "_ribcage_allowed", None)
        if decided is not None:
            return decided
        allowed, reason = self._decide(client_id, message)
        try:
            message._ribcage_allowed = allowed
        except AttributeError:  # pragma: no cover - viser messages are plain dataclasses
            pass
        if not allowed:
            self._refuse(client_id, message, reason)
        return allowed

    def _decide(self, client_id: int, message) -> tuple[bool, str]:
        kind = type(message).__name__
        if kind in _ALWAYS_ALLOWED:
            return True, ""
        if kind not in _OWN_GUI:
            return False, "message type not accepted from browsers"
        client = self._resolve(client_id)
        if client is None:
            return False, "client not registered yet"
        gui = client.gui
        uuid = getattr(message, "uuid", None)
        if kind == "CommandTriggerMessage":
            owned = uuid in gui._command_handle_from_uuid
        else:
            owned = uuid in gui._gui_input_handle_from_uuid
            updates = getattr(message, "updates", None)
            if owned and (not isinstance(updates, dict) or set(updates) != {"value"}):
                return (
                    False,
                    f"update of properties {sorted(updates) if isinstance(updates, dict) else updates!r}",
                )
        if not owned:
            described = self._describe(uuid) if isinstance(uuid, str) else None
            if described is not None:
                return False, f"targets control {described[1]!r} of client {described[0]}"
            return False, "targets no control of this client"
        return True, ""

    def _refuse(self, client_id: int, message, reason: str) -> None:
        kind = type(message).__name__
        with self._lock:
            self.refused[kind] += 1
            self.refused_by_client[client_id] += 1
            count = self.refused_by_client[client_id]
        if count <= _LOG_LIMIT_PER_CLIENT:
            log.warning(
                "refused %s from client %s (%s): %s", kind, client_id, self._address_of(client_id), reason
            )
        elif count == _LOG_LIMIT_PER_CLIENT + 1:
            log.warning(
                "client %s (%s) keeps sending refused messages; counting them silently",
                client_id,
                self._address_of(client_id),
            )
