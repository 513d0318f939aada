"""The viewer's processes run numpy's BLAS on one thread (server/native_threads.py says why)."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_info

from server.native_threads import use_one_blas_thread


def test_blas_runs_on_one_thread_after_the_limit():
    np.ones((2, 2)) @ np.ones((2, 2))  # numpy's BLAS is loaded (threadpoolctl lists loaded libraries)
    use_one_blas_thread()
    blas = [pool for pool in threadpool_info() if pool["user_api"] == "blas"]
    assert blas, "numpy's BLAS was not found by threadpoolctl"
    assert all(pool["num_threads"] == 1 for pool in blas), blas
