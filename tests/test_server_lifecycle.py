"""Browsers that come and go, and a server that stops: per-client state returns to where it was,
and ``stop()`` leaves no thread, connection or port behind.

Leaks are found by counting the structures that hold per-client state (ours and viser's), never
by timing or by the process's memory: a count that grows by one per client is a leak however
small, and it shows up after a few hundred connections.
"""

from __future__ import annotations

import base64
import gc
import os
import socket
import struct
import threading

import pytest
import viser

from server.app import RibcageApp
from server.lecture import FAILURE_WINDOW_S, LOCKOUT_S, MAX_FAILURES, KeyGate
from server.session import ClientSession
from server.wire import SUBPROTOCOL, WireClient
from tests.server_support import eventually, make_thorax, settle

KEY = "lifecycle-key"
# viser's callback pool keeps up to this many idle workers once a burst has started them; a fixed
# ceiling, not growth, so the thread count leaves them out.
_POOL_PREFIX = "ThreadPoolExecutor-"


def _per_client_state(app: RibcageApp) -> dict[str, int]:
    websock = app.server._websock_server
    gc.collect()
    objects = gc.get_objects()
    gate = app.policy.gate
    return {
        "sessions": len(app.sessions),
        "viser client handles": len(app.server._connected_clients),
        "ClientSession objects alive": sum(isinstance(o, ClientSession) for o in objects),
        "viser ClientHandle objects alive": sum(isinstance(o, viser.ClientHandle) for o in objects),
        "connection states": len(websock._client_state_from_id),
        "live connections": len(websock._live_connections),
        "broadcast cursors": len(websock._broadcast_buffer.generator_cursors),
        "scheduler tasks": len(app.scheduler._tasks),
        "guard per-client counts": len(app.guard.refused_by_client),
        "key gate addresses": gate.tracked_addresses() if gate is not None else 0,
        "shared GUI inputs": len(app.server.gui._gui_input_handle_from_uuid),
        "shared scene nodes": len(app.server.scene._handle_from_node_name),
        "connect callbacks": len(websock._client_connect_cb) + len(app.server._client_connect_cb),
        "disconnect callbacks": len(websock._client_disconnect_cb) + len(app.server._client_disconnect_cb),
        "threads": sum(1 for t in threading.enumerate() if not t.name.startswith(_POOL_PREFIX)),
    }


def _replay_size(app: RibcageApp) -> int:
    """Messages every new browser is sent on connecting (viser's persistent broadcast buffer)."""
    buffer = app.server._websock_server._broadcast_buffer
    with buffer.buffer_lock:
        return len(buffer.message_from_id)


def _warm(app: RibcageApp) -> None:
    """One browser in and out and a second of streaming, so every node has had its first update."""
    client = WireClient(f"ws://127.0.0.1:{app.port}").start()
    assert eventually(lambda: bool(client.gui), 10.0)
    client.close()
    task = next(t for t in app.scheduler._tasks if t.name == "broadcast stream")
    runs = task.runs
    assert eventually(lambda: task.runs >= runs + 20, 30.0)
    _wait_idle(app)


def _wait_idle(app: RibcageApp) -> None:
    websock = app.server._websock_server
    assert eventually(lambda: not websock._live_connections and not app.server._connected_clients, 30.0)
    # The disconnect job is posted from viser's pool; once it has run there is no session.
    assert eventually(lambda: not app.sessions, 30.0), f"sessions left: {sorted(app.sessions)}"
    settle(app)


def _grown(app: RibcageApp, baseline: dict[str, int]) -> dict[str, tuple[int, int]]:
    after = _per_client_state(app)
    return {name: (baseline[name], after[name]) for name in baseline if after[name] > baseline[name]}


def _assert_back_to(app: RibcageApp, baseline: dict[str, int], replay: int) -> None:
    # viser tears a connection down on its event loop and thread pool after the socket closes, so
    # the last browser's handle may still be on a frame there for a moment; a leak never returns.
    assert eventually(lambda: not _grown(app, baseline), 30.0, interval_s=0.5), (
        f"per-client state grew (before, after): {_grown(app, baseline)}"
    )
    # The replay buffer holds the latest value per node and property; a leak of one message per
    # client would add hundreds. The margin covers properties first updated during the churn.
    assert _replay_size(app) <= replay * 1.05 + 5, (replay, _replay_size(app))


@pytest.fixture
def key_app():
    """A classroom server (key mode): every churning browser is a follower."""
    app = RibcageApp(make_thorax(), host="127.0.0.1", port=0, presenter_key=KEY).start()
    yield app
    app.stop()


@pytest.fixture
def open_app():
    """A loopback server: every browser presents, with its own full-detail stream."""
    app = RibcageApp(make_thorax(), host="127.0.0.1", port=0).start()
    yield app
    app.stop()


# --- raw sockets, for what a websocket library will not do -------------------------------------


def _handshake(port: int, *, receive_buffer: int | None = None) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if receive_buffer is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
    sock.settimeout(20.0)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
        ).encode()
    )
    response = b""
    while b"\r\n\r\n" not in response:
        chunk = sock.recv(1)
        assert chunk, "the server closed during the handshake"
        response += chunk
    assert response.startswith(b"HTTP/1.1 101"), response
    # viser registers a browser (and builds its panel) only after its first camera message.
    payload = WireClient._camera_message((0.0, 1.2, 0.0), (0.0, 0.0, -0.12))
    mask = os.urandom(4)
    length = len(payload)
    header = bytes([0x82]) + (
        bytes([0x80 | length]) if length < 126 else bytes([0x80 | 126]) + struct.pack(">H", length)
    )
    sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
    return sock


def _reset(sock: socket.socket) -> None:
    """Close with a TCP reset: no close handshake, no FIN, as when a laptop lid shuts."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()


def _read_part_of_a_frame(sock: socket.socket) -> None:
    """Read until the server is in the middle of sending a frame, and return there."""
    received = b""
    while True:
        chunk = sock.recv(4096)
        assert chunk, "the server closed the connection"
        received += chunk
        while len(received) >= 2:
            size = received[1] & 0x7F
            offset = 2
            if size == 126:
                if len(received) < 4:
                    break
                size, offset = struct.unpack(">H", received[2:4])[0], 4
            elif size == 127:
                if len(received) < 10:
                    break
                size, offset = struct.unpack(">Q", received[2:10])[0], 10
            if len(received) < offset + size:
                return  # this frame has started and not finished
            received = received[offset + size :]


# --- churn --------------------------------------------------------------------------------------


def test_two_hundred_reconnects_in_a_row_leave_no_per_client_state(key_app):
    app = key_app
    _warm(app)
    baseline, replay = _per_client_state(app), _replay_size(app)
    url = f"ws://127.0.0.1:{app.port}"
    for _ in range(200):
        client = WireClient(url).start()
        # Wait for the panel so each session is really built, and have each one refused once,
        # so per-client bookkeeping of refusals is exercised too.
        assert eventually(lambda c=client: bool(c.gui), 10.0), "no panel arrived"
        client.send("GuiUpdateMessage", uuid="not-a-control", updates={"value": 1})
        client.close()
    _wait_idle(app)
    assert sum(app.guard.refused.values()) >= 200  # the totals are kept; only per-client counts go
    _assert_back_to(app, baseline, replay)


def test_presenters_reconnecting_leave_no_streams_or_private_scenes_behind(open_app):
    app = open_app
    _warm(app)
    baseline, replay = _per_client_state(app), _replay_size(app)
    url = f"ws://127.0.0.1:{app.port}"
    for _ in range(30):
        client = WireClient(url).start()
        assert eventually(lambda c=client: bool(c.gui) and any(owner for owner, _ in c.nodes), 20.0)
        client.close()
    _wait_idle(app)
    _assert_back_to(app, baseline, replay)


def test_browsers_dropped_in_the_middle_of_a_frame_leave_no_per_client_state(open_app):
    app = open_app
    _warm(app)
    baseline, replay = _per_client_state(app), _replay_size(app)
    for _ in range(20):
        sock = _handshake(app.port)
        _read_part_of_a_frame(sock)
        _reset(sock)
    # And some that vanish before the server has even answered the camera message.
    for _ in range(20):
        _reset(_handshake(app.port))
    _wait_idle(app)
    _assert_back_to(app, baseline, replay)


def test_a_browser_that_never_reads_keeps_bounded_buffers_and_leaves_nothing(key_app):
    app = key_app
    _warm(app)
    baseline, replay = _per_client_state(app), _replay_size(app)
    websock = app.server._websock_server
    sock = _handshake(app.port, receive_buffer=4096)
    try:
        assert eventually(lambda: len(app.sessions) == 1, 30.0)
        client_id = next(iter(app.sessions))
        # Small kernel buffers on both ends make the stall happen in a second rather than after
        # megabytes (loopback buffers are large); the server must then hold what it cannot send.
        server_socket = websock._live_connections[client_id].transport.get_extra_info("socket")
        server_socket.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        broadcast = websock._broadcast_buffer
        # A cursor of -1 is a connection whose first window is not taken yet (under load it can trail
        # the count by 500 before it starts): that is not a stall, and it moves on later.
        def fell_behind() -> bool:
            return 0 <= broadcast.generator_cursors.get(client_id, -1) < broadcast.message_counter - 500

        assert eventually(fell_behind, 60.0), "the stalled connection never fell behind"
        connection = websock._live_connections[client_id]
        state = websock._client_state_from_id[client_id]
        stalled = (len(state.message_buffer.message_from_id), connection.transport.get_write_buffer_size())
        stalled_cursor = broadcast.generator_cursors[client_id]
        task = next(t for t in app.scheduler._tasks if t.name == "broadcast stream")
        runs = task.runs
        assert eventually(lambda: task.runs >= runs + 100, 60.0)
        assert broadcast.generator_cursors[client_id] == stalled_cursor, "it was not stalled after all"
        later = (len(state.message_buffer.message_from_id), connection.transport.get_write_buffer_size())
        # Latest-value buffers: a hundred ticks it could not receive cost it nothing more.
        assert later[0] <= stalled[0] + 16, (stalled, later)
        assert later[1] <= stalled[1] + 64 * 1024, (stalled, later)
        assert _replay_size(app) <= replay * 1.05 + 5
    finally:
        _reset(sock)
    _wait_idle(app)
    _assert_back_to(app, baseline, replay)


def test_a_connect_handled_after_its_disconnect_makes_no_session(key_app):
    # viser runs connect and disconnect callbacks on its thread pool, in no guaranteed order; a
    # browser that leaves at once can have its disconnect handled first.
    app = key_app
    client = WireClient(f"ws://127.0.0.1:{app.port}").start()
    assert eventually(lambda: len(app.sessions) == 1, 30.0)
    handle = app.server.get_clients()[next(iter(app.sessions))]
    client.close()
    _wait_idle(app)
    app.scheduler.call(lambda: app._connect(handle))
    assert app.sessions == {}


def test_the_key_gate_forgets_addresses_that_stopped_trying():
    now = [0.0]
    gate = KeyGate("abcd-efgh", clock=lambda: now[0])
    for host in range(300):  # a whole school's worth of mistyped keys
        assert not gate.attempt("wrong", f"10.0.{host // 250}.{host % 250}")[0]
    for _ in range(MAX_FAILURES):
        gate.attempt("wrong", "10.9.9.9")  # and one computer locked out
    assert gate.tracked_addresses() == 301
    now[0] += max(FAILURE_WINDOW_S, LOCKOUT_S) + 1.0
    assert not gate.attempt("wrong", "10.9.9.8")[0]
    assert gate.tracked_addresses() == 1  # only the address still within its window
    assert gate.attempt("abcd-efgh", "10.9.9.9")[0]  # the lockout has expired


# --- stopping -----------------------------------------------------------------------------------


def test_stop_joins_every_thread_and_releases_the_port_even_with_stalled_browsers():
    before = set(threading.enumerate())
    app = RibcageApp(make_thorax(), host="127.0.0.1", port=0).start()
    port = app.port
    url = f"ws://127.0.0.1:{port}"
    clients = [WireClient(url).start(), WireClient(url, read_delay_s=0.5).start()]
    stalled = _handshake(port, receive_buffer=4096)
    try:
        assert eventually(lambda: len(app.sessions) == 3, 30.0)
        ours = [t for t in set(threading.enumerate()) - before if not t.name.startswith("wire-client")]
        app.stop()
        # stop() itself joins the simulation, the UI thread and viser's event loop: none may still
        # be running when it returns (a browser that does not read must not hold the loop open).
        running = [t.name for t in ours if t.is_alive() and not t.name.startswith(_POOL_PREFIX)]
        assert not running, running
        # viser's callback pool is told to shut down without waiting; its idle workers then exit.
        assert eventually(lambda: not [t for t in ours if t.is_alive()], 30.0), [t.name for t in ours]
        assert not app.server._websock_server._live_connections
        # A restarted server binds the same port (SO_REUSEADDR, as asyncio's server does).
        with socket.socket() as again:
            again.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            again.bind(("127.0.0.1", port))
            again.listen()
    finally:
        _reset(stalled)
        for client in clients:
            client.close()
