"""Timestamped stylus samples in a small ring, and the interpolation the force loop renders from.

Input arrives far slower than the loop runs (a browser drag at about 20 Hz, a scripted path at a few
hundred), so the loop needs the tool tip *between* samples. Like haptic stacks that render a slow
tracker, Ribcage renders the input **delayed by one input period and linearly interpolated**: at time
t the tip is where the samples put it at t - delay, which always lies between two real samples. The
alternative, extrapolating from the last two samples, is a period more current but overshoots at every
change of direction, and an overshoot that dips into an organ is felt as a spurious kick; the delay
costs 50 ms of latency on a 20 Hz mouse and is invisible on a scripted path whose samples are written
ahead of time (delay 0).

Layout (plain arrays, shared with the loop kernel): ``ring`` float64 (K, 5) rows of (t, x, y, z,
engaged), and a count of samples ever written; sample n lives in row n % K. The writer fills a row
and then increments the count, so a reader that uses only the newest K - 1 rows never reads the row
being written.
"""

from __future__ import annotations

import math
import threading

import numba as nb
import numpy as np

__all__ = ["RING_SAMPLES", "SAMPLE_FIELDS", "SampleRing", "interpolate"]

SAMPLE_FIELDS = 5
RING_SAMPLES = 64
_T, _X, _ENGAGED = 0, 1, 4


@nb.njit(nogil=True, cache=True)
def interpolate(ring, count, t):
    """Tip at time ``t`` from the newest ``count`` samples: (position, velocity, engaged, valid).

    Between two engaged samples: linear interpolation, velocity the segment's slope. After the newest
    sample: hold it, velocity zero. Next to a lift (engaged 0) the tip holds the engaged sample, never
    sliding toward where the stylus was lifted. Before every sample: not engaged (nothing has happened
    yet). ``valid`` is False when the ring is empty.
    """
    size = ring.shape[0]
    usable = min(count, size - 1)
    zero = (0.0, 0.0, 0.0)
    if usable <= 0:
        return zero, zero, False, False
    newest = count - 1
    for back in range(usable):
        i = (newest - back) % size
        if ring[i, _T] <= t:
            here = (ring[i, _X], ring[i, _X + 1], ring[i, _X + 2])
            engaged = ring[i, _ENGAGED] != 0.0
            if back == 0:
                return here, zero, engaged, True
            j = (newest - back + 1) % size
            span = ring[j, _T] - ring[i, _T]
            if not engaged or ring[j, _ENGAGED] == 0.0 or not span > 0.0:
                return here, zero, engaged, True
            alpha = (t - ring[i, _T]) / span
            there = (ring[j, _X], ring[j, _X + 1], ring[j, _X + 2])
            position = (here[0] + alpha * (there[0] - here[0]), here[1] + alpha * (there[1] - here[1]),
                        here[2] + alpha * (there[2] - here[2]))
            velocity = ((there[0] - here[0]) / span, (there[1] - here[1]) / span, (there[2] - here[2]) / span)
            return position, velocity, True, True
    oldest = (newest - usable + 1) % size
    return (ring[oldest, _X], ring[oldest, _X + 1], ring[oldest, _X + 2]), zero, False, True


class SampleRing:
    """Writer side of one ring (thread-safe); ``ring`` and ``count`` may be views into shared memory.

    Args:
        ring: float64 (K, 5) array to write into, or None for a private one.
        count: int64 (1,) array holding the number of samples written, or None for a private one.
    """

    def __init__(self, ring: np.ndarray | None = None, count: np.ndarray | None = None) -> None:
        self.ring = np.zeros((RING_SAMPLES, SAMPLE_FIELDS)) if ring is None else ring
        self.count = np.zeros(1, dtype=np.int64) if count is None else count
        if self.ring.ndim != 2 or self.ring.shape[1] != SAMPLE_FIELDS or self.ring.shape[0] < 2:
            raise ValueError(f"ring must have shape (K >= 2, {SAMPLE_FIELDS}); shape is {self.ring.shape}")
        if self.count.shape != (1,):
            raise ValueError(f"count must have shape (1,); shape is {self.count.shape}")
        self._lock = threading.Lock()

    @property
    def last_time(self) -> float:
        n = int(self.count[0])
        return float(self.ring[(n - 1) % self.ring.shape[0], _T]) if n else -math.inf

    def push(self, t: float, position, engaged: bool) -> float:
        """Append a sample; a time not after the newest is moved just after it (returned)."""
        x, y, z = (float(v) for v in position)
        with self._lock:
            n = int(self.count[0])
            last = self.last_time
            t = float(t)
            if not t > last:
                t = last + 1e-6
            self.ring[n % self.ring.shape[0]] = (t, x, y, z, 1.0 if engaged else 0.0)
            self.count[0] = n + 1
            return t

    def last_position(self) -> np.ndarray | None:
        n = int(self.count[0])
        if not n:
            return None
        return self.ring[(n - 1) % self.ring.shape[0], _X:_X + 3].copy()

    def sample_at(self, t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """(position, velocity, engaged) at time ``t``, exactly as the force loop interpolates it."""
        with self._lock:
            position, velocity, engaged, valid = interpolate(self.ring, int(self.count[0]), float(t))
        return np.array(position), np.array(velocity), bool(engaged and valid)
