"""The heart carried by the diaphragm beneath it: shares, the kernel against its numpy twin, the promise
that a rising diaphragm neither enters the heart nor turns a column of it over, and bad input refused."""

from __future__ import annotations

import numpy as np
import pytest

from anatomy.heart_motion import HEIGHT_EXPONENT, HeartCarrier


def _plate(z: float = 0.0, n: int = 6, half: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """A square grid at height ``z``, its triangles wound to face up."""
    xs = np.linspace(-half, half, n)
    vertices = np.array([(x, y, z) for y in xs for x in xs])
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i, (j + 1) * n + i + 1
            faces += [(a, b, d), (a, d, c)]
    return vertices, np.array(faces)


def _column(x: float = 0.03, y: float = -0.05, top: float = 0.1, k: int = 11) -> np.ndarray:
    return np.array([(x, y, z) for z in np.linspace(0.0, top, k)])


def test_the_share_is_whole_on_the_diaphragm_and_none_at_the_top():
    plate, faces = _plate()
    heart = _column(top=0.1)
    carrier = HeartCarrier.build(heart, plate, faces)
    expected = 1.0 - (heart[:, 2] / 0.1) ** HEIGHT_EXPONENT
    np.testing.assert_allclose(carrier.share, expected, rtol=0, atol=1e-12)
    assert carrier.share[0] == 1.0 and carrier.share[-1] == 0.0
    np.testing.assert_allclose(carrier.weights.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_a_moved_plate_carries_each_point_by_its_share():
    plate, faces = _plate()
    heart = _column()
    carrier = HeartCarrier.build(heart, plate, faces)
    shift = np.array([0.004, -0.002, 0.03])
    moved = carrier.pose(plate, plate + shift)
    np.testing.assert_allclose(moved, heart + carrier.share[:, None] * shift, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(carrier.pose(plate, plate.copy()), heart)


def test_the_kernel_matches_its_numpy_twin_under_an_uneven_motion():
    rng = np.random.default_rng(3)
    plate, faces = _plate(n=9)
    heart = rng.uniform([-0.15, -0.15, 0.0], [0.15, 0.15, 0.12], size=(200, 3))
    carrier = HeartCarrier.build(heart, plate, faces)
    moved = plate + rng.normal(scale=0.01, size=plate.shape)
    below = np.einsum("nk,nkd->nd", carrier.weights, moved[carrier.corners] - plate[carrier.corners])
    twin = heart + carrier.share[:, None] * below
    np.testing.assert_allclose(carrier.pose(plate, moved), twin, rtol=0, atol=1e-15)
    # Each point's plan position is where its weights put it on its triangle.
    plan = np.einsum("nk,nkd->nd", carrier.weights, plate[carrier.corners])[:, :2]
    np.testing.assert_allclose(plan, heart[:, :2], rtol=0, atol=1e-12)


def test_a_rising_diaphragm_never_enters_the_heart_nor_turns_a_column_over():
    plate, faces = _plate()
    heart = _column(top=0.1, k=41)
    carrier = HeartCarrier.build(heart, plate, faces)
    height = heart[:, 2]
    # Up to the rise at which p d = H, the largest for which the promise holds.
    for rise in np.linspace(0.0, 0.1 / HEIGHT_EXPONENT, 9):
        now = carrier.pose(plate, plate + [0.0, 0.0, rise])[:, 2] - rise
        assert (now >= height * (1.0 - rise / 0.1) - 1e-15).all(), rise
        assert (np.diff(now) >= -1e-15).all(), rise


def test_the_highest_surface_below_is_the_one_that_carries():
    upper, faces = _plate(z=0.0)
    lower, _ = _plate(z=-0.05)
    carrier = HeartCarrier.build(np.array([[0.0, 0.01, 0.02], [0.0, 0.01, 0.08]]), np.vstack([lower, upper]),
                                 np.vstack([faces, faces + len(lower)]))
    assert (carrier.corners >= len(lower)).all()
    np.testing.assert_allclose(carrier.share, [1.0 - 0.25 ** HEIGHT_EXPONENT, 0.0], rtol=0, atol=1e-12)


def test_a_point_sunk_into_the_surface_rides_it_fully():
    plate, faces = _plate()
    carrier = HeartCarrier.build(np.array([[0.01, 0.0, -0.002], [0.0, 0.0, 0.05]]), plate, faces)
    np.testing.assert_array_equal(carrier.share, [1.0, 0.0])


def test_bad_input_is_refused_by_name():
    plate, faces = _plate()
    heart = _column()
    outside = np.vstack([heart, [[0.5, 0.0, 0.05]]])
    with pytest.raises(ValueError, match=r"heart_rest: 1 vertices have no diaphragm below them \(first: vertex 11"):
        HeartCarrier.build(outside, plate, faces)
    with pytest.raises(ValueError, match=r"heart_rest: expected finite points of shape \(N, 3\), got shape \(11, 2\)"):
        HeartCarrier.build(heart[:, :2], plate, faces)
    with pytest.raises(ValueError, match=r"upper_faces: vertex indices must lie in \[0, 36\)"):
        HeartCarrier.build(heart, plate, faces + 1)
    with pytest.raises(ValueError, match="no vertex lies above the diaphragm's upper surface"):
        HeartCarrier.build(heart[:1], plate, faces)
    carrier = HeartCarrier.build(heart, plate, faces)
    with pytest.raises(ValueError, match=r"diaphragm_positions: expected a float64 array of shape \(V, 3\)"):
        carrier.pose(plate, plate.astype(np.float32))
    with pytest.raises(ValueError, match=r"diaphragm_positions: shape \(37, 3\) differs from diaphragm_rest's"):
        carrier.pose(plate, np.vstack([plate, plate[:1]]))
