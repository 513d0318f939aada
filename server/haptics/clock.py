"""The force loop's clock, callable from nopython numba without the GIL.

``clock_gettime(CLOCK_MONOTONIC)`` and ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` are the libc
functions themselves, reached through ctypes. Kernels take them as *arguments*: numba then calls the
function pointer it was handed, so the compiled loop can be cached (a ctypes pointer read as a global is
baked into the machine code and numba refuses to cache it, because libc moves between processes).

``CLOCK_MONOTONIC`` is also what ``time.monotonic()`` reads on Linux, so timestamps written by Python
(input samples) and by the loop share one time base, across processes too.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

import numba as nb
import numpy as np

__all__ = ["CLOCK_MONOTONIC", "TIMER_ABSTIME", "clock_functions", "monotonic_now", "sleep_until"]

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1


def clock_functions():
    """(clock_gettime, clock_nanosleep) as ctypes functions, to pass into the loop kernel."""
    if not sys.platform.startswith("linux"):
        raise RuntimeError(
            f"the haptic force loop needs Linux's clock_nanosleep; this is {sys.platform!r}"
        )
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=False)
    gettime = libc.clock_gettime
    gettime.argtypes = [ctypes.c_int, ctypes.c_void_p]
    gettime.restype = ctypes.c_int
    nanosleep = libc.clock_nanosleep
    nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
    nanosleep.restype = ctypes.c_int
    return gettime, nanosleep


@nb.njit(nogil=True, cache=True)
def monotonic_now(gettime, timespec):
    """Seconds on CLOCK_MONOTONIC; ``timespec`` is a scratch int64 array of 2 (tv_sec, tv_nsec)."""
    gettime(CLOCK_MONOTONIC, timespec.ctypes)
    return timespec[0] + 1e-9 * timespec[1]


@nb.njit(nogil=True, cache=True)
def sleep_until(nanosleep, timespec, deadline_s):
    """Sleep until CLOCK_MONOTONIC reaches ``deadline_s`` (absolute, so no drift accumulates)."""
    seconds = np.floor(deadline_s)
    timespec[0] = np.int64(seconds)
    timespec[1] = np.int64((deadline_s - seconds) * 1e9)
    # A signal can end the sleep early; the caller's spin absorbs that.
    nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, timespec.ctypes, timespec.ctypes)
