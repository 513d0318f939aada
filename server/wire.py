"""A raw websocket client that speaks viser's 1.1.1 protocol, for tests and the stream benchmark.

It does what the browser does on the wire and nothing more: it announces the subprotocol
``viser-v<version>``, sends one camera message (viser registers a client only after its first
camera message), decodes every frame the server sends and mirrors the scene and GUI state it
describes, so a test can ask "did vertex updates for /thorax/lungs/left arrive?" or "press the
button labelled Pause" without a browser.

Frame layout (viser ``infra._infra._message_producer``)::

    [8 B little-endian: msgpack size][8 B: zstd size][zstd(msgpack)][pad to 8][raw buffers, 8-aligned]

The msgpack holds ``{"messages": [...], "timestampSec": t, "binaryBufferLengths": [...]}``; numpy
arrays inside messages are replaced by ``{"__binary_index": i, "dtype": "<f4"}`` placeholders that
point at the raw buffers. Client -> server messages are plain msgpack dicts with a ``"type"`` key.
"""

from __future__ import annotations

import asyncio
import socket as stdlib_socket
import threading
import time
import urllib.parse
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Self

import msgspec
import numpy as np
import viser
import websockets
import zstandard

__all__ = [
    "DEFORMATION_KEYS",
    "SUBPROTOCOL",
    "GuiElement",
    "WireClient",
    "WireStats",
    "decode_frame",
    "encode_message",
]

SUBPROTOCOL = f"viser-v{viser.__version__}"

# Message types that move or deform something; the benchmark counts frames carrying them.
POSE_TYPES = frozenset({"SetOrientationMessage", "SetPositionMessage"})
BONE_TYPES = frozenset({"SetBoneOrientationMessage", "SetBonePositionMessage"})
DEFORMATION_KEYS = frozenset({"vertices"})

# A zstd decompressor must not be shared between threads (each client runs on its own thread).
_LOCAL = threading.local()


def _decompressor() -> zstandard.ZstdDecompressor:
    decompressor = getattr(_LOCAL, "zstd", None)
    if decompressor is None:
        decompressor = _LOCAL.zstd = zstandard.ZstdDecompressor()
    return decompressor


def encode_message(type_name: str, **fields: Any) -> bytes:
    """A client -> server message, encoded as the browser does (msgpack of a dict with "type")."""
    return msgspec.msgpack.encode({"type": type_name, **fields})


def _restore_buffers(value: Any, buffers: list[np.ndarray]) -> Any:
    if isinstance(value, dict):
        if "__binary_index" in value and "dtype" in value:
            return buffers[value["__binary_index"]].view(np.dtype(value["dtype"]))
        return {key: _restore_buffers(item, buffers) for key, item in value.items()}
    if isinstance(value, list):
        return [_restore_buffers(item, buffers) for item in value]
    return value


def decode_frame(data: bytes, *, with_buffers: bool = True) -> tuple[list[dict], float]:
    """Decode one server frame into (messages, server timestamp).

    With ``with_buffers=False`` binary placeholders are left as they are: the benchmark's many
    clients only need message types and sizes, and skipping the copies keeps their CPU low.
    """
    if len(data) < 16:
        raise ValueError(f"viser frame too short: {len(data)} bytes")
    inner_size = int.from_bytes(data[0:8], "little")
    compressed_size = int.from_bytes(data[8:16], "little")
    payload = _decompressor().decompress(data[16 : 16 + compressed_size], max_output_size=inner_size)
    decoded = msgspec.msgpack.decode(payload)
    messages = decoded["messages"]
    if with_buffers:
        buffers: list[np.ndarray] = []
        offset = 16 + compressed_size
        raw = np.frombuffer(data, dtype=np.uint8)
        for length in decoded.get("binaryBufferLengths", ()):
            offset += (8 - offset % 8) % 8
            buffers.append(raw[offset : offset + length].copy())
            offset += length
        if buffers:
            messages = [_restore_buffers(message, buffers) for message in messages]
    return messages, float(decoded.get("timestampSec", 0.0))


@dataclass
class GuiElement:
    """What the client knows about one GUI element."""

    uuid: str
    kind: str
    """Message type that created it, e.g. ``GuiButtonMessage``."""
    props: dict
    value: Any = None
    container: str = ""


@dataclass
class WireStats:
    """Counters of one connection since it opened."""

    frames: int = 0
    bytes: int = 0
    messages: Counter = field(default_factory=Counter)
    pose_frames: int = 0
    """Frames that carried at least one pose message."""
    deformation_frames: int = 0
    """Frames that carried at least one vertex or bone update."""
    vertex_frames: int = 0
    """Frames that carried at least one vertex update."""
    bone_frames: int = 0
    """Frames that carried at least one bone update."""
    first_frame_s: float = 0.0
    last_frame_s: float = 0.0

    def snapshot(self) -> WireStats:
        return WireStats(
            self.frames,
            self.bytes,
            Counter(self.messages),
            self.pose_frames,
            self.deformation_frames,
            self.vertex_frames,
            self.bone_frames,
            self.first_frame_s,
            self.last_frame_s,
        )


class WireClient:
    """One raw protocol connection, run on its own thread with its own event loop.

    Args:
        url: ``ws://host:port`` (or ``wss://`` through a TLS proxy).
        mirror: decode binary buffers and keep scene/GUI state (tests). ``False`` only counts
            (the benchmark's many clients).
        read_delay_s: sleep this long after every frame, to play a slow client.
        receive_buffer: the socket's receive buffer in bytes (``SO_RCVBUF``; the kernel's default, which
            grows to megabytes, when None). A slow client with a small one is behind by seconds, not
            minutes: the server's sends to it block instead of filling the buffer.
        stalled: never read after the replay; the server's socket buffers fill up and its sends
            to this client block, which must not slow anyone else.
        ssl_context: for a ``wss://`` URL, the TLS context to verify the server with (a reverse
            proxy's self-signed certificate in the deployment test); the system's by default.
    """

    def __init__(
        self,
        url: str,
        *,
        mirror: bool = True,
        read_delay_s: float = 0.0,
        receive_buffer: int | None = None,
        stalled: bool = False,
        camera_position=(0.0, 1.2, 0.0),
        camera_look_at=(0.0, 0.0, -0.12),
        ssl_context=None,
    ) -> None:
        self.url = url
        self.ssl_context = ssl_context
        self.mirror = mirror
        self.read_delay_s = read_delay_s
        self.receive_buffer = receive_buffer
        self.stalled = stalled
        self._camera = (tuple(map(float, camera_position)), tuple(map(float, camera_look_at)))
        self.stats = WireStats()
        self.replay_done = threading.Event()
        self.closed = threading.Event()
        self._closing = threading.Event()
        self.error: BaseException | None = None
        self._condition = threading.Condition()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._socket = None
        self._thread: threading.Thread | None = None
        # Mirrored state, keyed by (owner, name): owner "" is the broadcast scope.
        self.nodes: dict[tuple[str, str], dict] = {}
        self.node_updates: dict[str, Counter] = defaultdict(Counter)
        self.gui: dict[str, GuiElement] = {}
        self.commands: dict[str, dict] = {}
        self.camera_messages: list[dict] = []
        self.notifications: list[dict] = []
        self.theme: dict | None = None

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self, timeout_s: float = 20.0) -> WireClient:
        """Connect, announce a camera and wait until the server's replay is complete."""
        self._thread = threading.Thread(target=self._run, name=f"wire-client {self.url}", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self.replay_done.wait(0.05):
            if self.closed.is_set() or time.monotonic() > deadline:
                self.close()
                raise ConnectionError(
                    f"no end-of-replay from {self.url} within {timeout_s} s "
                    f"(connection error: {repr(self.error)[:500]})"
                )
        return self

    def close(self) -> None:
        """Close the connection (websocket close handshake) and wait for the thread to end."""
        self._closing.set()
        loop, socket = self._loop, self._socket
        if loop is not None and socket is not None and not self.closed.is_set():
            try:
                # The receive loop ends when the server answers the close, and the thread's loop
                # closes with it, so wait on the thread rather than on this task's result.
                if self.stalled or self.read_delay_s:
                    # A stalled or slow reader would first have to read everything queued before the
                    # close handshake; drop the connection instead.
                    loop.call_soon_threadsafe(socket.transport.abort)
                else:
                    loop.call_soon_threadsafe(lambda: asyncio.ensure_future(socket.close()))
            except RuntimeError:  # the loop has already finished
                pass
        self.closed.wait(10.0)
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as error:  # noqa: BLE001 - reported through .error
            self.error = error
        finally:
            # Let websockets' own tasks finish so closing the loop leaves nothing pending.
            pending = [task for task in asyncio.all_tasks(loop) if not task.done()]
            for task in pending:
                task.cancel()
            if pending:
                loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            loop.run_until_complete(loop.shutdown_asyncgens())
            self.closed.set()
            with self._condition:
                self._condition.notify_all()
            loop.close()

    async def _main(self) -> None:
        options = {"ssl": self.ssl_context} if self.ssl_context is not None else {}
        if self.receive_buffer is not None:
            options["sock"] = await self._small_buffer_socket()
        # No keepalive pings: a browser sends none. A slow reader's own pings would time out behind the
        # frames it has not read yet, and it would drop itself, which no browser does.
        async with websockets.connect(
            self.url, subprotocols=[SUBPROTOCOL], max_size=None, compression=None, open_timeout=20,
            ping_interval=None, **options
        ) as socket:
            self._socket = socket
            await socket.send(self._camera_message(*self._camera))
            async for data in socket:
                if self._closing.is_set():
                    return
                self._on_frame(data)
                if self.stalled and self.replay_done.is_set():
                    # Stop reading entirely; the connection stays open until close().
                    await socket.wait_closed()
                    return
                if self.read_delay_s:
                    await asyncio.sleep(self.read_delay_s)

    async def _small_buffer_socket(self) -> stdlib_socket.socket:
        parts = urllib.parse.urlsplit(self.url)
        loop = asyncio.get_running_loop()
        port = parts.port or (443 if parts.scheme == "wss" else 80)
        address = (await loop.getaddrinfo(parts.hostname, port, type=stdlib_socket.SOCK_STREAM))[0]
        sock = stdlib_socket.socket(address[0], stdlib_socket.SOCK_STREAM)
        # Before connecting: the window the kernel advertises is settled in the handshake.
        sock.setsockopt(stdlib_socket.SOL_SOCKET, stdlib_socket.SO_RCVBUF, int(self.receive_buffer))
        sock.setblocking(False)
        await asyncio.wait_for(loop.sock_connect(sock, address[4]), 20.0)
        return sock

    # --- receiving ---------------------------------------------------------------------------

    def _on_frame(self, data: bytes) -> None:
        messages, _ = decode_frame(data, with_buffers=self.mirror)
        now = time.perf_counter()
        with self._condition:
            stats = self.stats
            if stats.frames == 0:
                stats.first_frame_s = now
            stats.frames += 1
            stats.bytes += len(data)
            stats.last_frame_s = now
            has_pose = has_vertices = has_bones = False
            for message in messages:
                kind = message.get("type", "?")
                stats.messages[kind] += 1
                if kind in POSE_TYPES:
                    has_pose = True
                elif kind in BONE_TYPES:
                    has_bones = True
                elif (
                    kind == "SceneNodeUpdateMessage" and DEFORMATION_KEYS & message.get("updates", {}).keys()
                ):
                    has_vertices = True
                elif kind == "ReplayDoneMessage":
                    self.replay_done.set()
                if self.mirror:
                    self._apply(kind, message)
            stats.pose_frames += has_pose
            stats.vertex_frames += has_vertices
            stats.bone_frames += has_bones
            stats.deformation_frames += has_vertices or has_bones
            self._condition.notify_all()

    def _apply(self, kind: str, message: dict) -> None:
        owner = message.get("owner", "")
        if kind.endswith("Message") and "name" in message and "props" in message:
            self.nodes[(owner, message["name"])] = {
                "kind": kind,
                "props": dict(message["props"]),
                "visible": True,
                "wxyz": message.get("wxyz"),
                "position": message.get("position"),
            }
            return
        if kind == "RemoveSceneNodeMessage":
            self.nodes.pop((owner, message["name"]), None)
        elif kind == "SceneNodeUpdateMessage":
            node = self.nodes.get((owner, message["name"]))
            for key, value in message["updates"].items():
                self.node_updates[message["name"]][key] += 1
                if node is not None:
                    node["props"][key] = value
        elif kind in ("SetOrientationMessage", "SetPositionMessage"):
            key = "wxyz" if kind == "SetOrientationMessage" else "position"
            self.node_updates[message["name"]][key] += 1
            node = self.nodes.get((owner, message["name"]))
            if node is not None:
                node[key] = message[key]
        elif kind in BONE_TYPES:
            self.node_updates[message["name"]]["bones"] += 1
        elif kind == "SetSceneNodeVisibilityMessage":
            self.node_updates[message["name"]]["visible"] += 1
            node = self.nodes.get((owner, message["name"]))
            if node is not None:
                node["visible"] = bool(message["visible"])
        elif "uuid" in message and "props" in message and kind.startswith("Gui"):
            self.gui[message["uuid"]] = GuiElement(
                message["uuid"],
                kind,
                dict(message["props"]),
                message.get("value"),
                message.get("container_uuid", ""),
            )
        elif kind == "GuiUpdateMessage":
            element = self.gui.get(message["uuid"])
            if element is not None:
                for key, value in message["updates"].items():
                    if key == "value":
                        element.value = value
                    else:
                        element.props[key] = value
        elif kind == "GuiRemoveMessage":
            self.gui.pop(message["uuid"], None)
        elif kind == "RegisterCommandMessage":
            self.commands[message["uuid"]] = dict(message["props"])
        elif kind == "RemoveCommandMessage":
            self.commands.pop(message.get("uuid"), None)
        elif kind == "CommandUpdateMessage":
            if message.get("uuid") in self.commands:
                self.commands[message["uuid"]].update(message.get("updates", {}))
        elif kind.startswith("SetCamera"):
            self.camera_messages.append(message)
        elif kind == "NotificationShowMessage":
            self.notifications.append(message)
        elif kind == "ThemeConfigurationMessage":
            self.theme = message

    # --- queries -----------------------------------------------------------------------------

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float = 30.0) -> bool:
        """Block until ``predicate()`` (evaluated under the client's lock) holds; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._condition:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.closed.is_set():
                    return predicate()
                self._condition.wait(min(remaining, 0.1))
            return True

    def update_count(self, name: str, key: str) -> int:
        with self._condition:
            return self.node_updates[name][key]

    def node(self, name: str, owner: str | None = None) -> dict | None:
        """The effective variant of node ``name``: a client-scoped one shadows the broadcast one."""
        with self._condition:
            if owner is not None:
                return self.nodes.get((owner, name))
            variants = [(o, n) for (o, n) in self.nodes if n == name]
            variants.sort(key=lambda key: key[0] == "")  # client-scoped first
            return self.nodes[variants[0]] if variants else None

    def find_gui(self, label: str, kind: str | None = None) -> GuiElement:
        """The GUI element whose label (or, for markdown, content) equals ``label``."""
        with self._condition:
            matches = [
                e
                for e in self.gui.values()
                if e.props.get("label") == label and (kind is None or e.kind == kind)
            ]
        if len(matches) != 1:
            raise LookupError(
                f"{len(matches)} GUI elements labelled {label!r} (kind {kind}); "
                f"labels: {sorted(str(e.props.get('label')) for e in self.gui.values())}"
            )
        return matches[0]

    def wait_gui(self, label: str, kind: str | None = None, timeout_s: float = 10.0) -> GuiElement:
        """Like :meth:`find_gui`, waiting for the element to arrive (a browser's panel is built
        after its first camera message, so it can trail the scene replay)."""
        self.wait_until(
            lambda: any(
                e.props.get("label") == label and (kind is None or e.kind == kind) for e in self.gui.values()
            ),
            timeout_s,
        )
        return self.find_gui(label, kind)

    def has_gui(self, label: str) -> bool:
        with self._condition:
            return any(e.props.get("label") == label for e in self.gui.values())

    def wait_command(self, label: str, timeout_s: float = 10.0) -> str:
        """Like :meth:`find_command`, waiting for the command to arrive (a browser's commands are
        registered after its panel, so they can trail its first widgets)."""
        self.wait_until(lambda: any(p.get("label") == label for p in self.commands.values()), timeout_s)
        return self.find_command(label)

    def find_command(self, label: str) -> str:
        with self._condition:
            for uuid, props in self.commands.items():
                if props.get("label") == label:
                    return uuid
        raise LookupError(
            f"no command {label!r}; commands: {sorted(p.get('label') for p in self.commands.values())}"
        )

    # --- sending -----------------------------------------------------------------------------

    def send_raw(self, data: bytes) -> None:
        loop = self._loop
        if loop is None or self._socket is None:
            raise RuntimeError("not connected")
        asyncio.run_coroutine_threadsafe(self._socket.send(data), loop).result(timeout=5.0)

    def send(self, type_name: str, **fields: Any) -> None:
        self.send_raw(encode_message(type_name, **fields))

    def set_value(self, uuid: str, value: Any) -> None:
        """What the browser sends when an input changes."""
        self.send("GuiUpdateMessage", uuid=uuid, updates={"value": value})

    def click(self, uuid: str) -> None:
        """What the browser sends when a button is clicked."""
        self.send("GuiUpdateMessage", uuid=uuid, updates={"value": True})

    def trigger(self, uuid: str) -> None:
        """What the browser sends when a command's hotkey is pressed."""
        self.send("CommandTriggerMessage", uuid=uuid)

    def send_camera(self, position, look_at) -> None:
        self.send_raw(self._camera_message(position, look_at))

    @staticmethod
    def _camera_message(position, look_at) -> bytes:
        position = np.asarray(position, dtype=float)
        look_at = np.asarray(look_at, dtype=float)
        forward = look_at - position
        forward /= np.linalg.norm(forward)
        # OpenCV camera: +Z forward, -Y up; world up is +Z.
        right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
        if np.linalg.norm(right) < 1e-9:
            right = np.array([1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.column_stack([right, down, forward])
        wxyz = viser.transforms.SO3.from_matrix(rotation).wxyz
        return encode_message(
            "ViewerCameraMessage",
            wxyz=tuple(map(float, wxyz)),
            position=tuple(map(float, position)),
            fov=1.0,
            near=0.01,
            far=100.0,
            image_height=720,
            image_width=1280,
            look_at=tuple(map(float, look_at)),
            up_direction=(0.0, 0.0, 1.0),
        )
