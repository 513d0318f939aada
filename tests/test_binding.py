"""Surface bindings: the numba follow against its numpy twin, rigid motion carried exactly, bad input refused."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from anatomy.binding import CarrierSpace, SurfaceBinding


def _follow_twin(binding: SurfaceBinding, positions: np.ndarray) -> np.ndarray:
    tri = positions[binding.corners]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = normal / np.where(length > 0, length, 1.0)
    return np.einsum("pk,pkj->pj", binding.weights, tri) + binding.offset[:, None] * normal


@pytest.fixture
def bound():
    sphere = trimesh.creation.icosphere(2, radius=0.1)
    space = CarrierSpace.of(["ball"], {"ball": sphere.vertices}, {"ball": sphere.faces})
    rng = np.random.default_rng(3)
    directions = rng.normal(size=(200, 3))
    points = 0.097 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    return SurfaceBinding.bind(points, space, sphere.vertices, 0.01), sphere, points


def test_following_the_rest_carrier_gives_back_the_bound_points(bound):
    binding, sphere, points = bound
    np.testing.assert_allclose(binding.follow(sphere.vertices), points, atol=1e-4)
    np.testing.assert_allclose(binding.follow(sphere.vertices), _follow_twin(binding, sphere.vertices), atol=1e-15)


def test_a_rigid_motion_of_the_carrier_carries_the_points_rigidly(bound):
    binding, sphere, _ = bound
    angle = np.radians(25.0)
    rotation = np.array([[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]])
    moved = sphere.vertices @ rotation.T + [0.01, -0.02, 0.03]
    at_rest = binding.follow(sphere.vertices)
    np.testing.assert_allclose(binding.follow(moved), at_rest @ rotation.T + [0.01, -0.02, 0.03], atol=1e-14)
    # A stretched carrier: the kernel agrees with its numpy twin to rounding.
    stretched = sphere.vertices * [1.3, 0.9, 1.0]
    np.testing.assert_allclose(binding.follow(stretched), _follow_twin(binding, stretched), atol=1e-15)


def test_a_carrier_with_too_few_vertices_is_refused(bound):
    binding, sphere, _ = bound
    with pytest.raises(ValueError, match=r"carrier_positions: expected \(N, 3\)"):
        binding.follow(sphere.vertices[:10])
    with pytest.raises(ValueError, match=r"carrier_positions: expected \(N, 3\)"):
        binding.follow(sphere.vertices[:, :2])
