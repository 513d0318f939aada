"""The soak benchmark's classroom: raw websocket clients in their own process, counting what arrives.

Kinds of client (``server.wire.WireClient`` unless said otherwise):

* ``presenter``: the first client; it enters the presenter key and gets the full-detail stream;
* ``follower``: reads every frame as it comes;
* ``slow``: sleeps ``SLOW_READ_DELAY_S`` after every frame and has a small receive buffer, like a
  browser on a congested wireless network: the server's sends to it block;
* ``never_reads``: a plain TCP socket with a small receive buffer that completes the websocket handshake,
  sends the camera message (viser registers a browser only after its first one) and then never reads
  again, like a laptop whose lid was shut: the kernel buffers on both sides fill and the server's sends
  to it stall.

A slow client that falls too far behind is closed by the server's websocket keepalive (a ping every
20 s, to be answered within 20 s: viser's defaults); it dials again, as viser's page does, and the close
is counted as a **drop**: the server's policy at work, not a failure. The never-reading client cannot see
that happen (it reads nothing, and the server's close waits behind the data it never read), so it is
replaced by a new one every ``NEVER_READS_LIFETIME_S``: a fresh shut lid each time, so the server's
clean-up of such clients is exercised all through the soak. A presenter or follower that is closed, and
any client that fails in another way (a frame it cannot decode), is an **error**.

The process answers requests from the benchmark over a queue: join the slow ones, report every client's
counters, stop.
"""

from __future__ import annotations

import base64
import contextlib
import os
import socket
import struct
import time

__all__ = ["NEVER_READS_LIFETIME_S", "SLOW_READ_DELAY_S", "SLOW_RECEIVE_BUFFER", "client_process"]

#: A slow client reads at most 1 / SLOW_READ_DELAY_S frames a second (the server sends it 20 or more) ...
SLOW_READ_DELAY_S = 0.25
#: ... through a small receive buffer, so the server's sends to it block within a second or two (with the
#: kernel's default, which grows to megabytes on loopback, the backlog would sit in its buffer instead).
SLOW_RECEIVE_BUFFER = 16384
#: The never-reading client's receive buffer (the kernel doubles it): it fills within a frame or two.
NEVER_READS_BUFFER = 4096
#: Past the server's keepalive (20 s ping interval + 20 s timeout), so the server gives up on each one.
NEVER_READS_LIFETIME_S = 60.0
_CONNECT_TIMEOUT_S = 60.0
_COUNTERS = ("frames", "bytes", "messages", "vertex_frames", "deformation_frames")
_TCP_ESTABLISHED = 1


def _websocket_frame(payload: bytes) -> bytes:
    """One masked binary frame, as every client -> server frame must be (RFC 6455, section 5.3)."""
    mask = os.urandom(4)
    length = len(payload)
    if length < 126:
        header = bytes([0x82, 0x80 | length])
    elif length < 1 << 16:
        header = bytes([0x82, 0x80 | 126]) + struct.pack(">H", length)
    else:
        header = bytes([0x82, 0x80 | 127]) + struct.pack(">Q", length)
    masked = bytes(byte ^ mask[i % 4] for i, byte in enumerate(payload))
    return header + mask + masked


class NeverReads:
    """A browser that stopped reading: handshake and camera message, then silence (module docstring)."""

    def __init__(self, port: int) -> None:
        from server.wire import SUBPROTOCOL, WireClient

        self.socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        # Set before connecting: the window the kernel advertises is fixed at the handshake.
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, NEVER_READS_BUFFER)
        self.socket.settimeout(_CONNECT_TIMEOUT_S)
        self.socket.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.socket.sendall(
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n".encode()
        )
        response = b""
        # Byte by byte, so nothing after the handshake's blank line is read.
        while b"\r\n\r\n" not in response:
            chunk = self.socket.recv(1)
            if not chunk:
                raise ConnectionError("the server closed the never-reading client during its handshake")
            response += chunk
        if not response.startswith(b"HTTP/1.1 101"):
            raise ConnectionError(f"websocket handshake refused: {response.splitlines()[0]!r}")
        camera = WireClient._camera_message((0.0, 1.2, 0.0), (0.0, 0.0, -0.12))
        self.socket.sendall(_websocket_frame(camera))

    def ended(self) -> str | None:
        """Why the server ended the connection (seen in the TCP state, without reading), or None."""
        state = self.socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 1)[0]
        return None if state == _TCP_ESTABLISHED else f"the server closed it (TCP state {state})"

    def failure(self) -> str | None:
        return None

    def counters(self) -> dict:
        return dict.fromkeys(_COUNTERS, 0)

    def close(self) -> None:
        # A reset, not a close handshake: the server would first have to send it everything queued.
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.socket.close()


class _Wire:
    """A ``WireClient`` seen through the same questions as :class:`NeverReads`."""

    def __init__(self, client) -> None:
        self.client = client

    def ended(self) -> str | None:
        if not self.client.closed.is_set():
            return None
        error = self.client.error
        return "the server closed it" if error is None else f"{type(error).__name__}: {error}"

    def failure(self) -> str | None:
        """An error that is not the connection being closed (a frame the client could not decode)."""
        import websockets

        error = self.client.error
        if error is None or isinstance(error, websockets.exceptions.ConnectionClosed):
            return None
        return f"{type(error).__name__}: {error}"

    def counters(self) -> dict:
        stats = self.client.stats.snapshot()
        return {"frames": stats.frames, "bytes": stats.bytes, "messages": sum(stats.messages.values()),
                "vertex_frames": stats.vertex_frames, "deformation_frames": stats.deformation_frames}

    def close(self) -> None:
        self.client.close()


class Seat:
    """One client of the classroom; a slow or never-reading one dials again when the server drops it.
    Its counters add up over every connection it made."""

    def __init__(self, role: str, dial, redials: bool, lifetime_s: float | None = None) -> None:
        self.role, self._dial, self.redials, self.lifetime_s = role, dial, redials, lifetime_s
        self.connection = dial()
        self._dialled = time.monotonic()
        self._past = dict.fromkeys(_COUNTERS, 0)
        self._done = False
        self.drops: list[str] = []
        self.errors: list[str] = []
        self.replaced = 0
        """Connections given up by the client itself after ``lifetime_s``."""

    def check(self, redial: bool = True) -> None:
        """Note how the connection ended, if it has, and dial again if this kind of client does."""
        if self._done:
            return
        ended = self.connection.ended()
        if ended is None:
            if redial and self.lifetime_s is not None and time.monotonic() - self._dialled >= self.lifetime_s:
                self.replaced += 1
                self._redial()
            return
        failure = self.connection.failure()
        if failure is not None or not self.redials:
            self.errors.append(failure or ended)
        else:
            self.drops.append(ended)
        if not (self.redials and redial):
            self._done = True
            return
        self._redial()

    def _redial(self) -> None:
        counted = self.connection.counters()
        self.connection.close()
        try:
            connection = self._dial()
        except Exception as error:  # noqa: BLE001 - a refused reconnection is a finding, not a crash
            self.errors.append(f"could not reconnect: {type(error).__name__}: {error}")
            self._done = True
            return
        for key, value in counted.items():
            self._past[key] += value
        self.connection = connection
        self._dialled = time.monotonic()

    def row(self) -> dict:
        now = self.connection.counters()
        return {"role": self.role, **{key: self._past[key] + now[key] for key in _COUNTERS},
                "drops": len(self.drops), "replaced": self.replaced}

    def close(self) -> None:
        self.connection.close()


def _errors(seats: list[Seat]) -> list[str]:
    return [f"client {index} ({seat.role}): {error}" for index, seat in enumerate(seats) for error in seat.errors]


def _drops(seats: list[Seat]) -> list[str]:
    return [f"client {index} ({seat.role}): {drop}" for index, seat in enumerate(seats) for drop in seat.drops]


def client_process(url: str, presenter_key: str, followers: int, slow: int, never_reads: int, requests,
                   replies) -> None:
    """Run the classroom (module docstring) until asked to stop; every answer goes to ``replies``."""
    from server.wire import WireClient

    def wire(**options):
        return lambda: _Wire(WireClient(url, **options).start(timeout_s=_CONNECT_TIMEOUT_S))

    port = int(url.rsplit(":", 1)[1])
    seats: list[Seat] = []
    try:
        presenter = Seat("presenter", wire(mirror=True), redials=False)
        seats.append(presenter)
        client = presenter.connection.client
        key = client.wait_gui("Presenter key", timeout_s=30.0)
        client.set_value(key.uuid, presenter_key)
        client.click(client.wait_gui("Present").uuid)
        if not client.wait_until(lambda: client.has_gui("Pause"), 30.0):
            raise RuntimeError("client 0 did not become the presenter")
        seats += [Seat("follower", wire(mirror=False), redials=False) for _ in range(followers)]
        replies.put(("ready", len(seats)))
        while True:
            request = requests.get()
            if request == "join_slow":
                seats += [Seat("slow", wire(mirror=False, read_delay_s=SLOW_READ_DELAY_S,
                                            receive_buffer=SLOW_RECEIVE_BUFFER), redials=True)
                          for _ in range(slow)]
                seats += [Seat("never_reads", lambda: NeverReads(port), redials=True,
                               lifetime_s=NEVER_READS_LIFETIME_S) for _ in range(never_reads)]
                replies.put(("ready", len(seats)))
            elif request == "sample":
                for seat in seats:
                    seat.check()
                replies.put(("sample", time.perf_counter(), [seat.row() for seat in seats], _errors(seats),
                             _drops(seats)))
            elif request == "stop":
                for seat in seats:
                    seat.check(redial=False)
                errors, drops = _errors(seats), _drops(seats)
                for seat in seats:
                    seat.close()
                replies.put(("stopped", errors, drops))
                return
            else:
                raise ValueError(f"unknown request {request!r}")
    except BaseException as error:  # noqa: BLE001 - reported to the benchmark, which stops
        replies.put(("error", f"{type(error).__name__}: {error}"))
        for seat in seats:
            # Already failing: close what can be closed, the error above is the one to report.
            with contextlib.suppress(Exception):
                seat.close()
