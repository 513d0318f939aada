"""The fixed-rate simulation thread: advances the one shared thorax and publishes frames.

The loop follows the MuJoCo viewer's pattern (``python/mujoco/viewer.py``, ``_physics_loop``): a
fixed step on a wall-clock schedule, and when the schedule falls more than ``MAX_LAG_PERIODS``
behind (a long GC pause, a busy machine) it re-syncs to now instead of running the missed steps
back to back; a burst of catch-up steps would only make the lag worse. Nothing here talks to
viser, so a slow or stalled browser can never slow the simulation: streamers read the latest
:class:`Frame` from the :class:`FrameBus` at their own pace.

Every access to the thorax goes through :attr:`SimLoop.lock`: GUI callbacks run on viser's thread
pool and must not change the pattern half-way through a step.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["COMMANDS", "MAX_LAG_PERIODS", "SETTLE_STEPS", "TOUCH_SETTLE_STEPS", "Frame", "FrameBus", "SimLoop",
           "SimStats"]

log = logging.getLogger(__name__)

# Re-sync instead of catching up once the schedule is this many periods late.
MAX_LAG_PERIODS = 5
# After a change made while paused (scrubbing with set_inspiration), run this many steps so a
# model that relaxes toward the held volume (ChainMail) gets there; the time it adds is a hold.
SETTLE_STEPS = 12
SPEED_RANGE = (0.1, 4.0)
# While paused, a press (or the relaxation after one) still needs frames: this many are run after the
# last press or lift, at zero time step (2.5 s at 60 Hz covers the 2 s recovery).
TOUCH_SETTLE_STEPS = 150
# Rib angles feed only the 20 Hz readout plots; computing them every third step at 60 Hz keeps
# 24 rib_rotation calls out of most steps.
RIB_ANGLE_EVERY = 3
_STATS_WINDOW_S = 5.0


COMMANDS = ("set_pattern", "set_inspiration", "set_exaggeration")


def _run_command(thorax, name: str, args: tuple, kwargs: dict) -> None:
    if name == "set_exaggeration":
        thorax.exaggeration = args[0]
    else:
        getattr(thorax, name)(*args, **kwargs)


@dataclass(frozen=True)
class Frame:
    """One published simulation state. Arrays are private copies: readers never see a half step."""

    seq: int
    sim_time: float
    wall_time: float
    rigid_wxyz: np.ndarray
    """(R, 4) float64, display pose (exaggeration applied) of ``rigid_ids[i]``."""
    rigid_position: np.ndarray
    """(R, 3) float64, metres."""
    deformed: dict[str, np.ndarray]
    """Deformable organ id -> (N, 3) float32 display positions (what the browser is sent)."""
    readouts: dict
    """``thorax.readouts()``: true values, never exaggerated."""
    rib_angles: np.ndarray
    """(2, 12, 2) degrees, [side (left, right), rib - 1, (pump, bucket)]; true values."""
    paused: bool
    holding: bool
    speed: float
    exaggeration: float
    pattern_name: str
    frc_ml: float = 0.0
    """The pattern's functional residual capacity (mL), the zero of "above FRC" readouts."""
    undented: dict[str, np.ndarray] = field(default_factory=dict)
    """Organ id -> (N, 3) float32 display positions without the stylus's dent, for the organs a stylus
    is pressing now (a haptic proxy must render against these, or the surface would flee the tip)."""


class FrameBus:
    """Latest-value mailbox: publishers replace the frame, readers wait for a newer one."""

    def __init__(self) -> None:
        self._frame: Frame | None = None
        self._condition = threading.Condition()

    def publish(self, frame: Frame) -> None:
        with self._condition:
            self._frame = frame
            self._condition.notify_all()

    def latest(self) -> Frame | None:
        return self._frame

    def wait_newer(self, seq: int, timeout_s: float) -> Frame | None:
        """The latest frame if its ``seq`` exceeds ``seq``, waiting up to ``timeout_s``; else None."""
        with self._condition:
            if self._frame is None or self._frame.seq <= seq:
                self._condition.wait(timeout_s)
            frame = self._frame
        return frame if frame is not None and frame.seq > seq else None


@dataclass(frozen=True)
class SimStats:
    target_hz: float
    achieved_hz: float
    """Steps per wall second over the last few seconds (while running)."""
    steps: int
    resyncs: int
    step_ms_mean: float
    step_ms_p95: float
    frames_published: int
    last_error: str | None


class SimLoop:
    """Owns the thorax: steps it at ``rate_hz`` on its own thread and publishes frames.

    Args:
        thorax: any object honouring the simulation contract (``anatomy.Thorax`` or a test double).
        rate_hz: target step rate; each step advances ``speed / rate_hz`` simulated seconds.
        clock: monotonic seconds (tests inject a fake one).
    """

    def __init__(
        self, thorax, *, rate_hz: float = 60.0, clock: Callable[[], float] = time.perf_counter
    ) -> None:
        if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 1000.0):
            raise ValueError(f"rate_hz={rate_hz!r} is out of range; allowed 1 <= rate_hz <= 1000")
        self.thorax = thorax
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.rigid_ids: tuple[str, ...] = tuple(thorax.rigid_ids)
        self.deformable_ids: tuple[str, ...] = tuple(thorax.deformable_ids)
        self.lock = threading.RLock()
        self.bus = FrameBus()
        self._clock = clock
        self._paused = False
        self._speed = 1.0
        self._dirty = True
        self._settle = 0
        self._seq = 0
        self._steps = 0
        self._resyncs = 0
        self._step_times: deque[float] = deque(maxlen=600)
        self._step_stamps: deque[float] = deque(maxlen=int(self.rate_hz * _STATS_WINDOW_S * 2))
        self._last_error: str | None = None
        self._rib_angles = np.zeros((2, 12, 2))
        self._pressed: dict[str, str] = {}
        self._touch_steps = 0
        self._listeners: list[Callable[[Frame], None]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("SimLoop already started")
        with self.lock:
            self._publish()
        self._thread = threading.Thread(target=self._run, name="ribcage-sim", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def add_listener(self, callback: Callable[[Frame], None]) -> None:
        """Call ``callback(frame)`` on the simulation thread after each published frame (keep it cheap)."""
        self._listeners.append(callback)

    # --- control (any thread) ----------------------------------------------------------------

    @property
    def paused(self) -> bool:
        return self._paused

    def set_paused(self, paused: bool) -> None:
        with self.lock:
            self._paused = bool(paused)
            self._dirty = True

    @property
    def speed(self) -> float:
        return self._speed

    def set_speed(self, speed: float) -> None:
        speed = float(speed)
        low, high = SPEED_RANGE
        if not (math.isfinite(speed) and low <= speed <= high):
            raise ValueError(f"speed={speed!r} is out of range; allowed {low:g} <= speed <= {high:g}")
        with self.lock:
            self._speed = speed
            self._dirty = True

    def apply(self, change: Callable[[object], object], *, settle: bool = False) -> object:
        """Run ``change(thorax)`` between steps and publish the result even while paused.

        ``settle``: also run a few steps while paused (see ``SETTLE_STEPS``). Exceptions from
        ``change`` (e.g. ``ValueError`` for a bad pattern parameter) propagate to the caller.
        """
        with self.lock:
            result = change(self.thorax)
            self._dirty = True
            if settle:
                self._settle = SETTLE_STEPS
            return result

    # --- the simulation interface the app uses (shared with SimProcess) -----------------------

    @property
    def organs(self) -> dict:
        return self.thorax.organs

    @property
    def pattern(self):
        return self.thorax.pattern

    @property
    def holding(self) -> bool:
        return bool(self.thorax.holding)

    @property
    def exaggeration(self) -> float:
        return float(self.thorax.exaggeration)

    @property
    def time(self) -> float:
        return float(self.thorax.time)

    def command(self, name: str, *args, settle: bool = False, **kwargs) -> None:
        """Apply one contract call between steps: ``set_pattern``, ``set_inspiration`` or
        ``set_exaggeration`` (the ``exaggeration`` property). ``ValueError`` from the thorax propagates."""
        if name not in COMMANDS:
            raise ValueError(f"unknown simulation command {name!r}; known: {', '.join(COMMANDS)}")
        self.apply(lambda thorax: _run_command(thorax, name, args, kwargs), settle=settle)

    def press(self, key: str, organ_id: str, point, displacement) -> None:
        """A stylus (``key``) pushes ``organ_id``'s surface at ``point`` by ``displacement`` (display space,
        metres) until :meth:`lift`; see ``anatomy.Thorax.press``. ``ValueError`` propagates."""
        with self.lock:
            self.thorax.press(organ_id, point, displacement, key=key)
            self._pressed[str(key)] = organ_id
            self._touch_steps = TOUCH_SETTLE_STEPS
            self._dirty = True

    def lift(self, key: str) -> None:
        with self.lock:
            self.thorax.lift(key)
            if self._pressed.pop(str(key), None) is not None:
                self._touch_steps = TOUCH_SETTLE_STEPS
                self._dirty = True

    def stats(self) -> SimStats:
        times = sorted(self._step_times)
        stamps = list(self._step_stamps)
        achieved = 0.0
        if len(stamps) >= 2:
            recent = [s for s in stamps if s >= stamps[-1] - _STATS_WINDOW_S]
            if len(recent) >= 2 and recent[-1] > recent[0]:
                achieved = (len(recent) - 1) / (recent[-1] - recent[0])
        return SimStats(
            target_hz=self.rate_hz,
            achieved_hz=achieved,
            steps=self._steps,
            resyncs=self._resyncs,
            step_ms_mean=1000.0 * (sum(times) / len(times)) if times else 0.0,
            step_ms_p95=1000.0 * times[int(0.95 * (len(times) - 1))] if times else 0.0,
            frames_published=self._seq,
            last_error=self._last_error,
        )

    # --- the loop ----------------------------------------------------------------------------

    def _run(self) -> None:
        deadline = self._clock()
        while not self._stop.is_set():
            now = self._clock()
            if now < deadline:
                # Event.wait, not time.sleep, so stop() is answered within one period.
                self._stop.wait(deadline - now)
                continue
            started = self._clock()
            try:
                self._step()
            except Exception as error:
                log.exception("simulation step failed; pausing the simulation")
                with self.lock:
                    self._last_error = f"{type(error).__name__}: {error}"
                    self._paused = True
                    self._dirty = True
            self._step_times.append(self._clock() - started)
            deadline += self.period_s
            if self._clock() - deadline > MAX_LAG_PERIODS * self.period_s:
                # Fell behind: drop the missed steps (simulated time runs slow for a moment)
                # rather than running them back to back.
                deadline = self._clock()
                self._resyncs += 1

    def _step(self) -> None:
        with self.lock:
            advanced = False
            if not self._paused:
                self.thorax.advance(self.period_s * self._speed)
                advanced = True
            elif self._settle > 0:
                self.thorax.advance(self.period_s)
                self._settle -= 1
                advanced = True
            elif self._pressed or self._touch_steps > 0:
                self.thorax.advance(0.0)  # a dent forms (or relaxes) without the breath moving on
                if not self._pressed:
                    self._touch_steps -= 1
                advanced = True
            if advanced:
                self._steps += 1
                self._step_stamps.append(self._clock())
            if advanced or self._dirty:
                self._dirty = False
                frame = self._publish(fresh_angles=not advanced or self._steps % RIB_ANGLE_EVERY == 0)
            else:
                frame = None
        if frame is not None:
            for listener in self._listeners:
                try:
                    listener(frame)
                except Exception:  # a broken listener must not stop the simulation
                    log.exception("frame listener failed")

    def _undented(self) -> dict[str, np.ndarray]:
        if not self._pressed:
            return {}
        surfaces = self.thorax.touch_surfaces(sorted(set(self._pressed.values())))
        return {organ_id: np.asarray(v, dtype=np.float32) for organ_id, v in surfaces.items()}

    def _publish(self, fresh_angles: bool = True) -> Frame:
        thorax = self.thorax
        # Without exaggeration the display pose is the pose; the plain getters skip the rescaling
        # (ten times cheaper for the model's rigid poses, measured).
        exaggerated = float(thorax.exaggeration) != 1.0
        get_pose = "display_pose" if exaggerated else "pose"
        get_positions = "display_positions" if exaggerated else "positions"
        get_pose = getattr(thorax, get_pose) if self.rigid_ids else None
        get_positions = getattr(thorax, get_positions) if self.deformable_ids else None
        wxyz = np.empty((len(self.rigid_ids), 4))
        position = np.empty((len(self.rigid_ids), 3))
        for i, organ_id in enumerate(self.rigid_ids):
            q, t = get_pose(organ_id)
            wxyz[i] = q
            position[i] = t
        deformed = {
            organ_id: np.asarray(get_positions(organ_id), dtype=np.float32)
            for organ_id in self.deformable_ids
        }
        if fresh_angles:
            angles = np.empty((2, 12, 2))
            for s, side in enumerate(("left", "right")):
                for number in range(1, 13):
                    angles[s, number - 1] = thorax.rib_rotation(side, number)
            self._rib_angles = angles
        self._seq += 1
        pattern = thorax.pattern
        frame = Frame(
            seq=self._seq,
            sim_time=float(thorax.time),
            wall_time=time.time(),
            rigid_wxyz=wxyz,
            rigid_position=position,
            deformed=deformed,
            readouts=dict(thorax.readouts()),
            rib_angles=self._rib_angles,
            paused=self._paused,
            holding=bool(thorax.holding),
            speed=self._speed,
            exaggeration=float(thorax.exaggeration),
            pattern_name=str(pattern.name),
            frc_ml=float(pattern.volumes.frc_ml),
            undented=self._undented(),
        )
        self.bus.publish(frame)
        return frame
