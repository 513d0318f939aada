"""The simulation in its own process, so that browsers cannot slow it down.

In one process the simulation thread shares Python's GIL with viser's event loop and the UI
thread, and both grow with the number of browsers: with the real thorax and 30 clients on a
2-core machine the in-process loop fell from 60 to about 32 steps per second (``ribcage bench
stream``). Here a child process owns the thorax and runs the same :class:`SimLoop`; the server
process only receives frames and sends commands, and each process gets a core.

* Frames travel over a pipe, latest first: the child's sender thread always sends the newest
  frame and drops the ones it could not send in time, so a busy server process can only make the
  child skip frames, never wait.
* Commands (``set_pattern``, ``set_inspiration``, ``set_exaggeration``, pause, speed, a stylus's
  press and lift) are
  synchronous calls over a second pipe; the child applies them between steps and answers with the
  new pattern, so :attr:`SimProcess.pattern` is always the thorax's.
* The thorax is built in the child from a picklable factory (``anatomy.build_thorax``), with
  its progress messages forwarded; its organs are copied to the server once.

:class:`SimProcess` offers the same interface as :class:`~server.sim_loop.SimLoop` (see
``RibcageApp``), so the app does not know which one it drives.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import signal
import threading
from collections.abc import Callable
from types import MappingProxyType

from .native_threads import use_one_blas_thread
from .sim_loop import COMMANDS, SPEED_RANGE, FrameBus, SimLoop, SimStats

__all__ = ["SimProcess"]

log = logging.getLogger(__name__)

_COMMAND_TIMEOUT_S = 30.0


# --- organs across the process boundary ----------------------------------------------------------


def _organ_payload(organ) -> tuple[type, dict]:
    # Organs keep their mappings as read-only proxies, which cannot be pickled; send plain dicts and
    # let the class rebuild (and re-check) the record on the other side.
    fields = {}
    for field in dataclasses.fields(organ):
        value = getattr(organ, field.name)
        fields[field.name] = dict(value) if isinstance(value, MappingProxyType) else value
    return type(organ), fields


def _organ_from_payload(payload: tuple[type, dict]):
    cls, fields = payload
    return cls(**fields)


# --- the child -------------------------------------------------------------------------------------


def _child_main(factory, factory_kwargs: dict, rate_hz: float, frames, commands) -> None:
    # Ctrl+C in a terminal reaches the whole process group; the server stops this process itself
    # (or it ends when the server's end of the pipe closes).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    use_one_blas_thread()
    try:

        def progress(message: str, fraction: float) -> None:
            frames.send(("progress", str(message), float(fraction)))

        try:
            thorax = factory(**factory_kwargs, progress=progress)
        except TypeError:
            thorax = factory(**factory_kwargs)
        loop = SimLoop(thorax, rate_hz=rate_hz)
        frames.send(
            (
                "ready",
                {
                    "organs": {organ_id: _organ_payload(organ) for organ_id, organ in thorax.organs.items()},
                    "rigid_ids": loop.rigid_ids,
                    "deformable_ids": loop.deformable_ids,
                    "state": _state(loop),
                },
            )
        )
    except BaseException as error:  # noqa: BLE001 - reported to the server, which shows it
        frames.send(("failed", f"{type(error).__name__}: {error}"))
        return

    latest: dict = {}
    pending = threading.Event()
    stopping = threading.Event()

    def keep(frame) -> None:  # runs on the simulation thread: just swap a reference
        latest["frame"] = frame
        pending.set()

    def sender() -> None:
        while not stopping.is_set():
            if not pending.wait(0.2):
                continue
            pending.clear()
            frame = latest.pop("frame", None)
            if frame is None:
                continue
            try:
                frames.send(("frame", frame, loop.stats()))
            except (BrokenPipeError, EOFError, OSError):
                return

    loop.add_listener(keep)
    threading.Thread(target=sender, name="ribcage-sim-sender", daemon=True).start()
    try:
        while True:
            try:
                request = commands.recv()
            except EOFError:
                break
            kind = request[0]
            if kind == "stop":
                break
            try:
                if kind == "start":
                    loop.start()
                elif kind == "command":
                    _, name, args, kwargs, settle = request
                    loop.command(name, *args, settle=settle, **kwargs)
                elif kind == "paused":
                    loop.set_paused(request[1])
                elif kind == "speed":
                    loop.set_speed(request[1])
                elif kind == "press":
                    loop.press(*request[1:])
                elif kind == "lift":
                    loop.lift(request[1])
                elif kind == "apply":
                    # A function of the thorax run between steps (self-paced mode renders breath tables).
                    commands.send(("ok", loop.apply(request[1]), _state(loop)))
                    continue
                else:
                    raise ValueError(f"unknown request {kind!r}")
                commands.send(("ok", _state(loop)))
            except ValueError as error:
                commands.send(("error", str(error), _state(loop)))
            except Exception as error:  # noqa: BLE001
                commands.send(("error", f"{type(error).__name__}: {error}", _state(loop)))
    finally:
        stopping.set()
        loop.stop()


def _state(loop: SimLoop) -> dict:
    with loop.lock:
        return {
            "pattern": loop.pattern,
            "holding": loop.holding,
            "exaggeration": loop.exaggeration,
            "paused": loop.paused,
            "speed": loop.speed,
            "time": loop.time,
        }


# --- the server side -------------------------------------------------------------------------------


class SimProcess:
    """Drives a thorax in a child process (see the module docstring).

    Args:
        factory: picklable callable building the thorax, e.g. ``anatomy.build_thorax``; it is called
            with ``factory_kwargs`` and ``progress=`` if it accepts it.
        rate_hz: the simulation's step rate.
        progress: ``progress(message, fraction)`` while the child builds the thorax.
    """

    def __init__(
        self,
        factory: Callable,
        factory_kwargs: dict | None = None,
        *,
        rate_hz: float = 60.0,
        progress: Callable[[str, float], None] | None = None,
    ) -> None:
        self.rate_hz = float(rate_hz)
        self.bus = FrameBus()
        self._factory = factory
        self._factory_kwargs = dict(factory_kwargs or {})
        self._progress = progress
        self._listeners: list[Callable] = []
        self._rpc = threading.Lock()
        self._state: dict = {}
        self._stats: SimStats | None = None
        self._ended: str | None = None
        self._stopping = False
        self._process = None
        self._receiver: threading.Thread | None = None
        self.organs: dict = {}
        self.rigid_ids: tuple[str, ...] = ()
        self.deformable_ids: tuple[str, ...] = ()

    # --- lifecycle ---------------------------------------------------------------------------

    def prepare(self, timeout_s: float = 900.0) -> SimProcess:
        """Start the child and wait until its thorax is built (the first build compiles numba)."""
        context = multiprocessing.get_context("spawn")
        frames_parent, frames_child = context.Pipe(duplex=False)
        commands_parent, commands_child = context.Pipe(duplex=True)
        self._process = context.Process(
            target=_child_main,
            name="ribcage-simulation",
            daemon=True,
            args=(self._factory, self._factory_kwargs, self.rate_hz, frames_child, commands_child),
        )
        self._process.start()
        frames_child.close()
        commands_child.close()
        self._frames, self._commands = frames_parent, commands_parent
        while True:
            if not self._frames.poll(timeout_s):
                self.stop()
                raise TimeoutError(f"the simulation process built nothing within {timeout_s:g} s")
            try:
                message = self._frames.recv()
            except EOFError:
                raise RuntimeError("the simulation process ended while building the thorax") from None
            if message[0] == "progress" and self._progress is not None:
                self._progress(message[1], message[2])
            elif message[0] == "failed":
                self.stop()
                raise RuntimeError(f"building the thorax failed: {message[1]}")
            elif message[0] == "ready":
                info = message[1]
                self.organs = {organ_id: _organ_from_payload(p) for organ_id, p in info["organs"].items()}
                self.rigid_ids = tuple(info["rigid_ids"])
                self.deformable_ids = tuple(info["deformable_ids"])
                self._state = info["state"]
                break
        self._receiver = threading.Thread(target=self._receive, name="ribcage-sim-receiver", daemon=True)
        self._receiver.start()
        return self

    def start(self) -> None:
        if self._process is None:
            self.prepare()
        self._call("start")

    def stop(self) -> None:
        process = self._process
        if process is None:
            return
        self._stopping = True
        try:
            with self._rpc:
                self._commands.send(("stop",))
        except (OSError, EOFError, AttributeError):
            pass
        process.join(timeout=5.0)
        if process.is_alive():
            process.terminate()
            process.join(timeout=2.0)
        self._process = None

    def add_listener(self, callback: Callable) -> None:
        self._listeners.append(callback)

    def _receive(self) -> None:
        while True:
            try:
                message = self._frames.recv()
            except (EOFError, OSError):
                self._ended = "the simulation process ended"
                if not self._stopping:
                    log.error("the simulation process ended unexpectedly")
                return
            if message[0] != "frame":
                continue
            _, frame, stats = message
            self._stats = stats
            self.bus.publish(frame)
            for listener in self._listeners:
                try:
                    listener(frame)
                except Exception:  # a broken listener must not stop the frames
                    log.exception("frame listener failed")

    def _call(self, *request) -> object:
        if self._ended is not None:
            raise RuntimeError(self._ended)
        with self._rpc:
            self._commands.send(request)
            if not self._commands.poll(_COMMAND_TIMEOUT_S):
                raise TimeoutError(
                    f"the simulation did not answer {request[0]!r} within {_COMMAND_TIMEOUT_S:g} s"
                )
            reply = self._commands.recv()
        self._state = reply[-1]
        if reply[0] == "error":
            raise ValueError(reply[1])
        return reply[1] if len(reply) == 3 else None

    # --- the simulation interface (same as SimLoop) -------------------------------------------

    def command(self, name: str, *args, settle: bool = False, **kwargs) -> None:
        if name not in COMMANDS:
            raise ValueError(f"unknown simulation command {name!r}; known: {', '.join(COMMANDS)}")
        self._call("command", name, args, kwargs, settle)

    def set_paused(self, paused: bool) -> None:
        self._call("paused", bool(paused))

    def set_speed(self, speed: float) -> None:
        low, high = SPEED_RANGE
        speed = float(speed)
        if not low <= speed <= high:
            raise ValueError(f"speed={speed!r} is out of range; allowed {low:g} <= speed <= {high:g}")
        self._call("speed", speed)

    def press(self, key: str, organ_id: str, point, displacement) -> None:
        """See :meth:`SimLoop.press`; a plain round trip (a few ms: the child answers between steps)."""
        self._call("press", str(key), str(organ_id), [float(v) for v in point], [float(v) for v in displacement])

    def lift(self, key: str) -> None:
        self._call("lift", str(key))

    def apply(self, change: Callable) -> object:
        """Run ``change(thorax)`` in the child between steps and return its result, as
        :meth:`SimLoop.apply` does in this process; ``change`` and its result must pickle (a
        module-level function, or a ``functools.partial`` of one)."""
        return self._call("apply", change)

    def _fresh(self, key: str, frame_key: str):
        """The newer of the last frame's and the last command reply's view of ``key``."""
        frame = self.bus.latest()
        if frame is not None and frame.sim_time > float(self._state.get("time", 0.0)):
            return getattr(frame, frame_key)
        return self._state.get(key)

    @property
    def paused(self) -> bool:
        return bool(self._fresh("paused", "paused"))

    @property
    def speed(self) -> float:
        return float(self._state.get("speed", 1.0))

    @property
    def pattern(self):
        return self._state["pattern"]

    @property
    def holding(self) -> bool:
        return bool(self._fresh("holding", "holding"))

    @property
    def exaggeration(self) -> float:
        return float(self._state.get("exaggeration", 1.0))

    @property
    def time(self) -> float:
        frame = self.bus.latest()
        return float(frame.sim_time) if frame is not None else float(self._state.get("time", 0.0))

    def stats(self) -> SimStats:
        if self._stats is not None:
            stats = self._stats
            if self._ended is not None:
                stats = dataclasses.replace(stats, last_error=self._ended)
            return stats
        return SimStats(self.rate_hz, 0.0, 0, 0, 0.0, 0.0, 0, self._ended)
