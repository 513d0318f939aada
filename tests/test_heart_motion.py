"""The heart carried by the diaphragm beneath it: shares (and their smoothing, against a numpy twin), the
kernel against its numpy twin, a rising diaphragm neither entering nor folding the heart, and bad input
refused."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from anatomy.geometry.meshing import signed_volume
from anatomy.heart_motion import HEIGHT_EXPONENT, ON_DIAPHRAGM_M, SHARE_SMOOTHING_PASSES, HeartCarrier
from tests.test_thorax import inverted_faces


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


def _ball(radius: float = 0.05, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A closed sphere resting on z = 0 (its lowest vertex on it)."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    vertices = np.asarray(sphere.vertices) + [0.01, -0.02, 0.0]
    vertices[:, 2] -= vertices[:, 2].min()
    return vertices, np.asarray(sphere.faces)


def _smoothed_twin(raw: np.ndarray, faces: np.ndarray, held: np.ndarray) -> np.ndarray:
    neighbours = [set() for _ in raw]
    for a, b, c in faces:
        for i, j in ((a, b), (b, c), (c, a)):
            neighbours[i].add(j)
            neighbours[j].add(i)
    share = raw.copy()
    for _ in range(SHARE_SMOOTHING_PASSES):
        share = np.array([share[i] if held[i] else np.mean([share[j] for j in sorted(neighbours[i])])
                          for i in range(len(share))])
    return share


def test_the_share_falls_with_height_smoothed_with_the_underside_held_at_one():
    plate, faces = _plate()
    heart, heart_faces = _ball()
    carrier = HeartCarrier.build(heart, heart_faces, plate, faces)
    height = heart[:, 2]
    held = height < ON_DIAPHRAGM_M
    assert held.sum() == 15 and (carrier.share[held] == 1.0).all()
    raw = np.where(held, 1.0, 1.0 - (height / height.max()) ** HEIGHT_EXPONENT)
    np.testing.assert_allclose(carrier.share, _smoothed_twin(raw, heart_faces, held), rtol=0, atol=1e-12)
    assert 0.0 <= carrier.share.min() and carrier.share.max() <= 1.0
    # The sphere has no jumps to smooth: only the cusp at its top moves (the top vertex, 0 raw, takes 0.09).
    assert np.abs(carrier.share - raw).max() < 0.1
    np.testing.assert_allclose(carrier.weights.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_a_moved_plate_carries_each_point_by_its_share():
    plate, faces = _plate()
    heart, heart_faces = _ball()
    carrier = HeartCarrier.build(heart, heart_faces, plate, faces)
    shift = np.array([0.004, -0.002, 0.03])
    moved = carrier.pose(plate, plate + shift)
    np.testing.assert_allclose(moved, heart + carrier.share[:, None] * shift, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(carrier.pose(plate, plate.copy()), heart)


def test_the_kernel_matches_its_numpy_twin_under_an_uneven_motion():
    rng = np.random.default_rng(3)
    plate, faces = _plate(n=9)
    heart, heart_faces = _ball(subdivisions=2)
    carrier = HeartCarrier.build(heart, heart_faces, plate, faces)
    moved = plate + rng.normal(scale=0.01, size=plate.shape)
    below = np.einsum("nk,nkd->nd", carrier.weights, moved[carrier.corners] - plate[carrier.corners])
    twin = heart + carrier.share[:, None] * below
    np.testing.assert_allclose(carrier.pose(plate, moved), twin, rtol=0, atol=1e-15)
    # Each point's plan position is where its weights put it on its triangle.
    plan = np.einsum("nk,nkd->nd", carrier.weights, plate[carrier.corners])[:, :2]
    np.testing.assert_allclose(plan, heart[:, :2], rtol=0, atol=1e-12)


def test_a_rising_diaphragm_neither_enters_the_heart_nor_folds_it():
    plate, faces = _plate()
    heart, heart_faces = _ball()
    carrier = HeartCarrier.build(heart, heart_faces, plate, faces)
    top = heart[:, 2].max()
    for rise in np.linspace(0.0, top / HEIGHT_EXPONENT, 9):
        now = carrier.pose(plate, plate + [0.0, 0.0, rise])
        assert (now[:, 2] >= rise - 1e-12).all(), rise
        assert not len(inverted_faces(heart, now, heart_faces)), rise
        assert signed_volume(now, heart_faces) > 0


def test_the_highest_surface_below_is_the_one_that_carries():
    upper, faces = _plate(z=0.0)
    lower, _ = _plate(z=-0.05)
    heart, heart_faces = _ball()
    both = np.vstack([faces, faces + len(lower)])
    carrier = HeartCarrier.build(heart, heart_faces, np.vstack([lower, upper]), both)
    assert (carrier.corners >= len(lower)).all()
    alone = HeartCarrier.build(heart, heart_faces, upper, faces)
    np.testing.assert_array_equal(carrier.share, alone.share)


def test_a_point_sunk_into_the_surface_rides_it_fully():
    plate, faces = _plate()
    heart, heart_faces = _ball()
    sunk = heart.copy()
    sunk[:, 2] -= 0.001
    carrier = HeartCarrier.build(sunk, heart_faces, plate, faces)
    assert carrier.share[np.argmin(sunk[:, 2])] == 1.0


def test_bad_input_is_refused_by_name():
    plate, faces = _plate()
    heart, heart_faces = _ball()
    outside = heart + [0.3, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"heart_rest: \d+ vertices have no diaphragm below them \(first: vertex"):
        HeartCarrier.build(outside, heart_faces, plate, faces)
    with pytest.raises(ValueError, match=r"heart_rest: expected finite points of shape \(N, 3\), got shape \(642,"):
        HeartCarrier.build(heart[:, :2], heart_faces, plate, faces)
    with pytest.raises(ValueError, match=r"heart_faces: expected shape \(F, 3\) with F > 0 and vertex indices in "
                                         r"\[0, 642\)"):
        HeartCarrier.build(heart, heart_faces + 1, plate, faces)
    with pytest.raises(ValueError, match=r"upper_faces: vertex indices must lie in \[0, 36\)"):
        HeartCarrier.build(heart, heart_faces, plate, faces + 1)
    flat = heart.copy()
    flat[:, 2] = 0.0
    with pytest.raises(ValueError, match="no vertex lies above the diaphragm's upper surface"):
        HeartCarrier.build(flat, heart_faces, plate, faces)
    carrier = HeartCarrier.build(heart, heart_faces, plate, faces)
    with pytest.raises(ValueError, match=r"diaphragm_positions: expected a float64 array of shape \(V, 3\)"):
        carrier.pose(plate, plate.astype(np.float32))
    with pytest.raises(ValueError, match=r"diaphragm_positions: shape \(37, 3\) differs from diaphragm_rest"):
        carrier.pose(plate, np.vstack([plate, plate[:1]]))
