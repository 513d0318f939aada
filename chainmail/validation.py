"""Argument checks at the API boundary: every error names the argument and what was expected.

Nothing reaches a kernel until it has passed through here, so kernels can stay free of checks.
"""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["as_points", "as_index_array", "as_index_pairs", "as_unique_indices"]


def _as_numeric_array(name: str, value) -> np.ndarray:
    try:
        array = np.asarray(value)
    except Exception as error:  # ragged nested lists and the like
        raise ValueError(f"{name} must be an array of numbers: {error}") from None
    if array.dtype == np.bool_ or not np.issubdtype(array.dtype, np.number):
        raise TypeError(f"{name} must hold real numbers, got dtype {array.dtype}")
    if np.issubdtype(array.dtype, np.complexfloating):
        raise TypeError(f"{name} must hold real numbers, got dtype {array.dtype}")
    return array


def as_points(name: str, value, count: int | None = None, copy: bool = True) -> np.ndarray:
    """A finite (count, 3) float64 C-contiguous copy of ``value`` (with ``copy=False``, ``value`` itself
    when it already is one: for a caller that copies it next anyway)."""
    array = _as_numeric_array(name, value)
    expected = "(N, 3)" if count is None else f"({count}, 3)"
    if array.ndim != 2 or array.shape[1] != 3 or (count is not None and array.shape[0] != count):
        raise ValueError(f"{name} must have shape {expected}, got {array.shape}")
    array = np.array(array, dtype=np.float64, order="C") if copy else np.asarray(array, np.float64, order="C")
    if not np.isfinite(array).all():
        bad = int(np.argwhere(~np.isfinite(array))[0, 0])
        raise ValueError(f"{name} must be finite; row {bad} is {array[bad].tolist()}")
    return array


def _as_integers(name: str, value) -> np.ndarray:
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        value = [value]
    array = np.asarray(value)
    if array.size == 0 and array.dtype == np.float64:
        array = array.astype(np.int64)  # an empty list carries no dtype of its own
    if array.dtype == np.bool_ or not np.issubdtype(array.dtype, np.integer):
        raise TypeError(f"{name} must hold integers, got dtype {array.dtype}")
    return array.astype(np.int64)


def as_index_array(name: str, value, count: int) -> np.ndarray:
    """A 1-D int64 array of indices into ``count`` elements (duplicates allowed)."""
    array = _as_integers(name, value)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    _check_range(name, array, count)
    return array


def as_unique_indices(name: str, value, count: int) -> np.ndarray:
    """Like :func:`as_index_array`, and every index may appear once."""
    array = as_index_array(name, value, count)
    # Strictly increasing indices (the usual sponsor list) cannot repeat: a linear check spares the sort.
    # Others are marked off once each (11 against the sort's 28 microseconds for the diaphragm's 960 sponsors
    # of 5,488); the sort only names a repeat.
    if array.size > 1 and not (array[1:] > array[:-1]).all() and _marks(array, count) != array.size:
        values, counts = np.unique(array, return_counts=True)
        if (counts > 1).any():
            raise ValueError(f"{name} must not repeat an index; {int(values[counts > 1][0])} appears "
                             f"{int(counts[counts > 1][0])} times")
    return array


def _marks(indices: np.ndarray, count: int) -> int:
    """How many distinct values ``indices`` (all in 0..count-1) holds."""
    seen = np.zeros(count, dtype=np.bool_)
    seen[indices] = True
    return int(np.count_nonzero(seen))


def as_index_pairs(name: str, value, count: int, width: int) -> np.ndarray:
    """An (M, width) int64 array of indices into ``count`` elements, e.g. faces or edges."""
    array = _as_integers(name, value)
    if array.ndim != 2 or array.shape[1] != width:
        raise ValueError(f"{name} must have shape (M, {width}), got {array.shape}")
    _check_range(name, array, count)
    return array


def _check_range(name: str, array: np.ndarray, count: int) -> None:
    if array.size and (array.min() < 0 or array.max() >= count):
        bad = array[(array < 0) | (array >= count)].flat[0]
        raise ValueError(f"{name} holds index {int(bad)}, outside 0..{count - 1}")
