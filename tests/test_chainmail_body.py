"""Behaviour of chainmail.Body: exact values, invariants and the errors bad input gets."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from chainmail import RIGID, Body, Material

SOFT = Material(0.7, 1.1, 0.1)


def chain(n=6, spacing=10.0, material=Material(0.7, 1.1, 0.0)):
    vertices = np.zeros((n, 3))
    vertices[:, 0] = np.arange(n) * spacing
    return Body.from_edges(vertices, [[i, i + 1] for i in range(n - 1)], material)


def sphere(subdivisions=2, material=SOFT):
    mesh = trimesh.creation.icosphere(subdivisions)
    return Body.from_mesh(mesh.vertices, mesh.faces, material)


def grid(n=9, material=SOFT):
    """A square lattice in the z = 0 plane, symmetric under x -> -x."""
    xs = np.linspace(-1, 1, n)
    vertices = np.array([[x, y, 0.0] for y in xs for x in xs])
    edges = [[r * n + c, r * n + c + 1] for r in range(n) for c in range(n - 1)]
    edges += [[r * n + c, (r + 1) * n + c] for r in range(n - 1) for c in range(n)]
    return Body.from_edges(vertices, edges, material)


# -------------------------------------------------------------------------------------------------
# Exact values


@pytest.mark.parametrize("method", ["exact", "seed"])
def test_chain_pulled_at_one_end_takes_up_each_links_slack(method):
    body = chain()
    result = body.deform([5], [[58.0, 0, 0]], method=method)
    # Each 10-unit link may stretch to 11: the pull of 8 falls off by 1 per link.
    np.testing.assert_allclose(body.positions[:, 0], [3, 14, 25, 36, 47, 58], atol=1e-12)
    np.testing.assert_array_equal(body.positions[:, 1:], 0)
    assert (result.visited, result.moved, result.conflicts) == (6, 6, 0)


def test_chain_pushed_compresses_to_the_compression_ratio():
    body = chain()
    body.deform([0], [[10.0, 0, 0]])
    # A 10-unit link may shrink to 7: pushing the first element by 10 moves the next by 7, then 4, then 1.
    np.testing.assert_allclose(body.positions[:, 0], [10, 17, 24, 31, 40, 50], atol=1e-12)


def test_rigid_material_carries_a_translation_exactly_to_every_element():
    body = sphere(material=RIGID)
    shift = np.array([0.3, -0.2, 0.7])
    result = body.deform([7], [body.rest[7] + shift])
    np.testing.assert_array_equal(body.positions, body.rest + shift)
    assert result.moved == body.n_elements
    assert result.conflicts == 0


def test_a_move_inside_the_slack_moves_nothing_else():
    body = chain()
    result = body.deform([5], [[50.5, 0, 0]])  # the last link may stretch by 1
    np.testing.assert_array_equal(body.positions[:5], body.rest[:5])
    assert body.positions[5, 0] == 50.5
    assert result.moved == 1


def test_two_sponsors_squeeze_a_chain_from_both_ends():
    body = chain()
    body.deform([0, 5], [[5.0, 0, 0], [45.0, 0, 0]])
    # Each end moved 5 inward; the links next to them absorb 3 (10 -> 7) and pass the remaining 2 on.
    np.testing.assert_allclose(body.positions[:, 0], [5, 12, 20, 30, 38, 45], atol=1e-12)
    assert body.max_violation() <= 1e-12


# -------------------------------------------------------------------------------------------------
# Invariants


def test_result_does_not_depend_on_vertex_or_sponsor_order():
    mesh = trimesh.creation.icosphere(3)
    rng = np.random.default_rng(4)
    body = Body.from_mesh(mesh.vertices, mesh.faces, SOFT)
    sponsors = rng.choice(body.n_elements, 12, replace=False)
    targets = body.rest[sponsors] * 0.93 + 0.01 * rng.standard_normal((12, 3))
    body.deform(sponsors, targets)
    reference = body.positions

    perm = rng.permutation(body.n_elements)
    inverse = np.argsort(perm)
    shuffled = Body.from_mesh(np.asarray(mesh.vertices)[perm], inverse[np.asarray(mesh.faces)], SOFT)
    order = rng.permutation(12)
    shuffled.deform(inverse[sponsors][order], targets[order])
    np.testing.assert_array_equal(shuffled.positions[inverse], reference)


@pytest.mark.parametrize("seed", range(5))
def test_exact_deform_and_every_relax_after_it_stay_valid(seed):
    rng = np.random.default_rng(seed)
    body = sphere(3)
    for frame in range(6):
        sponsors = rng.choice(body.n_elements, 10, replace=False)
        targets = body.positions[sponsors] - 0.02 * body.rest[sponsors]
        result = body.deform(sponsors, targets)
        assert result.conflicts == 0
        assert body.max_violation() <= 1e-9
        for _ in range(3):
            body.relax(iterations=2)
            assert body.max_violation() <= 1e-9
        np.testing.assert_array_equal(body.positions[sponsors], targets)  # held through relaxation


def test_symmetric_sponsors_on_a_symmetric_mesh_give_a_mirror_symmetric_result():
    body = grid()
    n = 9
    left, right = 2 * n + 1, 2 * n + 7  # mirror images under x -> -x
    targets = body.rest[[left, right]] + [[-0.1, 0.05, 0.2], [0.1, 0.05, 0.2]]
    body.deform([left, right], targets)
    positions = body.positions
    mirrored = positions.reshape(n, n, 3)[:, ::-1].reshape(-1, 3) * [-1, 1, 1]
    np.testing.assert_allclose(positions, mirrored, atol=1e-12)
    body.relax(iterations=5)
    positions = body.positions
    mirrored = positions.reshape(n, n, 3)[:, ::-1].reshape(-1, 3) * [-1, 1, 1]
    np.testing.assert_allclose(positions, mirrored, atol=1e-12)


def test_contradicting_sponsors_yield_and_the_body_does_not_tear():
    body = chain(material=Material(1.0, 1.0, 0.0))  # rigid links cannot stretch at all
    result = body.deform([0, 5], [[-1.0, 0, 0], [51.0, 0, 0]])
    assert result.conflicting_sponsors.tolist() == [0, 5]
    assert result.conflicts == 6  # every element's bounds cross
    # Pulled equally both ways, a rigid chain stays put; each sponsor misses its target by 1.
    np.testing.assert_array_equal(body.positions, body.rest)
    assert result.sponsor_miss == pytest.approx(1.0)
    assert body.max_violation() == 0.0


def test_a_sponsor_pulling_against_a_stiff_region_yields_partway():
    body = chain()  # stretch limit 1.1: the chain may lengthen by 5 in all
    result = body.deform([0, 5], [[0.0, 0, 0], [60.0, 0, 0]])  # asks for 10
    assert result.conflicting_sponsors.tolist() == [0, 5]
    assert body.max_violation() <= 1e-12
    assert np.isfinite(body.positions).all()
    x = body.positions[:, 0]
    assert x[5] - x[0] == pytest.approx(55.0)  # stretched exactly to its limit, no further
    assert result.sponsor_miss > 0


def test_conflicts_in_one_place_leave_a_distant_region_exact():
    body = grid(material=Material(1.0, 1.0, 0.0))
    # Two rigidly linked neighbours pulled apart: a contradiction, reported, with nothing torn.
    result = body.deform([0, 1], [body.rest[0] + [-0.5, 0, 0], body.rest[1] + [0.5, 0, 0]])
    assert result.conflicts > 0 and sorted(result.conflicting_sponsors.tolist()) == [0, 1]
    assert np.isfinite(body.positions).all()
    assert body.max_violation() <= 1e-12


def test_relaxation_returns_an_unheld_body_to_rest():
    body = sphere(2)
    body.deform([0, 5], body.rest[[0, 5]] * 0.9)
    body.release()
    result = body.relax(iterations=2000)
    assert result.converged
    np.testing.assert_allclose(body.positions, body.rest, atol=1e-9)
    assert body.max_violation() <= 1e-12


def test_relaxation_holds_sponsors_until_released():
    body = sphere(2)
    targets = body.rest[[3]] * 0.9
    body.deform([3], targets)
    body.relax(iterations=50)
    np.testing.assert_array_equal(body.positions[3], targets[0])
    assert body.held.tolist() == [3]
    body.release()
    assert body.held.tolist() == []
    body.relax(iterations=50)
    assert np.linalg.norm(body.positions[3] - targets[0]) > 1e-3


def test_relaxation_spreads_a_held_dent_smoothly():
    body = sphere(3)
    tip = 0
    body.deform([tip], body.rest[[tip]] * 0.9)
    before = np.linalg.norm(body.displacements, axis=1)
    body.relax(iterations=100)
    after = np.linalg.norm(body.displacements, axis=1)
    assert after[tip] == pytest.approx(before[tip])
    links = body.links
    ring = links[links[:, 0] == tip, 1]
    # Neighbours lean toward the held tip more than the propagation alone left them.
    assert (after[ring] >= before[ring] - 1e-12).all()
    assert body.max_violation() <= 1e-9


def test_relax_stops_at_its_time_budget():
    body = sphere(5)
    body.deform([0], body.rest[[0]] * 0.5)
    body.release()
    # Converging this 10k-element dent takes hundreds of sweeps; the budget allows a handful.
    result = body.relax(iterations=None, time_budget_s=0.01)
    assert 1 <= result.sweeps < 300
    assert not result.converged


def test_a_rotating_base_is_not_read_as_shear():
    body = sphere(2)
    angle = np.radians(20)
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    base = body.rest @ rotation.T + [0.1, 0.0, 0.3]
    result = body.deform([0, 9], base[[0, 9]], base=base)
    np.testing.assert_allclose(body.positions, base, atol=1e-15)
    assert result.moved == 0
    body.relax(iterations=5, base=base)
    np.testing.assert_allclose(body.positions, base, atol=1e-15)
    # Without the base, the same targets are a large rotation of the rest shape: most of the body moves.
    body.reset()
    assert body.deform([0, 9], base[[0, 9]]).moved > body.n_elements // 2


def test_sponsors_on_a_body_at_its_base_move_nothing_and_a_departure_still_propagates():
    body = sphere(2)
    base = body.rest + [0.0, 0.0, 0.5]
    held = [0, 9, 17]
    result = body.deform(held, base[held], base=base)
    assert (result.sponsors, result.visited, result.moved, result.conflicts, result.sponsor_miss) == (3, 0, 0, 0, 0.0)
    assert np.array_equal(body.positions, base)
    assert body.largest_displacement == 0.0
    # The shortcut holds only at rest on the base: a sponsor off its base still drives its neighbours.
    target = base[held].copy()
    target[0] += [0.3, 0.0, 0.0]
    result = body.deform(held, target, base=base)
    assert result.moved > 1
    np.testing.assert_allclose(body.positions[held], target, atol=1e-12)
    assert body.max_violation() <= 1e-15
    # And a body still dented from an earlier press is worked out in full even with its sponsors on base.
    result = body.deform(held, base[held], base=base)
    assert result.visited > 0
    np.testing.assert_allclose(body.positions[held], base[held], atol=1e-12)


def test_displacements_ride_on_a_moving_base():
    body = chain()
    base = body.rest.copy()
    body.deform([5], [[58.0, 0, 0]], base=base)
    dent = body.displacements
    moved_base = base + [0, 0, 2.0]
    body.relax(iterations=0, base=moved_base)
    np.testing.assert_allclose(body.positions, moved_base + dent)


def test_the_body_keeps_its_own_copy_of_a_base_the_caller_changes_later():
    body = chain()
    base = body.rest + [0, 0, 1.0]
    body.deform([5], base[[5]], base=base)
    before = body.base
    base += 7.0
    assert np.array_equal(body.base, before)
    assert np.array_equal(body.positions, before)


def test_seed_baseline_leaves_violations_where_exact_leaves_none():
    exact, seed = sphere(3), sphere(3)
    rng = np.random.default_rng(1)
    sponsors = rng.choice(exact.n_elements, 20, replace=False)
    targets = exact.rest[sponsors] * 0.9
    assert exact.deform(sponsors, targets).conflicts == 0
    seed.deform(sponsors, targets, method="seed")
    assert exact.max_violation() <= 1e-12
    assert seed.max_violation() > 1e-3


def test_per_vertex_materials_make_a_stiff_patch_move_rigidly():
    body = sphere(3)
    patch = np.flatnonzero(body.rest[:, 2] > 0.8)
    body.set_material(patch, RIGID)
    top = int(patch[np.argmax(body.rest[patch, 2])])
    body.deform([top], [body.rest[top] + [0, 0, -0.05]])
    shift = body.positions[patch] - body.rest[patch]
    # Links inside the rigid patch cannot change, so every patch element moves by the same vector.
    np.testing.assert_allclose(shift, np.broadcast_to([0, 0, -0.05], shift.shape), atol=1e-12)


def test_reset_returns_to_rest_and_drops_held_sponsors():
    body = sphere(1)
    body.deform([1], body.rest[[1]] * 0.5)
    body.reset()
    np.testing.assert_array_equal(body.positions, body.rest)
    assert body.held.size == 0


def test_restore_returns_to_the_captured_shape_base_and_held_sponsors():
    body = sphere(1)
    base = body.rest + [0.0, 0.0, 0.2]
    body.deform([1, 4], body.rest[[1, 4]] * 1.05, base=base)
    saved = body.state()
    positions, held = body.positions, body.held
    body.deform([2], body.rest[[2]] * 0.5)
    body.relax(iterations=3)
    assert not np.allclose(body.positions, positions)
    body.restore(saved)
    np.testing.assert_array_equal(body.positions, positions)
    np.testing.assert_array_equal(body.base, base)
    np.testing.assert_array_equal(body.held, held)


def test_a_restored_body_moves_on_exactly_as_the_original_did():
    body = sphere(1)
    body.deform([1], body.rest[[1]] * 1.05)
    saved = body.state()
    body.deform([3], body.rest[[3]] * 0.9)
    expected = body.positions
    body.deform([5], body.rest[[5]] * 0.5)
    body.restore(saved)
    body.deform([3], body.rest[[3]] * 0.9)
    np.testing.assert_array_equal(body.positions, expected)


def test_one_state_restores_more_than_once_and_is_not_changed_by_the_body():
    body = sphere(1)
    body.deform([1], body.rest[[1]] * 1.05)
    saved = body.state()
    positions = body.positions
    for _ in range(2):
        body.restore(saved)
        body.deform([2], body.rest[[2]] * 0.5)
    body.restore(saved)
    np.testing.assert_array_equal(body.positions, positions)


def test_restore_refuses_another_body_s_state_and_other_objects():
    body = sphere(1)
    with pytest.raises(ValueError, match="holds 162 elements; this body has 42"):
        body.restore(sphere(2).state())
    with pytest.raises(TypeError, match="BodyState"):
        body.restore(body.positions)


def test_positions_is_a_copy_and_rest_is_read_only():
    body = sphere(1)
    body.positions[:] = 99
    np.testing.assert_array_equal(body.positions, body.rest)
    with pytest.raises(ValueError):
        body.rest[0, 0] = 1.0
    assert body.positions.dtype == np.float64 and body.positions.shape == (body.n_elements, 3)


# -------------------------------------------------------------------------------------------------
# Bad input


def test_material_validation_names_the_bad_value():
    with pytest.raises(ValueError, match=r"compression must lie in \(0, 1\], got 1.2"):
        Material(1.2, 1.1, 0.1)
    with pytest.raises(ValueError, match=r"compression must lie in \(0, 1\], got 0.0"):
        Material(0.0, 1.1, 0.1)
    with pytest.raises(ValueError, match="stretch must be >= 1, got 0.9"):
        Material(0.7, 0.9, 0.1)
    with pytest.raises(ValueError, match="shear must be >= 0, got -0.1"):
        Material(0.7, 1.1, -0.1)
    with pytest.raises(ValueError, match="stretch must be finite"):
        Material(0.7, float("nan"), 0.1)
    with pytest.raises(TypeError, match="compression must be a real number"):
        Material("0.7", 1.1, 0.1)


@pytest.mark.parametrize(
    "vertices, faces, error, message",
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), ValueError, "at least one element"),
        (np.zeros((4, 2)), [[0, 1, 2]], ValueError, r"vertices must have shape \(N, 3\)"),
        ([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]], [[0, 1, 2]], ValueError, "vertices must be finite; row 2"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], ValueError, r"faces holds index 3, outside 0..2"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 1]], ValueError, "faces row 0 repeats a vertex"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.zeros((0, 3), int), ValueError, "at least one face"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0.0, 1.0, 2.0]], TypeError, "faces must hold integers"),
        ([["a", "b", "c"]], [[0, 0, 0]], TypeError, "vertices must hold real numbers"),
    ],
)
def test_from_mesh_rejects_bad_meshes(vertices, faces, error, message):
    with pytest.raises(error, match=message):
        Body.from_mesh(vertices, faces)


def test_from_edges_rejects_self_links_and_bad_shapes():
    with pytest.raises(ValueError, match="edges row 1 links element 2 to itself"):
        Body.from_edges(np.zeros((3, 3)), [[0, 1], [2, 2]])
    with pytest.raises(ValueError, match=r"edges must have shape \(M, 2\)"):
        Body.from_edges(np.zeros((3, 3)), [0, 1, 2])
    with pytest.raises(TypeError, match="material must be a chainmail.Material"):
        Body.from_edges(np.zeros((3, 3)), [[0, 1]], material=(0.7, 1.1, 0.1))


@pytest.mark.parametrize(
    "indices, targets, error, message",
    [
        ([0, 7], [[0, 0, 0], [1, 1, 1]], ValueError, "indices holds index 7, outside 0..5"),
        ([-1], [[0, 0, 0]], ValueError, "indices holds index -1, outside 0..5"),
        ([2, 2], [[0, 0, 0], [1, 1, 1]], ValueError, "indices must not repeat an index; 2 appears 2 times"),
        ([3, 1, 3], [[0, 0, 0]] * 3, ValueError, "indices must not repeat an index; 3 appears 2 times"),
        ([1], [[0, np.nan, 0]], ValueError, "targets must be finite; row 0"),
        ([1], [[0, np.inf, 0]], ValueError, "targets must be finite; row 0"),
        ([1, 2], [[0, 0, 0]], ValueError, r"targets must have shape \(2, 3\), got \(1, 3\)"),
        ([1], [0, 0, 0], ValueError, r"targets must have shape \(1, 3\)"),
        ([1.0], [[0, 0, 0]], TypeError, "indices must hold integers"),
        ([[1]], [[0, 0, 0]], ValueError, "indices must be one-dimensional"),
    ],
)
def test_deform_rejects_bad_sponsors_before_touching_anything(indices, targets, error, message):
    body = chain()
    body.deform([5], [[51.0, 0, 0]])
    before = body.positions
    with pytest.raises(error, match=message):
        body.deform(indices, targets)
    np.testing.assert_array_equal(body.positions, before)
    assert body.held.tolist() == [5]


def test_deform_rejects_unknown_methods_and_bad_bases():
    body = chain()
    with pytest.raises(ValueError, match=r"method must be one of \('exact', 'seed'\), got 'fast'"):
        body.deform([0], [[0, 0, 0]], method="fast")
    with pytest.raises(ValueError, match="method must be one of"):
        body.deform([0], [[0, 0, 0]], method=None)
    with pytest.raises(ValueError, match=r"base must have shape \(6, 3\), got \(5, 3\)"):
        body.deform([0], [[0, 0, 0]], base=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="base must be finite"):
        body.relax(base=np.full((6, 3), np.nan))


def test_relax_rejects_bad_arguments():
    body = chain()
    with pytest.raises(ValueError, match="iterations must be >= 0, got -1"):
        body.relax(iterations=-1)
    with pytest.raises(TypeError, match="iterations must be an int or None"):
        body.relax(iterations=2.5)
    with pytest.raises(ValueError, match="time_budget_s must be a finite number > 0"):
        body.relax(time_budget_s=0)
    with pytest.raises(ValueError, match="relax needs iterations or time_budget_s"):
        body.relax(iterations=None)


def test_set_material_checks_its_arguments():
    body = chain()
    with pytest.raises(TypeError, match="material must be a chainmail.Material"):
        body.set_material([0], "rigid")
    with pytest.raises(ValueError, match="indices holds index 9"):
        body.set_material([9], RIGID)


def test_empty_sponsor_set_moves_nothing():
    body = chain()
    result = body.deform(np.zeros(0, dtype=int), np.zeros((0, 3)))
    assert (result.visited, result.moved, result.conflicts) == (0, 0, 0)
    np.testing.assert_array_equal(body.positions, body.rest)
