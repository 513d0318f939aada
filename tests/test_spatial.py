"""``TriangleIndex``'s nearest-triangle queries against a slow numpy twin that tests every triangle."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from anatomy.geometry.spatial import TriangleIndex


def nearest_numpy(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(P, T) distance from every point to every triangle: to the plane where the foot falls inside the
    triangle, else to the nearest of its three edges."""
    p = points[:, None, :]
    a, b, c = (triangles[None, :, k, :] for k in range(3))
    normal = np.cross(b - a, c - a)
    unit = normal / np.linalg.norm(normal, axis=2, keepdims=True)
    height = np.einsum("ptk,ptk->pt", p - a, unit)
    foot = p - height[..., None] * unit
    inside = np.ones(height.shape, dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ptk,ptk->pt", np.cross(v - u, foot - u), unit) >= 0.0
    best = np.where(inside, np.abs(height), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        edge = v - u
        t = np.clip(np.einsum("ptk,ptk->pt", p - u, edge) / np.einsum("ptk,ptk->pt", edge, edge), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (u + t[..., None] * edge), axis=2))
    return best


@pytest.fixture(scope="module")
def lumpy_sphere():
    """A closed surface with uneven triangles, and points inside, on, near and far from it."""
    rng = np.random.default_rng(7)
    mesh = trimesh.creation.icosphere(subdivisions=3)
    vertices = np.asarray(mesh.vertices) * (1.0 + 0.2 * rng.random((len(mesh.vertices), 1))) * [0.05, 0.04, 0.06]
    points = np.vstack([
        rng.normal(scale=0.05, size=(300, 3)),
        vertices[:40],
        rng.uniform(-0.2, 0.2, size=(200, 3)),
    ])
    return vertices, np.asarray(mesh.faces), points


@pytest.mark.parametrize("cell, reach", [(0.005, 0.04), (0.003, 0.1), (0.05, 0.02), (0.001, 0.004)])
def test_both_queries_find_the_nearest_triangle_within_reach(lumpy_sphere, cell, reach):
    vertices, faces, points = lumpy_sphere
    triangles = vertices[faces]
    expected = nearest_numpy(points, triangles)
    nearest = expected.min(axis=1)
    within = nearest <= reach
    index = TriangleIndex(vertices, faces, cell=cell)
    for query in (index.closest, index.closest_far):
        distance, point, face = query(points, reach)
        assert (face >= 0).tolist() == within.tolist(), query.__name__
        np.testing.assert_allclose(distance[within], nearest[within], rtol=0, atol=1e-12)
        # The face named is a nearest one, and the point lies on it.
        np.testing.assert_allclose(expected[within, face[within]], nearest[within], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(point[within] - points[within], axis=1), nearest[within],
                                   rtol=0, atol=1e-12)
        assert np.isinf(distance[~within]).all() and np.isnan(point[~within]).all()
    assert within.any() and not within.all()


def test_the_far_query_answers_points_outside_the_grid_and_an_empty_set():
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    index = TriangleIndex(vertices, np.array([[0, 1, 2]]), cell=0.1)
    distance, point, face = index.closest_far(np.array([[0.2, 0.2, -3.0], [-2.0, -2.0, 0.0], [5.0, 5.0, 5.0]]), 3.0)
    np.testing.assert_allclose(distance[:2], [3.0, np.sqrt(8.0)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(point[:2], [[0.2, 0.2, 0.0], [0.0, 0.0, 0.0]], rtol=0, atol=1e-12)
    assert face.tolist() == [0, 0, -1] and np.isinf(distance[2])
    assert [len(a) for a in index.closest_far(np.zeros((0, 3)), 1.0)] == [0, 0, 0]
