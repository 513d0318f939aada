"""Haptic devices: tool-tip position in, force out, buttons.

Three implementations of one small interface (:class:`HapticDevice`: ``read()``, ``send_force()``,
``close()``):

* :class:`ScriptedStylus` follows a path over time (lessons, tests, the benchmark); deterministic for
  a given clock.
* :class:`MouseStylus` is fed target positions from the UI thread (viser delivers drags at about 20 Hz)
  and renders between them by delayed linear interpolation (see :mod:`server.haptics.samples`).
* :class:`OpenHapticsDevice` drives a 3D Systems Touch/Phantom through the optional ``pyOpenHaptics``
  package (``pip install -e '.[haptics]'``). Importing this module never needs it; constructing the
  device without it, or without a device, raises one :class:`DeviceUnavailable` saying what is missing.

How devices meet the force loop: the loop never calls Python. A device writes timestamped samples into
its loop slot's ring (:meth:`HapticLoop.attach <server.haptics.loop.HapticLoop.attach>` connects it)
and the loop's outputs are read back per slot. A real device has its own servo thread (OpenHaptics
calls a callback at about 1 kHz): :class:`OpenHapticsDevice`'s callback copies the device position into
the slot's ring and sends the slot's latest force to the motors; the force itself is computed by the
loop, so a starved servo callback delays the force by a tick but never changes it.
"""

from __future__ import annotations

import importlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .samples import SampleRing

__all__ = [
    "INSTALL_HINT",
    "DeviceLimits",
    "DeviceState",
    "DeviceUnavailable",
    "HapticDevice",
    "MouseStylus",
    "OpenHapticsDevice",
    "ScriptedStylus",
]

INSTALL_HINT = "pip install -e '.[haptics]'"
#: Bit 0 of ``DeviceState.buttons``: the stylus is engaged (pressed / in use).
BUTTON_ENGAGED = 1


class DeviceUnavailable(RuntimeError):
    """A haptic device cannot be used: its library is missing or no device was found."""


@dataclass(frozen=True)
class DeviceLimits:
    """What the device can render. Defaults are a 3D Systems Touch (CHAI3D's figures), Ribcage's default
    device; the damping limit is a design value, not a specification."""

    max_force_n: float = 3.3
    max_stiffness_n_per_m: float = 400.0
    max_damping_n_s_per_m: float = 2.0

    def __post_init__(self) -> None:
        for name in ("max_force_n", "max_stiffness_n_per_m", "max_damping_n_s_per_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"DeviceLimits: {name} must be a finite number >= 0, got {value!r}")
        if self.max_stiffness_n_per_m <= 0:
            raise ValueError(f"DeviceLimits: max_stiffness_n_per_m must be > 0, got {self.max_stiffness_n_per_m!r}")

    def as_array(self) -> np.ndarray:
        """float64 (3,): stiffness, force, damping, in the order the kernels read them."""
        return np.array([self.max_stiffness_n_per_m, self.max_force_n, self.max_damping_n_s_per_m])


@dataclass(frozen=True)
class DeviceState:
    """One reading of a device."""

    position: np.ndarray
    """(3,) float64 tool-tip position in the scene frame, metres."""
    buttons: int
    """Bit mask; bit 0 (``BUTTON_ENGAGED``) set while the stylus is engaged."""
    timestamp: float
    """``time.monotonic()`` seconds of the reading."""

    @property
    def engaged(self) -> bool:
        return bool(self.buttons & BUTTON_ENGAGED)


def _point(value, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,):
        raise ValueError(f"{name} must have shape (3,); shape is {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return array.copy()


class HapticDevice:
    """The device interface. Subclasses implement :meth:`read`; forces are validated here."""

    limits: DeviceLimits

    def __init__(self, limits: DeviceLimits | None = None) -> None:
        self.limits = limits or DeviceLimits()
        self.last_force = np.zeros(3)
        #: Where a device with motors gets the force to render: set by ``HapticLoop.attach`` to read its
        #: slot's latest output, so the servo callback needs nobody to forward it.
        self.force_source: Callable[[], np.ndarray] | None = None
        self._sinks: list[SampleRing] = []
        self._sink_lock = threading.Lock()

    def read(self) -> DeviceState:
        raise NotImplementedError

    def send_force(self, force) -> None:
        """Record (and for a real device, render) ``force`` (3,) newtons, clamped to the device's maximum."""
        force = _point(force, "force")
        magnitude = float(np.linalg.norm(force))
        if magnitude > self.limits.max_force_n:
            force *= self.limits.max_force_n / magnitude
        self.last_force = force

    def close(self) -> None:
        """Release the device; reading afterwards is an error for real devices."""

    def connect(self, ring: SampleRing) -> None:
        """Mirror this device's samples into ``ring`` (a force-loop slot) from now on."""
        with self._sink_lock:
            self._sinks.append(ring)

    def disconnect(self, ring: SampleRing) -> None:
        with self._sink_lock:
            self._sinks = [sink for sink in self._sinks if sink is not ring]

    def _publish(self, t: float, position, engaged: bool) -> None:
        with self._sink_lock:
            sinks = list(self._sinks)
        for sink in sinks:
            sink.push(t, position, engaged)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- scripted ------------------------------------------------------------------------------------


class ScriptedStylus(HapticDevice):
    """A stylus that follows a path: ``path(t) -> (3,)`` for t seconds since start, or keyframes.

    Args:
        path: a callable of elapsed seconds, or a sequence of ``(t, (x, y, z))`` keyframes with strictly
            increasing times, linearly interpolated (held before the first and after the last).
        clock: monotonic seconds (tests pass a fake one, which makes every reading deterministic).
        start: clock time of t = 0 (default: now).
    """

    def __init__(self, path, *, clock: Callable[[], float] = time.monotonic, start: float | None = None,
                 limits: DeviceLimits | None = None) -> None:
        super().__init__(limits)
        self._clock = clock
        self.start = float(clock() if start is None else start)
        if callable(path):
            self._function = path
            self._times = None
            self._points = None
            _point(path(0.0), "path(0)")
        else:
            self._function = None
            self._times, self._points = self._keyframes(path)
        self._closed = False

    @staticmethod
    def _keyframes(path) -> tuple[np.ndarray, np.ndarray]:
        try:
            frames = [(float(t), _point(p, f"keyframe {i} position")) for i, (t, p) in enumerate(path)]
        except (TypeError, ValueError) as error:
            raise ValueError(f"path must be a callable t -> (3,) or a sequence of (t, (x, y, z)) keyframes: {error}") from None
        if not frames:
            raise ValueError("path has no keyframes")
        times = np.array([t for t, _ in frames])
        if not np.isfinite(times).all() or (np.diff(times) <= 0).any():
            raise ValueError(f"keyframe times must be finite and strictly increasing, got {times.tolist()}")
        return times, np.array([p for _, p in frames])

    @property
    def duration(self) -> float:
        """Seconds until the last keyframe (infinite for a callable path)."""
        return math.inf if self._times is None else float(self._times[-1])

    def position_at(self, elapsed: float) -> np.ndarray:
        """Tip position ``elapsed`` seconds after the start."""
        if self._function is not None:
            return _point(self._function(float(elapsed)), f"path({elapsed!r})")
        times, points = self._times, self._points
        return np.array([np.interp(elapsed, times, points[:, axis]) for axis in range(3)])

    def read(self) -> DeviceState:
        if self._closed:
            raise RuntimeError("ScriptedStylus is closed")
        now = float(self._clock())
        return DeviceState(self.position_at(now - self.start), BUTTON_ENGAGED, now)

    def samples(self, t_from: float, t_to: float, step: float) -> np.ndarray:
        """(n, 5) rows (clock time, x, y, z, engaged) every ``step`` seconds of clock time in
        [t_from, t_to], plus every keyframe inside, so the loop's linear interpolation reproduces a
        keyframed path exactly."""
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"step must be > 0, got {step!r}")
        times = np.arange(t_from, t_to + 0.5 * step, step)
        if self._times is not None:
            inside = self._times + self.start
            times = np.union1d(times, inside[(inside >= t_from) & (inside <= t_to)])
        rows = np.empty((times.size, 5))
        rows[:, 0] = times
        for i, t in enumerate(times):
            rows[i, 1:4] = self.position_at(t - self.start)
        rows[:, 4] = 1.0
        return rows

    def close(self) -> None:
        self._closed = True


# --- mouse ---------------------------------------------------------------------------------------


class MouseStylus(HapticDevice):
    """A stylus steered by the browser: the UI thread calls :meth:`set_target` with each drag update.

    Args:
        input_delay_s: how far behind the newest target the tip is rendered (one input period: viser
            throttles drags to 50 ms). See :mod:`server.haptics.samples` for why a delay.
        clock: monotonic seconds.
    """

    def __init__(self, *, input_delay_s: float = 0.05, clock: Callable[[], float] = time.monotonic,
                 limits: DeviceLimits | None = None) -> None:
        super().__init__(limits)
        if not (math.isfinite(input_delay_s) and 0.0 <= input_delay_s <= 1.0):
            raise ValueError(f"input_delay_s must be in [0, 1] seconds, got {input_delay_s!r}")
        self.input_delay_s = float(input_delay_s)
        self._clock = clock
        self._ring = SampleRing()

    def set_target(self, position, t: float | None = None) -> None:
        """Where the user put the tip (scene frame, metres) at time ``t`` (default: now). Thread-safe."""
        position = _point(position, "position")
        t = float(self._clock() if t is None else t)
        t = self._ring.push(t, position, True)
        self._publish(t, position, True)

    def lift(self, t: float | None = None) -> None:
        """The user let go: the stylus disengages (and stops pressing) at time ``t`` (default: now)."""
        position = self._ring.last_position()
        if position is None:
            return
        t = float(self._clock() if t is None else t)
        t = self._ring.push(t, position, False)
        self._publish(t, position, False)

    def read(self, t: float | None = None) -> DeviceState:
        """The tip the loop renders at time ``t`` (default: now): the targets, delayed and interpolated."""
        now = float(self._clock() if t is None else t)
        position, _, engaged = self._ring.sample_at(now - self.input_delay_s)
        return DeviceState(position, BUTTON_ENGAGED if engaged else 0, now)


# --- OpenHaptics ---------------------------------------------------------------------------------


def _import_openhaptics():
    """(hd, hd_device, hd_callback) modules of pyOpenHaptics, or DeviceUnavailable saying what is missing."""
    try:
        hd = importlib.import_module("pyOpenHaptics.hd")
        hd_device = importlib.import_module("pyOpenHaptics.hd_device")
        hd_callback = importlib.import_module("pyOpenHaptics.hd_callback")
    except ImportError as error:
        raise DeviceUnavailable(
            f"the OpenHaptics stylus needs the optional pyOpenHaptics package, which is not installed "
            f"({error}); install it with {INSTALL_HINT}, plus 3D Systems' OpenHaptics runtime and the "
            f"device driver"
        ) from error
    except OSError as error:
        # pyOpenHaptics loads libHD.so (HD.dll) when imported.
        raise DeviceUnavailable(
            f"pyOpenHaptics is installed but the OpenHaptics runtime library could not be loaded ({error}); "
            f"install 3D Systems' OpenHaptics and the Touch device driver"
        ) from error
    return hd, hd_device, hd_callback


class OpenHapticsDevice(HapticDevice):
    """A 3D Systems Touch / Phantom through ``pyOpenHaptics`` (an optional extra).

    OpenHaptics calls :meth:`_servo` on its own servo thread at about 1 kHz. Each call reads the device
    transform and buttons, maps the position into the scene (``rotation @ (scale * p_device) + origin``;
    the device reports millimetres), mirrors it into the connected force-loop slots, and renders the
    slot's latest force (``force_source``, set by ``HapticLoop.attach``; without a loop, the force last
    given to :meth:`send_force`) rotated back into the device frame. pyOpenHaptics's callback is Python,
    so it takes the GIL for some microseconds per tick and can be delayed by other Python threads; the
    force computation itself stays in the loop. A GIL-free servo would register a numba ``cfunc`` with
    ``hdScheduleAsynchronous`` that reads libHD through ctypes pointers, as the loop reads the clock.

    Raises:
        DeviceUnavailable: pyOpenHaptics or its runtime is missing, or no device called
            ``device_name`` was found.
    """

    def __init__(self, device_name: str = "Default Device", *, scale: float = 1e-3, origin=(0.0, 0.0, 0.0),
                 rotation=None, limits: DeviceLimits | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(limits)
        self._hd, hd_device, hd_callback = _import_openhaptics()
        self._clock = clock
        self._scale = float(scale)
        self._origin = _point(origin, "origin")
        self._rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        if self._rotation.shape != (3, 3):
            raise ValueError(f"rotation must have shape (3, 3); shape is {self._rotation.shape}")
        self._state_lock = threading.Lock()
        self._state = DeviceState(self._origin.copy(), 0, clock())
        self._device_force = [0.0, 0.0, 0.0]
        self._callback = hd_callback.hd_callback(self._servo)
        try:
            self._device = hd_device.HapticDevice(callback=self._callback, device_name=device_name,
                                                  scheduler_type="async")
        except Exception as error:
            raise DeviceUnavailable(f"no OpenHaptics device {device_name!r} could be opened: {error}") from error
        # pyOpenHaptics reports a missing device by printing and leaving a bad handle, not by raising.
        bad = getattr(self._hd, "HD_BAD_HANDLE", 0)
        if getattr(self._device, "id", None) in (None, bad):
            raise DeviceUnavailable(
                f"no OpenHaptics device {device_name!r} was found; check that it is plugged in, powered, and "
                f"set up with 3D Systems' Touch Setup"
            )

    def _servo(self) -> None:
        transform = self._hd.get_transform()
        device_position = np.array([transform[3][0], transform[3][1], transform[3][2]], dtype=np.float64)
        position = self._rotation @ (self._scale * device_position) + self._origin
        buttons = int(self._hd.get_buttons())
        now = float(self._clock())
        with self._state_lock:
            self._state = DeviceState(position, buttons, now)
        self._publish(now, position, bool(buttons & BUTTON_ENGAGED))
        if self.force_source is not None:
            self.send_force(self.force_source())
        with self._state_lock:
            force = list(self._device_force)
        self._hd.set_force(force)

    def read(self) -> DeviceState:
        with self._state_lock:
            return self._state

    def send_force(self, force) -> None:
        super().send_force(force)
        device_force = self._rotation.T @ self.last_force
        with self._state_lock:
            self._device_force = [float(v) for v in device_force]

    def close(self) -> None:
        device, self._device = getattr(self, "_device", None), None
        if device is not None:
            device.close()

