"""One thread for the native maths library (OpenBLAS) in the processes that run the viewer.

numpy's OpenBLAS starts a thread per core for any product above a small size, and its threads spin
for a while after each product instead of sleeping. The thorax's harmonic carriers are a few such
products every frame. With two cores shared by the simulation, the server and the 1 kHz force loop,
the spinning took the simulation 22 ms of CPU time for a 5 ms frame (measured, 60 Hz paced) and
starved everything else (a 10-minute soak held 36-49 Hz). With one thread the same frame costs
6.9 ms of CPU time. ``threadpoolctl`` sets this at run time, whatever imported numpy first.
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits

__all__ = ["use_one_blas_thread"]


def use_one_blas_thread() -> None:
    """Limit BLAS to one thread for the rest of this process."""
    threadpool_limits(limits=1, user_api="blas")
