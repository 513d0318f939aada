"""The harmonic carriers for free vertices: weights, the maximum principle, exact translations, the
rigid-group form against dense weights, and the solve's refusals."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.sparse import csr_matrix

from anatomy.cage import RigidPose
from anatomy.harmonic import HarmonicBlend, LinearMap, RigidGroupBlend, harmonic_solve
from anatomy.organ import Organ
from anatomy.soft import Combined


def _two_spheres():
    organs = {}
    for k, organ_id in enumerate(("a", "b")):
        sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
        organs[organ_id] = Organ(id=organ_id, name=organ_id, group="lungs", vertices=sphere.vertices + (0.2 * k, 0, 0),
                                 faces=sphere.faces.astype(np.int32), ta98="", fma="", color=(200, 150, 150),
                                 tissue="lung", closed=True)
    return Combined.of(organs, ("a", "b"))


def _blend(mesh):
    rest = mesh.vertices
    # Sponsors: each sphere's upper cap and lower cap; the free band around its equator.
    height = rest[:, 2]
    sponsors = np.flatnonzero(np.abs(height) > 0.02)
    free = np.setdiff1d(np.arange(len(rest)), sponsors)
    return HarmonicBlend.solve(rest, mesh.faces, free, sponsors, [mesh.slice(i) for i in mesh.ids]), free, sponsors


def test_weights_are_a_partition_of_unity_within_each_organ():
    mesh = _two_spheres()
    blend, free, sponsors = _blend(mesh)
    assert len(blend.weights) == 2
    for rows, bordering, weights in zip(blend.free_rows, blend.sponsor_rows, blend.weights):
        weights = weights.toarray()
        np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-12)
        assert (weights >= -1e-12).all()  # the discrete maximum principle: no overshoot
        organ_of_free = free[rows] >= len(mesh.vertices) // 2
        organ_of_sponsor = sponsors[bordering] >= len(mesh.vertices) // 2
        assert (organ_of_free == organ_of_free[0]).all() and (organ_of_sponsor == organ_of_free[0]).all()


def test_a_translation_of_the_sponsors_carries_the_free_vertices_exactly():
    mesh = _two_spheres()
    blend, free, sponsors = _blend(mesh)
    motion = np.tile([0.003, -0.001, 0.002], (len(sponsors), 1))
    np.testing.assert_allclose(blend.motion(motion, len(free)), motion[: len(free)], atol=1e-15)


def test_free_motion_stays_between_the_sponsors_motions():
    mesh = _two_spheres()
    blend, free, sponsors = _blend(mesh)
    rng = np.random.default_rng(3)
    motion = rng.normal(size=(len(sponsors), 3))
    moved = blend.motion(motion, len(free))
    assert (moved.min(axis=0) >= motion.min(axis=0) - 1e-12).all()
    assert (moved.max(axis=0) <= motion.max(axis=0) + 1e-12).all()


# --- the sparse solve and the rigid-group form --------------------------------------------------


def _sheet(n: int = 12):
    """A flat square grid, free inside, with its border split into a left and a right rigid group."""
    xs = np.linspace(0.0, 0.1, n)
    rest = np.array([(x, y, 0.0) for y in xs for x in xs])
    faces = np.array([f for j in range(n - 1) for i in range(n - 1)
                      for f in ((j * n + i, j * n + i + 1, (j + 1) * n + i),
                                (j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i))])
    col, row = np.arange(len(rest)) % n, np.arange(len(rest)) // n
    border = (col == 0) | (col == n - 1) | (row == 0) | (row == n - 1)
    left = np.flatnonzero(border & (col < n // 2))
    right = np.flatnonzero(border & (col >= n // 2))
    free = np.flatnonzero(~border)
    return rest, faces, free, left, right


def _turn(angle: float, shift) -> RigidPose:
    c, s = np.cos(angle), np.sin(angle)
    return RigidPose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.asarray(shift, dtype=float))


def test_the_rigid_group_form_equals_dense_weights_on_the_sponsors_motion():
    rest, faces, free, left, right = _sheet()
    loose = right[:5]
    right = right[5:]
    blend = RigidGroupBlend.solve(rest, faces, free, [left, right], loose)
    poses = [_turn(0.2, [0.01, 0.0, 0.003]), _turn(-0.1, [0.0, -0.02, 0.0])]
    loose_motion = np.random.default_rng(5).normal(scale=0.004, size=(len(loose), 3))
    sponsors = np.concatenate([left, right, loose])
    motion = np.vstack([poses[0].apply(rest[left]) - rest[left], poses[1].apply(rest[right]) - rest[right],
                        loose_motion])
    dense = harmonic_solve(rest, faces, free, sponsors, np.eye(len(sponsors))) @ motion
    np.testing.assert_allclose(blend.motion(poses, loose_motion), dense, atol=1e-12)


def test_a_groups_weight_is_the_harmonic_field_of_its_sponsors_alone():
    rest, faces, free, left, right = _sheet()
    loose = right[:5]
    right = right[5:]
    blend = RigidGroupBlend.solve(rest, faces, free, [left, right], loose)
    sponsors = np.concatenate([left, right, loose])
    for group, members in enumerate((left, right)):
        alone = harmonic_solve(rest, faces, free, sponsors, np.isin(sponsors, members).astype(float)[:, None])
        np.testing.assert_allclose(blend.group_weight(group), alone[:, 0], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"group: expected 0\.\.1, got 2"):
        blend.group_weight(2)


def _assert_neighbour_mean(rest, faces, field, free, vertical_gain: float = 0.0) -> None:
    """Each free value of ``field`` (N, k) is the mean of its neighbours' weighted by the edges'
    conductances, (1 + vertical_gain cos²) / length, written out here independently of the solver."""
    from anatomy.geometry.meshing import edges_of

    edges = edges_of(faces)
    span = rest[edges[:, 1]] - rest[edges[:, 0]]
    length = np.linalg.norm(span, axis=1)
    g = (1.0 + vertical_gain * (span[:, 2] / length) ** 2) / length
    total, weight = np.zeros_like(field), np.zeros(len(rest))
    for a, b in ((0, 1), (1, 0)):
        np.add.at(total, edges[:, a], g[:, None] * field[edges[:, b]])
        np.add.at(weight, edges[:, a], g)
    np.testing.assert_allclose(field[free], total[free] / weight[free, None], atol=1e-12)


def test_the_solve_meets_its_boundary_values_and_the_discrete_laplace_equation():
    rest, faces, free, left, right = _sheet()
    fixed = np.concatenate([left, right])
    values = np.column_stack([np.sin(40.0 * rest[fixed, 0]), rest[fixed, 1]])
    solved = harmonic_solve(rest, faces, free, fixed, values)
    field = np.zeros((len(rest), 2))
    field[fixed], field[free] = values, solved
    _assert_neighbour_mean(rest, faces, field, free)


def test_a_vertical_gain_carries_a_pushing_floor_further_up_and_still_solves_its_laplace_equation():
    # The sheet stood upright (x, z): its bottom edge pushes (1), its sides and top hold (0).
    rest, faces, free, _, _ = _sheet()
    upright = rest[:, [0, 2, 1]]
    n = 12
    row = np.arange(len(rest)) // n
    fixed = np.setdiff1d(np.arange(len(rest)), free)
    values = (row[fixed] == 0).astype(float)[:, None]
    even = harmonic_solve(upright, faces, free, fixed, values)
    np.testing.assert_array_equal(harmonic_solve(upright, faces, free, fixed, values, vertical_gain=0.0), even)
    tall = harmonic_solve(upright, faces, free, fixed, values, vertical_gain=30.0)
    # Every free value rises (more of the push reaches it), and the field still keeps between its bounds.
    assert (tall[:, 0] > even[:, 0]).all() and tall.max() < 1.0 and tall.min() > 0.0
    centre = np.flatnonzero(free == 5 * n + 5)[0]
    assert tall[centre, 0] > 1.5 * even[centre, 0]  # 0.49 of the push against 0.30
    # The weighted-mean property holds with the vertical conductances.
    field = np.zeros((len(rest), 1))
    field[fixed], field[free] = values, tall
    _assert_neighbour_mean(upright, faces, field, free, vertical_gain=30.0)
    with pytest.raises(ValueError, match=r"vertical_gain: expected a finite number >= 0, got -1.0"):
        harmonic_solve(upright, faces, free, fixed, values, vertical_gain=-1.0)


def test_bad_harmonic_systems_are_refused_with_the_reason():
    rest, faces, free, left, right = _sheet()
    fixed = np.concatenate([left, right])
    with pytest.raises(ValueError, match=r"values: expected shape \(44, k\)"):
        harmonic_solve(rest, faces, free, fixed, np.zeros(len(fixed)))
    with pytest.raises(ValueError, match="overlap"):
        harmonic_solve(rest, faces, np.append(free, fixed[0]), fixed, np.zeros((len(fixed), 1)))
    middle_of_right_edge = 6 * 12 + 11
    with pytest.raises(ValueError, match=f"vertex {middle_of_right_edge} borders the free region but is neither"):
        harmonic_solve(rest, faces, free, fixed[fixed != middle_of_right_edge], np.zeros((len(fixed) - 1, 1)))
    with pytest.raises(ValueError, match="a sponsor is in two groups"):
        RigidGroupBlend.solve(rest, faces, free, [left, left[:2]], np.zeros(0, dtype=np.int64))
    with pytest.raises(ValueError, match="poses: expected 2, got 1"):
        RigidGroupBlend.solve(rest, faces, free, [left, right], np.zeros(0, dtype=np.int64)).motion(
            [_turn(0.0, [0, 0, 0])], np.zeros((0, 3)))


def test_a_free_island_is_an_error_not_a_silent_zero():
    rest, faces, free, left, right = _sheet()
    # A second copy of the sheet, all free: nothing drives it.
    island = np.arange(len(rest), 2 * len(rest))
    both_rest = np.vstack([rest, rest + (1.0, 0.0, 0.0)])
    both_faces = np.vstack([faces, faces + len(rest)])
    fixed = np.concatenate([left, right])
    with pytest.raises(ValueError, match=r"144 free vertices \(first: vertex 144\) are joined to no sponsor"):
        harmonic_solve(both_rest, both_faces, np.concatenate([free, island]), fixed, np.zeros((len(fixed), 1)))


def test_a_linear_map_is_the_same_product_stored_sparse_or_dense():
    rng = np.random.default_rng(11)
    dense = rng.random((40, 12))
    mostly_zero = dense * (rng.random((40, 12)) < 0.2)
    values = rng.normal(size=(12, 3))
    for matrix, sparse in ((dense, False), (mostly_zero, True)):
        mapped = LinearMap.of(matrix)
        assert isinstance(mapped.matrix, csr_matrix) is sparse
        assert mapped.shape == (40, 12)
        np.testing.assert_allclose(mapped(values), matrix @ values, rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(mapped.toarray(), matrix)
