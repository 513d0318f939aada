"""The 1 kHz force loop, which the rest of the process cannot starve.

Python's GIL is shared with the simulation and viser and is handed over only every 5 ms (the switch
interval), so a tick written in Python would wait whole milliseconds whenever another thread computes.
Here the *whole* loop, waits included, is one ``nogil`` numba function (:func:`run_loop`): it reads
the clock (``clock_gettime`` through ctypes, :mod:`server.haptics.clock`), sleeps until shortly before
each 1 ms deadline and spins the rest, interpolates each probe's input samples, renders it
(:func:`server.haptics.proxy.probe_tick`), writes outputs and timing histograms into shared arrays, and
returns when the stop flag is set. Python only writes input samples and reads outputs.

Two hosts for the same kernel (``mode``):

* ``"thread"``: a thread of this process.
* ``"process"``: a child process; surfaces, inputs and outputs live in ``multiprocessing.shared_memory``.

Measured with ``ribcage bench haptics`` on the shared 2-core development VM (Xeon, Python 3.11, numba
0.68), four runs of 60 s per variant, other sessions' test suites running meanwhile (load average 2-5).
Each run: the real thorax breathing in the served app (its SimLoop on a thread of this process), the
surfaces updated from every frame, 10 websocket clients, one scripted stylus pressing and sliding on the
right lung (in contact 100 % of the ticks), and a thread of this process holding the GIL three quarters
of the time with Python and numba work::

    variant   rate Hz (4 runs)            p99 period ms        worst ms     kernel us median / p99
    thread    999.5  994.7  996.8  997.7  1.002 1.030 1.012 1.010   8 38 30 44   2.8-6.1 / 8.5-34
    process   996.9  998.7  998.4  992.6  1.002 1.010 1.004 1.012  38  8  8 39   3.0-6.1 / 9.1-16

The two hold 1 kHz equally well: the median period is 1.000 ms and the p99 at most 1.03 ms in every
run, and both lose the odd tens of milliseconds (the resyncs behind the rate dips), which a real-time
thread should only lose to the VM itself being descheduled (it reported about 3 % steal time). The GIL
does not reach a nogil loop, so what remains is scheduling, which both variants face alike. The default is therefore
``"thread"``: no shared-memory segment to clean up, a start in milliseconds instead of a process spawn
(plus, on a cold cache, a numba compile in the child), and nothing that can outlive the server.

Scheduling matters more than the variant: without real-time priority the same loop, with no GIL hog and
no simulation, had a p99 period of 2.2-2.8 ms and worst periods of 53-91 ms on this machine while other
sessions ran their tests. The loop therefore asks for ``SCHED_FIFO`` (which needs root, CAP_SYS_NICE or
an rtprio limit; it falls back to nice -10, then to normal scheduling, and :attr:`HapticLoop.scheduling`
reports what it got).

Up to ``MAX_SLOTS`` probes (one per browser; in lecture mode the presenter's probe dents the organs
and the students' probes only feel them; the loop itself only computes per-slot contacts and forces).
A real device plugs in through its own servo callback (see :mod:`server.haptics.devices`): it writes
the device position into its slot's ring and sends back the slot's force.
"""

from __future__ import annotations

import ctypes
import math
import multiprocessing
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Self

import numba as nb
import numpy as np

from .clock import clock_functions, monotonic_now, sleep_until
from .devices import DeviceLimits, HapticDevice, MouseStylus, ScriptedStylus
from .proxy import (
    OUT_ORGAN,
    OUT_SIZE,
    OUT_TIP,
    SF_SIZE,
    SI_DOWN,
    SI_PRIMARY,
    SI_SIZE,
    Contact,
    probe_tick,
    tissue_table,
)
from .samples import RING_SAMPLES, SAMPLE_FIELDS, SampleRing, interpolate
from .shared import ArrayBlock
from .surfaces import SYNC_ACTIVE, SYNC_ATTACHED, SYNC_DONE, SurfaceSet

__all__ = ["DEFAULT_MODE", "MAX_SLOTS", "MODES", "HapticLoop", "LoopSnapshot", "LoopStats", "run_loop"]

MAX_SLOTS = 32
MODES = ("thread", "process")
#: Chosen from the measurement in the module docstring.
DEFAULT_MODE = "thread"
#: The loop sleeps until this long before each deadline and spins the rest: sleeping alone, the p99
#: period on this VM was 1.09 ms (wake-ups up to ~100 us late); spinning the last 200 us absorbs that
#: and still leaves 80 % of the core to others.
DEFAULT_SPIN_S = 0.0002
#: Start afresh from now, instead of running missed ticks back to back, once this many periods late.
RESYNC_PERIODS = 5.0
#: Histogram resolution and range: periods in 1 us bins up to 50 ms, kernel times in 0.1 us bins up
#: to 2 ms (the last bin of each collects everything longer).
PERIOD_BIN_S = 1e-6
PERIOD_BINS = 50_001
KERNEL_BIN_S = 1e-7
KERNEL_BINS = 20_001
#: How far ahead of now a scripted stylus's samples are written, and how often.
#: The ring holds RING_SAMPLES - 1 usable samples, so lookahead / step must stay well below that.
SCRIPT_LOOKAHEAD_S = 0.2
SCRIPT_STEP_S = 0.005
SCRIPT_REFILL_S = 0.02

# control (int64)
CTRL_STOP, CTRL_RUNNING, CTRL_TICKS, CTRL_RESYNCS, CTRL_SCHEDULING = range(5)
_SCHEDULING = ("normal", "nice", "realtime")
# params (float64)
PAR_PERIOD, PAR_SPIN, PAR_RESYNC = range(3)
# timing (float64)
TIME_START, TIME_LAST, TIME_WORST_PERIOD, TIME_WORST_KERNEL = range(4)
# per-slot parameters (float64)
SLOT_ENABLED, SLOT_DELAY = range(2)
_SLOT_PARAMS = 4


@nb.njit(nogil=True, cache=True)
def run_loop(gettime, nanosleep, control, params, timing, period_hist, kernel_hist,
             faces, face_organ, face_tissue, two_sided, vertices, grid_of, index, sync, tissues, limits, samples,
             sample_count, slot_params, state_f, state_i, out, out_seq, slot_ticks, touchable):
    """The force loop (module docstring); returns once ``control[CTRL_STOP]`` is non-zero.

    ``out_seq[s]`` is odd while slot s's output row is being written, so a reader can tell a torn row.
    ``slot_ticks[s]`` counts the ticks slot s was engaged and in contact. ``touchable[o]`` is non-zero
    for the organs the probes may touch.
    """
    timespec = np.zeros(2, dtype=np.int64)
    period = params[PAR_PERIOD]
    spin = params[PAR_SPIN]
    resync = params[PAR_RESYNC] * period
    n_slots = samples.shape[0]
    scratch = np.empty((3, grid_of.shape[1]), dtype=np.int64)
    sync[SYNC_ATTACHED] = 1
    previous = sync[SYNC_ACTIVE]
    now = monotonic_now(gettime, timespec)
    timing[TIME_START] = now
    timing[TIME_LAST] = now  # so a snapshot taken before the first tick measures from here
    deadline = now
    last_tick = -1.0
    control[CTRL_RUNNING] = 1
    while control[CTRL_STOP] == 0:
        deadline += period
        now = monotonic_now(gettime, timespec)
        if now - deadline > resync:
            deadline = now
            control[CTRL_RESYNCS] += 1
        elif deadline - now > spin:
            sleep_until(nanosleep, timespec, deadline - spin)
            now = monotonic_now(gettime, timespec)
        while now < deadline:
            now = monotonic_now(gettime, timespec)
        if last_tick >= 0.0:
            elapsed = now - last_tick
            period_hist[min(int(elapsed / PERIOD_BIN_S), PERIOD_BINS - 1)] += 1
            timing[TIME_WORST_PERIOD] = max(timing[TIME_WORST_PERIOD], elapsed)
        last_tick = now

        buffer = sync[SYNC_ACTIVE]
        for s in range(n_slots):
            if slot_params[s, SLOT_ENABLED] == 0.0:
                if state_i[s, SI_DOWN] == 0:
                    continue
                # Disabled while engaged: one more tick, disengaged, releases the probe.
                x = (out[s, OUT_TIP], out[s, OUT_TIP + 1], out[s, OUT_TIP + 2])
                engaged = False
                velocity = (0.0, 0.0, 0.0)
            else:
                x, velocity, engaged, valid = interpolate(samples[s], sample_count[s], now - slot_params[s, SLOT_DELAY])
                engaged = engaged and valid
            out_seq[s] += 1
            probe_tick(x, velocity, engaged, now, faces, face_organ, face_tissue, two_sided, vertices, grid_of, index,
                       buffer, previous, tissues, limits, state_f[s], state_i[s], out[s], touchable, scratch)
            out_seq[s] += 1
            if engaged:
                slot_ticks[s, 0] += 1
                if out[s, OUT_ORGAN] >= 0.0:
                    slot_ticks[s, 1] += 1
        sync[SYNC_DONE] = buffer
        previous = buffer

        finished = monotonic_now(gettime, timespec)
        spent = finished - now
        kernel_hist[min(int(spent / KERNEL_BIN_S), KERNEL_BINS - 1)] += 1
        timing[TIME_WORST_KERNEL] = max(timing[TIME_WORST_KERNEL], spent)
        timing[TIME_LAST] = now
        control[CTRL_TICKS] += 1
    sync[SYNC_ATTACHED] = 0
    control[CTRL_RUNNING] = 0


# --- statistics ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopSnapshot:
    """Counters and histograms at one moment; :meth:`HapticLoop.stats` reports the change between two."""

    ticks: int
    time: float
    resyncs: int
    period_hist: np.ndarray
    kernel_hist: np.ndarray
    worst_period_s: float
    worst_kernel_s: float


@dataclass(frozen=True)
class LoopStats:
    """How well the loop kept time over a window."""

    mode: str
    ticks: int
    seconds: float
    rate_hz: float
    """Ticks per second of the window (target ``1 / period``)."""
    period_median_ms: float
    period_p99_ms: float
    period_worst_ms: float
    kernel_median_us: float
    """Force computation per tick, all slots together."""
    kernel_p99_us: float
    kernel_worst_us: float
    resyncs: int
    scheduling: str
    """How the loop's thread was scheduled: "realtime", "nice" or "normal"."""

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _quantile(hist: np.ndarray, q: float, width: float) -> float:
    total = int(hist.sum())
    if total == 0:
        return math.nan
    index = int(np.searchsorted(np.cumsum(hist), q * total, side="left"))
    return (index + 0.5) * width


def _worst(hist: np.ndarray, width: float, overall: float) -> float:
    nonzero = np.flatnonzero(hist)
    if nonzero.size == 0:
        return math.nan
    if nonzero[-1] == hist.size - 1:
        return float(overall)  # beyond the histogram's range: the exact worst is the loop's overall worst
    return float((nonzero[-1] + 1) * width)


# --- the Python side -------------------------------------------------------------------------------


#: Real-time priority of the loop's thread (SCHED_FIFO, 1-99): above every ordinary thread, below the
#: kernel's own. The loop sleeps most of each period, so it takes about a fifth of a core.
REALTIME_PRIORITY = 10


def _prepare_loop_thread(realtime: bool) -> str:
    """Tune the calling thread for the loop: how it is scheduled ("realtime", "nice" or "normal")."""
    try:
        # Linux lets a sleeping thread wake up to 50 us late by default to batch wake-ups; the loop
        # wants its deadlines. Per thread, like the scheduling calls below.
        ctypes.CDLL(None).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK, 1 ns
    except (OSError, AttributeError):
        pass
    if not realtime:
        return "normal"
    # On a busy machine an ordinary thread that wakes from its sleep can wait a whole time slice of
    # someone else's (measured: 270 ms worst periods with both cores loaded); haptic servo threads run
    # at real-time priority for this reason (OpenHaptics schedules its callbacks at its maximum).
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
        return "realtime"
    except (OSError, AttributeError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice"
    except (OSError, AttributeError):
        return "normal"


def _kernel_arguments(surfaces: Mapping[str, np.ndarray], loop: Mapping[str, np.ndarray]) -> tuple:
    gettime, nanosleep = clock_functions()
    return (gettime, nanosleep, loop["control"], loop["params"], loop["timing"], loop["period_hist"],
            loop["kernel_hist"], surfaces["faces"], surfaces["face_organ"], surfaces["face_tissue"],
            surfaces["two_sided"], surfaces["vertices"], surfaces["grid_of"],
            (surfaces["cell_pool"], surfaces["item_pool"], surfaces["cell_base"], surfaces["item_base"],
             surfaces["grid_real"], surfaces["grid_int"]), surfaces["sync"], loop["tissues"],
            loop["limits"], loop["samples"], loop["sample_count"], loop["slot_params"], loop["state_f"],
            loop["state_i"], loop["out"], loop["out_seq"], loop["slot_ticks"], loop["touchable"])


def _process_main(surface_spec, loop_spec, realtime: bool, parent_pid: int) -> None:
    """The child's whole life: attach the shared arrays, run the kernel until stopped."""
    surfaces = ArrayBlock.attach(surface_spec)
    loop = ArrayBlock.attach(loop_spec)
    control = loop.arrays["control"]

    def watch_parent() -> None:
        # A server killed outright cannot stop its loop; a real-time loop spinning on without it would
        # keep a fifth of a core busy forever. (The kernel is nogil, so this thread gets the GIL.)
        while not control[CTRL_STOP]:
            if os.getppid() != parent_pid:
                control[CTRL_STOP] = 1
            time.sleep(0.5)

    threading.Thread(target=watch_parent, name="ribcage-haptics-watchdog", daemon=True).start()
    try:
        control[CTRL_SCHEDULING] = _SCHEDULING.index(_prepare_loop_thread(realtime))
        run_loop(*_kernel_arguments(surfaces.arrays, loop.arrays))
    finally:
        loop.close()
        surfaces.close()


class _ScriptFeeder:
    """Writes a scripted stylus's path into a slot's ring ahead of time, so the loop interpolates it
    exactly (delay 0) even when this thread waits for the GIL for a while."""

    def __init__(self, stylus: ScriptedStylus, ring: SampleRing) -> None:
        self._stylus = stylus
        self._ring = ring
        self._stop = threading.Event()
        self._written_to = time.monotonic() - SCRIPT_STEP_S
        self._thread = threading.Thread(target=self._run, name="ribcage-haptics-script", daemon=True)
        self._fill()
        self._thread.start()

    def _fill(self) -> None:
        end = time.monotonic() + SCRIPT_LOOKAHEAD_S
        if end <= self._written_to:
            return
        rows = self._stylus.samples(self._written_to + SCRIPT_STEP_S, end, SCRIPT_STEP_S)
        for t, x, y, z, _ in rows:
            self._ring.push(t, (x, y, z), True)
        if rows.size:
            self._written_to = float(rows[-1, 0])

    def _run(self) -> None:
        while not self._stop.wait(SCRIPT_REFILL_S):
            self._fill()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class HapticLoop:
    """The force loop over a :class:`SurfaceSet`, with up to ``slots`` probes.

    Args:
        surfaces: what to touch; update it each visual frame (``surfaces.update``). For
            ``mode="process"`` it must be built with ``shared=True``.
        slots: number of probe slots (1..``MAX_SLOTS``).
        mode: ``"thread"`` or ``"process"`` (see the module docstring; default ``DEFAULT_MODE``).
        rate_hz: loop rate.
        limits: the device's force, stiffness and damping limits (default: a Touch).
        feel: tissue -> ``anatomy.feel.TissueFeel`` (default ``anatomy.feel.TISSUE_FEEL``).
        spin_s: how long before each deadline the loop stops sleeping and spins.
        realtime: ask for real-time scheduling of the loop's thread (falls back to a lower nice value,
            then to normal scheduling, where not permitted; :attr:`scheduling` says which it got).

    Use as a context manager, or call :meth:`start` and :meth:`stop`.
    """

    def __init__(self, surfaces: SurfaceSet, *, slots: int = MAX_SLOTS, mode: str = DEFAULT_MODE,
                 rate_hz: float = 1000.0, limits: DeviceLimits | None = None, feel: Mapping | None = None,
                 spin_s: float = DEFAULT_SPIN_S, realtime: bool = True) -> None:
        if not isinstance(surfaces, SurfaceSet):
            raise TypeError(f"surfaces must be a SurfaceSet, got {type(surfaces).__name__}")
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} is not one of {MODES}")
        if mode == "process" and not surfaces.shared:
            raise ValueError("mode='process' needs surfaces in shared memory: build them with SurfaceSet(..., shared=True)")
        if isinstance(slots, bool) or not isinstance(slots, int) or not 1 <= slots <= MAX_SLOTS:
            raise ValueError(f"slots={slots!r} must be an integer in 1..{MAX_SLOTS}")
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and 50.0 <= rate_hz <= 10_000.0):
            raise ValueError(f"rate_hz={rate_hz!r} is out of range; allowed 50 <= rate_hz <= 10000")
        period = 1.0 / rate_hz
        if not (isinstance(spin_s, (int, float)) and 0.0 <= spin_s <= period):
            raise ValueError(f"spin_s={spin_s!r} must be in [0, {period:g}] seconds (one period)")
        self.surfaces = surfaces
        self.mode = mode
        self.slots = slots
        self.rate_hz = float(rate_hz)
        self.limits = limits or DeviceLimits()
        self.realtime = bool(realtime)
        layout = {
            "control": ((8,), np.int64),
            "params": ((4,), np.float64),
            "timing": ((4,), np.float64),
            "period_hist": ((PERIOD_BINS,), np.int64),
            "kernel_hist": ((KERNEL_BINS,), np.int64),
            "tissues": (tissue_table(feel).shape, np.float64),
            "limits": ((3,), np.float64),
            "samples": ((slots, RING_SAMPLES, SAMPLE_FIELDS), np.float64),
            "sample_count": ((slots,), np.int64),
            "slot_params": ((slots, _SLOT_PARAMS), np.float64),
            "state_f": ((slots, SF_SIZE), np.float64),
            "state_i": ((slots, SI_SIZE), np.int64),
            "out": ((slots, OUT_SIZE), np.float64),
            "out_seq": ((slots,), np.int64),
            "slot_ticks": ((slots, 2), np.int64),
            "touchable": ((len(surfaces.organ_ids),), np.int64),
        }
        self._block = ArrayBlock(layout, shared=(mode == "process"))
        a = self._block.arrays
        a["params"][PAR_PERIOD] = period
        a["params"][PAR_SPIN] = spin_s
        a["params"][PAR_RESYNC] = RESYNC_PERIODS
        a["tissues"][:] = tissue_table(feel)
        a["limits"][:] = self.limits.as_array()
        a["state_i"][:, SI_PRIMARY] = -1
        a["out"][:, OUT_ORGAN] = -1.0
        a["touchable"][:] = 1
        self._rings = [SampleRing(a["samples"][s], a["sample_count"][s:s + 1]) for s in range(slots)]
        self._devices: dict[int, HapticDevice] = {}
        self._feeders: dict[int, _ScriptFeeder] = {}
        self._lock = threading.Lock()
        self._host = None
        self._started = False
        self._final: tuple[LoopSnapshot, LoopSnapshot] | None = None
        self._start_snapshot: LoopSnapshot | None = None

    # --- lifecycle ---------------------------------------------------------------------------------

    def start(self, timeout_s: float = 180.0) -> HapticLoop:
        """Start the loop and wait until it ticks (the first run compiles the kernel: up to a minute)."""
        if self._started:
            raise RuntimeError("HapticLoop already started (a stopped loop cannot restart; make a new one)")
        self._started = True
        if self.mode == "thread":
            arguments = _kernel_arguments(self.surfaces.arrays, self._block.arrays)

            control = self._block.arrays["control"]
            realtime = self.realtime

            def host() -> None:
                control[CTRL_SCHEDULING] = _SCHEDULING.index(_prepare_loop_thread(realtime))
                run_loop(*arguments)

            self._host = threading.Thread(target=host, name="ribcage-haptics", daemon=True)
        else:
            context = multiprocessing.get_context("spawn")
            self._host = context.Process(target=_process_main, args=(self.surfaces.spec, self._block.spec, self.realtime, os.getpid()),
                                         name="ribcage-haptics", daemon=True)
        self._host.start()
        control = self._block.arrays["control"]
        deadline = time.monotonic() + timeout_s
        while not control[CTRL_RUNNING]:
            if not self._host.is_alive():
                self._cleanup()
                raise RuntimeError(f"the haptic loop ({self.mode}) ended before its first tick")
            if time.monotonic() > deadline:
                self.stop()
                raise TimeoutError(f"the haptic loop ({self.mode}) did not start within {timeout_s:g} s")
            time.sleep(0.005)
        self._start_snapshot = self.snapshot()
        return self

    @property
    def running(self) -> bool:
        return self._host is not None and self._host.is_alive() and self._final is None

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop, join its thread or process, and free its arrays (unlinking shared memory).
        Statistics stay readable; the surfaces are the caller's to close."""
        if self._final is not None:
            return
        for feeder in self._feeders.values():
            feeder.stop()
        self._feeders.clear()
        for slot in list(self._devices):
            self.detach(slot)
        a = self._block.arrays
        a["control"][CTRL_STOP] = 1
        host = self._host
        if host is not None:
            host.join(timeout=timeout_s)
            if isinstance(host, multiprocessing.process.BaseProcess) and host.is_alive():
                host.terminate()
                host.join(timeout=2.0)
            if host.is_alive():
                raise RuntimeError("the haptic loop thread did not stop")
        self._final_scheduling = self.scheduling
        self._final = (self._start_snapshot or self.snapshot(), self.snapshot())
        self._cleanup()

    def _cleanup(self) -> None:
        # A loop that died without clearing it must not keep surface updates waiting for it.
        self.surfaces.arrays["sync"][SYNC_ATTACHED] = 0
        if self._final is None:
            self._final_scheduling = self.scheduling
            self._final = (self.snapshot(), self.snapshot())
        self._block.close()

    @property
    def scheduling(self) -> str:
        """How the loop's thread is scheduled: "realtime", "nice" or "normal"."""
        if self._final is not None:
            return self._final_scheduling
        return _SCHEDULING[int(self._block.arrays["control"][CTRL_SCHEDULING])]

    @property
    def exitcode(self) -> int | None:
        """The child's exit code (process mode, after stop)."""
        return getattr(self._host, "exitcode", None)

    @property
    def shared_memory_name(self) -> str | None:
        """Name of the loop's shared-memory segment (process mode), for checking it was unlinked."""
        return self._block.name

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- slots -------------------------------------------------------------------------------------

    def _check_slot(self, slot: int) -> int:
        if isinstance(slot, bool) or not isinstance(slot, (int, np.integer)) or not 0 <= slot < self.slots:
            raise ValueError(f"slot={slot!r} must be an integer in 0..{self.slots - 1}")
        if self._final is not None:
            raise RuntimeError("the haptic loop has stopped")
        return int(slot)

    def enable(self, slot: int, *, input_delay_s: float = 0.0) -> None:
        """Render slot ``slot``, its tip taken ``input_delay_s`` behind its newest sample (see samples.py)."""
        slot = self._check_slot(slot)
        if not (math.isfinite(input_delay_s) and 0.0 <= input_delay_s <= 1.0):
            raise ValueError(f"input_delay_s={input_delay_s!r} must be in [0, 1] seconds")
        params = self._block.arrays["slot_params"][slot]
        params[SLOT_DELAY] = input_delay_s
        params[SLOT_ENABLED] = 1.0

    def disable(self, slot: int) -> None:
        """Stop rendering ``slot`` (its probe is released on the next tick)."""
        self._block.arrays["slot_params"][self._check_slot(slot)][SLOT_ENABLED] = 0.0

    def push(self, slot: int, position, t: float | None = None, *, engaged: bool = True) -> None:
        """Feed one timestamped tip sample (``time.monotonic()`` seconds, metres) into ``slot``."""
        slot = self._check_slot(slot)
        point = np.asarray(position, dtype=np.float64)
        if point.shape != (3,) or not np.isfinite(point).all():
            raise ValueError(f"position must be a finite (3,) point; got shape {point.shape}")
        self._rings[slot].push(time.monotonic() if t is None else float(t), point, engaged)

    def lift(self, slot: int, t: float | None = None) -> None:
        """Disengage ``slot``'s stylus at ``t`` (default now)."""
        slot = self._check_slot(slot)
        last = self._rings[slot].last_position()
        if last is not None:
            self._rings[slot].push(time.monotonic() if t is None else float(t), last, False)

    def attach(self, slot: int, device: HapticDevice) -> None:
        """Feed ``slot`` from ``device`` and enable it: a MouseStylus's targets (with its input delay),
        a ScriptedStylus's path (written ahead, delay 0; its clock must be ``time.monotonic``), or a real
        device's servo readings (delay 0: they arrive every millisecond), whose servo callback then
        renders the slot's force (``device.force_source``)."""
        slot = self._check_slot(slot)
        if not isinstance(device, HapticDevice):
            raise TypeError(f"device must be a HapticDevice, got {type(device).__name__}")
        self.detach(slot)
        with self._lock:
            self._devices[slot] = device
            if isinstance(device, ScriptedStylus):
                self._feeders[slot] = _ScriptFeeder(device, self._rings[slot])
            else:
                device.connect(self._rings[slot])
                device.force_source = lambda: self.force(slot)
        self.enable(slot, input_delay_s=device.input_delay_s if isinstance(device, MouseStylus) else 0.0)

    def detach(self, slot: int) -> None:
        """Stop feeding ``slot`` from its device, lift and disable it."""
        slot = self._check_slot(slot)
        with self._lock:
            device = self._devices.pop(slot, None)
            feeder = self._feeders.pop(slot, None)
        if feeder is not None:
            feeder.stop()
        if device is not None:
            device.force_source = None
            device.disconnect(self._rings[slot])
            self.lift(slot)
            self.disable(slot)

    def contact(self, slot: int) -> Contact:
        """The latest output of ``slot``: proxy, force, contact organ, face, barycentric weights, depth,
        normal, pseudo-haptic display position (a consistent row, never half-written)."""
        slot = self._check_slot(slot)
        a = self._block.arrays
        for _ in range(1000):
            before = int(a["out_seq"][slot])
            row = a["out"][slot].copy()
            if before % 2 == 0 and int(a["out_seq"][slot]) == before:
                return Contact.from_row(row, self.surfaces.organ_ids)
        raise RuntimeError(f"slot {slot}: could not read a consistent output row")

    def set_touchable(self, organ_ids) -> None:
        """Only these organs can be touched from the next tick, by every slot (hidden organs cannot: with
        the ribs hidden the stylus reaches the lung). A probe pressing an organ that goes is let go."""
        if self._final is not None:
            raise RuntimeError("the haptic loop has stopped")
        self._block.arrays["touchable"][:] = self.surfaces.organ_mask(organ_ids)

    def slot_ticks(self, slot: int) -> tuple[int, int]:
        """(ticks engaged, ticks in contact) of ``slot`` since the start."""
        ticks = self._block.arrays["slot_ticks"][self._check_slot(slot)]
        return int(ticks[0]), int(ticks[1])

    def force(self, slot: int) -> np.ndarray:
        """(3,) newtons on ``slot``'s tip (for a device's servo callback)."""
        return self.contact(slot).force

    # --- statistics --------------------------------------------------------------------------------

    def snapshot(self) -> LoopSnapshot:
        if self._final is not None:
            return self._final[1]
        a = self._block.arrays
        return LoopSnapshot(
            ticks=int(a["control"][CTRL_TICKS]),
            time=float(a["timing"][TIME_LAST]),
            resyncs=int(a["control"][CTRL_RESYNCS]),
            period_hist=a["period_hist"].copy(),
            kernel_hist=a["kernel_hist"].copy(),
            worst_period_s=float(a["timing"][TIME_WORST_PERIOD]),
            worst_kernel_s=float(a["timing"][TIME_WORST_KERNEL]),
        )

    def stats(self, since: LoopSnapshot | None = None) -> LoopStats:
        """Rate, period and kernel-time statistics from ``since`` (default: the start) to now (or to the
        stop). Call ``snapshot()`` and pass it later for a sliding window, as the GUI does."""
        start = since if since is not None else (self._final[0] if self._final else self._start_snapshot)
        end = self.snapshot()
        if start is None:
            start = end
        periods = end.period_hist - start.period_hist
        kernels = end.kernel_hist - start.kernel_hist
        ticks = end.ticks - start.ticks
        seconds = end.time - start.time
        return LoopStats(
            mode=self.mode,
            ticks=ticks,
            seconds=seconds,
            rate_hz=ticks / seconds if seconds > 0 else math.nan,
            period_median_ms=1e3 * _quantile(periods, 0.5, PERIOD_BIN_S),
            period_p99_ms=1e3 * _quantile(periods, 0.99, PERIOD_BIN_S),
            period_worst_ms=1e3 * _worst(periods, PERIOD_BIN_S, end.worst_period_s),
            kernel_median_us=1e6 * _quantile(kernels, 0.5, KERNEL_BIN_S),
            kernel_p99_us=1e6 * _quantile(kernels, 0.99, KERNEL_BIN_S),
            kernel_worst_us=1e6 * _worst(kernels, KERNEL_BIN_S, end.worst_kernel_s),
            resyncs=end.resyncs - start.resyncs,
            scheduling=self.scheduling,
        )
