"""Gathering and scattering rows of (N, 3) point arrays, the frame's commonest array operations.

NumPy's fancy indexing moves rows of an (N, 3) float64 array slowly (numpy 2.4, this machine): for
8,400 rows ``a[idx]`` takes 105 microseconds and ``a[idx] = v`` 115, where ``np.take`` gathers them
in 30 and a compiled loop scatters them in 6. A breathing frame moved some twenty blocks of thousands
of rows (the soft bodies' carrier poses, renumbered in and out of ChainMail's order) by fancy indexing,
about a millisecond of its 5 ms budget; those go through here. A few rows cost the same either way.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["put_rows", "take_rows"]


def take_rows(array: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """``array[indices]`` (a new array), gathered along the first axis."""
    return np.take(array, indices, axis=0)


def put_rows(out: np.ndarray, indices: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``out[indices] = values`` for an (N, 3) float64 ``out``, in place; returns ``out``.

    ``indices`` (K,) integers in 0..N-1 (a repeated one takes its last value, as NumPy's assignment
    does); ``values`` (K, 3). Out-of-range indices raise before anything is written."""
    if not isinstance(out, np.ndarray) or out.dtype != np.float64 or out.ndim != 2 or out.shape[1] != 3 \
            or not out.flags.c_contiguous:
        raise ValueError(f"out: expected a C-contiguous (N, 3) float64 array, got "
                         f"{getattr(out, 'dtype', type(out).__name__)} {np.shape(out)}")
    indices = np.asarray(indices)
    # dtype.kind, not np.issubdtype: this runs some 25 times a frame, and issubdtype costs a microsecond.
    if indices.ndim != 1 or (indices.size and indices.dtype.kind not in "iu"):
        raise ValueError(f"indices: expected (K,) integers, got shape {indices.shape} of {indices.dtype}")
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (len(indices), 3):
        raise ValueError(f"values: expected shape ({len(indices)}, 3), got {values.shape}")
    bad = _put_rows(out, indices.astype(np.int64, copy=False), values)
    if bad >= 0:
        raise ValueError(f"indices: expected rows in 0..{len(out) - 1}, got {int(indices[bad])} at position "
                         f"{bad}")
    return out


@numba.njit(cache=True, nogil=True)
def _put_rows(out, indices, values):
    """Writes the rows and returns -1, or returns the position of the first index outside ``out`` and
    writes nothing."""
    for row in range(indices.shape[0]):
        if indices[row] < 0 or indices[row] >= out.shape[0]:
            return row
    for row in range(indices.shape[0]):
        target = indices[row]
        out[target, 0] = values[row, 0]
        out[target, 1] = values[row, 1]
        out[target, 2] = values[row, 2]
    return -1
