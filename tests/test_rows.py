"""Row gathering and scattering for (N, 3) point arrays: against NumPy's own indexing (the twin), and bad
input refused before anything is written."""

from __future__ import annotations

import numpy as np
import pytest

from anatomy.rows import put_rows, take_rows


def test_put_rows_writes_what_numpy_assignment_writes_and_leaves_the_other_rows():
    rng = np.random.default_rng(3)
    out = rng.normal(size=(40, 3))
    twin = out.copy()
    indices = rng.permutation(40)[:17]
    values = rng.normal(size=(17, 3))
    twin[indices] = values
    assert put_rows(out, indices, values) is out
    assert np.array_equal(out, twin)


def test_a_repeated_index_takes_its_last_value_as_numpy_assignment_does():
    out = np.zeros((3, 3))
    twin = out.copy()
    indices = np.array([2, 0, 2])
    values = np.arange(9.0).reshape(3, 3)
    twin[indices] = values
    put_rows(out, indices, values)
    assert np.array_equal(out, twin)
    assert out[2].tolist() == [6.0, 7.0, 8.0]


def test_values_in_any_layout_and_int32_indices_are_taken():
    for values in (np.asfortranarray(np.arange(12.0).reshape(4, 3)), np.arange(24.0).reshape(4, 6)[:, ::2]):
        out = np.zeros((6, 3))
        put_rows(out, np.array([5, 1, 3, 0], dtype=np.int32), values)
        assert out[[5, 1, 3, 0]].tolist() == values.tolist()
        assert out[[2, 4]].tolist() == [[0.0] * 3] * 2


def test_no_indices_write_nothing():
    out = np.ones((2, 3))
    put_rows(out, np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    assert np.array_equal(out, np.ones((2, 3)))


def test_take_rows_gathers_what_fancy_indexing_gathers():
    rng = np.random.default_rng(4)
    array = rng.normal(size=(30, 3))
    indices = rng.integers(0, 30, size=50)
    taken = take_rows(array, indices)
    assert np.array_equal(taken, array[indices])
    taken[0] = 99.0
    assert not (array == 99.0).any()  # a copy, as fancy indexing gives


@pytest.mark.parametrize("bad", [-1, 4])
def test_an_index_outside_the_rows_is_refused_and_nothing_is_written(bad):
    out = np.zeros((4, 3))
    with pytest.raises(ValueError, match=rf"indices: expected rows in 0\.\.3, got {bad} at position 1"):
        put_rows(out, np.array([0, bad, 2]), np.ones((3, 3)))
    assert not out.any()


@pytest.mark.parametrize("out, message", [
    (np.zeros((4, 2)), r"out: expected a C-contiguous \(N, 3\) float64 array, got float64 \(4, 2\)"),
    (np.zeros((4, 3), dtype=np.float32), r"out: expected .* got float32 \(4, 3\)"),
    (np.zeros((3, 4)).T, r"out: expected .* got float64 \(4, 3\)"),
    ([[0.0, 0.0, 0.0]], r"out: expected .* got list \(1, 3\)"),
])
def test_an_out_that_cannot_be_written_in_place_is_refused(out, message):
    with pytest.raises(ValueError, match=message):
        put_rows(out, np.array([0]), np.ones((1, 3)))


def test_indices_and_values_of_the_wrong_shape_or_type_are_refused():
    out = np.zeros((4, 3))
    with pytest.raises(ValueError, match=r"indices: expected \(K,\) integers, got shape \(2,\) of float64"):
        put_rows(out, np.array([0.0, 1.0]), np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"indices: expected \(K,\) integers, got shape \(1, 2\)"):
        put_rows(out, np.array([[0, 1]]), np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"values: expected shape \(2, 3\), got \(3, 3\)"):
        put_rows(out, np.array([0, 1]), np.ones((3, 3)))
