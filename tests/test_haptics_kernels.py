"""The haptics kernels against their numpy twins (tests/haptics_reference.py)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from server.haptics import SurfaceSet, TouchableMesh
from server.haptics.clock import clock_functions, monotonic_now
from server.haptics.grid import (
    CELLS_TOO_FEW,
    GRID_INT,
    GRID_REAL,
    ITEMS_TOO_FEW,
    bin_faces,
    closest_face,
    cull,
    first_hit,
)
from server.haptics.proxy import constrained_goal
from server.haptics.samples import SampleRing, interpolate
from server.haptics.surfaces import _organ_displacements
from server.haptics.triangles import closest_on_triangle, plane_barycentric, segment_hit
from tests import haptics_reference as ref


def _triangles(rng, n):
    return rng.normal(size=(n, 3, 3))


def test_closest_point_on_triangle_matches_the_twin_in_every_region():
    rng = np.random.default_rng(1)
    for a, b, c in _triangles(rng, 400):
        p = rng.normal(size=3) * 2.0
        q, u, v, w = closest_on_triangle(tuple(p), tuple(a), tuple(b), tuple(c))
        q_ref, weights_ref = ref.closest_on_triangle(p, a, b, c)
        np.testing.assert_allclose(q, q_ref, atol=1e-12)
        np.testing.assert_allclose((u, v, w), weights_ref, atol=1e-9)
        np.testing.assert_allclose(u * a + v * b + w * c, q, atol=1e-12)


def test_closest_point_on_a_degenerate_triangle_is_finite():
    a = (0.0, 0.0, 0.0)
    q, u, v, w = closest_on_triangle((1.0, 2.0, 3.0), a, a, a)
    assert q == a and (u, v, w) == (1.0, 0.0, 0.0)
    q, *_ = closest_on_triangle((0.5, 1.0, 0.0), a, (1.0, 0.0, 0.0), (2.0, 0.0, 0.0))
    np.testing.assert_allclose(q, (0.5, 0.0, 0.0))


def test_plane_barycentric_matches_least_squares():
    rng = np.random.default_rng(2)
    for a, b, c in _triangles(rng, 100):
        p = rng.normal(size=3)
        np.testing.assert_allclose(plane_barycentric(tuple(p), tuple(a), tuple(b), tuple(c)),
                                   ref.plane_barycentric(p, a, b, c), atol=1e-9)


@pytest.mark.parametrize("two_sided", [False, True])
def test_segment_triangle_hits_match_the_twin(two_sided):
    rng = np.random.default_rng(3)
    hits = 0
    for a, b, c in _triangles(rng, 600):
        p, q = rng.normal(size=(2, 3)) * 1.5
        t, side = segment_hit(tuple(p), tuple(q), tuple(a), tuple(b), tuple(c), two_sided, 1e-7)
        t_ref, side_ref = ref.segment_hit(p, q, a, b, c, two_sided)
        if np.isinf(t_ref):
            assert np.isinf(t)
        else:
            hits += 1
            assert t == pytest.approx(t_ref, abs=1e-9) and side == side_ref
    assert hits >= 15  # the sample exercises real hits


def test_a_one_sided_triangle_stops_only_segments_from_its_front():
    a, b, c = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)  # normal +z
    assert segment_hit((0.2, 0.2, 1.0), (0.2, 0.2, -1.0), a, b, c, False, 0.0) == (0.5, 1)
    assert np.isinf(segment_hit((0.2, 0.2, -1.0), (0.2, 0.2, 1.0), a, b, c, False, 0.0)[0])
    assert segment_hit((0.2, 0.2, -1.0), (0.2, 0.2, 1.0), a, b, c, True, 0.0) == (0.5, -1)


def _sphere():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)


def _grid(vertices, faces, cell, margin):
    cell_start = np.zeros(200_000, dtype=np.int32)
    cell_items = np.zeros(400_000, dtype=np.int32)
    grid_real = np.zeros(GRID_REAL)
    grid_int = np.zeros(GRID_INT, dtype=np.int64)
    n = bin_faces(vertices, faces, 0, len(faces), 0, len(vertices), cell, margin, cell_start, cell_items, grid_real,
                  grid_int)
    assert n > 0
    return cell_start, cell_items, grid_real, grid_int


def _index(vertices, faces, *, two_organs=False):
    """The per-organ grid index of a SurfaceSet over the mesh (split into two organs if asked)."""
    if two_organs:
        half = len(faces) // 2
        meshes = {"a": TouchableMesh(vertices, faces[:half], "lung"), "b": TouchableMesh(vertices, faces[half:], "bone")}
    else:
        meshes = {"a": TouchableMesh(vertices, faces, "lung")}
    surfaces = SurfaceSet(meshes, cell_m=0.006, margin_m=0.0)
    a = surfaces.arrays
    return a["vertices"][0], a["faces"], surfaces.index, surfaces.slots()


@pytest.mark.parametrize("margin", [0.0, 0.002])
def test_grid_lists_every_face_in_exactly_the_cells_its_box_overlaps(margin):
    vertices, faces = _sphere()
    cell = 0.007
    cell_start, cell_items, grid_real, grid_int = _grid(vertices, faces, cell, margin)
    origin, dims, lists = ref.grid_lists(vertices, faces, cell, margin)
    np.testing.assert_allclose(grid_real[:3], origin)
    assert tuple(grid_int[:3]) == tuple(dims)
    n_cells = int(np.prod(dims))
    for c in range(n_cells):
        assert sorted(cell_items[cell_start[c]:cell_start[c + 1]].tolist()) == lists.get(c, [])
    assert grid_int[3] == sum(len(v) for v in lists.values())


def test_grid_reports_too_little_capacity_instead_of_writing_past_it():
    vertices, faces = _sphere()
    grid_real, grid_int = np.zeros(GRID_REAL), np.zeros(GRID_INT, dtype=np.int64)
    ranges = (0, len(faces), 0, len(vertices))
    assert bin_faces(vertices, faces, *ranges, 0.001, 0.0, np.zeros(10, dtype=np.int32), np.zeros(10, dtype=np.int32),
                     grid_real, grid_int) == CELLS_TOO_FEW
    items = np.full(5, -7, dtype=np.int32)
    assert bin_faces(vertices, faces, *ranges, 0.01, 0.0, np.zeros(10_000, dtype=np.int32), items, grid_real,
                     grid_int) == ITEMS_TOO_FEW
    assert grid_int[3] > 5 and (items == -7).all()


@pytest.mark.parametrize("two_organs", [False, True])
def test_grid_queries_match_brute_force(two_organs):
    vertices, faces = _sphere()
    two_sided = np.zeros(len(faces), dtype=np.uint8)
    vertices, faces, index, slots = _index(vertices, faces, two_organs=two_organs)
    grid = (index, slots)
    rng = np.random.default_rng(4)
    hits = 0
    for _ in range(300):
        p = rng.normal(size=3) * 0.03
        q = p + rng.normal(size=3) * 0.01
        t, face, side = first_hit(tuple(p), tuple(q), vertices, faces, two_sided, *grid, (-1, -1, -1), 0, 1e-7)
        t_ref, face_ref, side_ref = ref.first_hit(p, q, vertices, faces, two_sided)
        assert face == face_ref and side == side_ref
        if face >= 0:
            hits += 1
            assert t == pytest.approx(t_ref, abs=1e-9)
        reach = 0.008
        f, point, _, distance = closest_face(tuple(p), reach, vertices, faces, *grid)
        f_ref, point_ref, _, distance_ref = ref.closest_face(p, reach, vertices, faces)
        # Faces sharing the nearest edge or vertex tie; the point and distance must agree.
        assert (f >= 0) == (f_ref >= 0)
        if f >= 0:
            assert distance == pytest.approx(distance_ref, abs=1e-12)
            np.testing.assert_allclose(point, point_ref, atol=1e-12)
    assert hits > 10


def test_first_hit_skips_excluded_faces():
    vertices, faces = _sphere()
    two_sided = np.zeros(len(faces), dtype=np.uint8)
    vertices, faces, index, slots = _index(vertices, faces)
    grid = (index, slots)
    p, q = (0.001, 0.002, 0.05), (0.001, 0.002, -0.05)
    _, face, _ = first_hit(p, q, vertices, faces, two_sided, *grid, (-1, -1, -1), 0, 1e-7)
    _, other, _ = first_hit(p, q, vertices, faces, two_sided, *grid, (face, -1, -1), 1, 1e-7)
    assert face >= 0 and other == -1  # the only front-facing crossing is the top face


def test_grid_queries_outside_the_grid_or_with_nan_find_nothing():
    vertices, faces = _sphere()
    two_sided = np.zeros(len(faces), dtype=np.uint8)
    vertices, faces, index, slots = _index(vertices, faces)
    grid = (index, slots)
    far = (5.0, 5.0, 5.0)
    assert first_hit(far, (5.0, 5.0, 6.0), vertices, faces, two_sided, *grid, (-1, -1, -1), 0, 1e-7)[1] == -1
    nan = (np.nan, 0.0, 0.0)
    assert first_hit(nan, nan, vertices, faces, two_sided, *grid, (-1, -1, -1), 0, 1e-7)[1] == -1
    assert closest_face(nan, 0.01, vertices, faces, *grid)[0] == -1


def _unit(v):
    v = np.asarray(v, dtype=float)
    return tuple(v / np.linalg.norm(v))


@pytest.mark.parametrize("count", [0, 1, 2, 3])
def test_constrained_goal_matches_dykstra(count):
    rng = np.random.default_rng(10 + count)
    for _ in range(150):
        normals = [_unit(rng.normal(size=3)) for _ in range(3)]
        # Planes through points near the origin, tip below some of them.
        offsets = [float(np.dot(n, rng.normal(size=3) * 0.01)) for n in normals]
        x = rng.normal(size=3) * 0.02
        q, found = constrained_goal(tuple(x), normals[0], offsets[0], normals[1], offsets[1], normals[2],
                                    offsets[2], count)
        expected = ref.constrained_goal(x, normals[:count], offsets[:count])
        assert found
        np.testing.assert_allclose(q, expected, atol=1e-9)


def test_constrained_goal_in_a_right_angled_crease_lands_on_the_crease_line():
    q, found = constrained_goal((0.3, -0.2, -0.5), (0.0, 0.0, 1.0), 0.0, (0.0, 1.0, 0.0), 0.0,
                                (0.0, 0.0, 0.0), 0.0, 2)
    assert found and q == pytest.approx((0.3, 0.0, 0.0))


def _ring(samples):
    ring = SampleRing()
    for t, x, y, z, engaged in samples:
        ring.push(t, (x, y, z), bool(engaged))
    return ring


SAMPLES = [
    (1.0, 0.0, 0.0, 0.0, 1),
    (1.05, 0.01, 0.0, 0.0, 1),
    (1.10, 0.01, 0.02, 0.0, 1),
    (1.20, 0.01, 0.02, 0.0, 0),  # lifted
    (1.30, 0.05, 0.05, 0.05, 1),  # put down elsewhere
    (1.40, 0.06, 0.05, 0.05, 1),
]


@pytest.mark.parametrize("t", [0.5, 1.0, 1.025, 1.05, 1.075, 1.1, 1.15, 1.2, 1.25, 1.3, 1.35, 1.4, 2.0])
def test_interpolation_matches_the_twin(t):
    ring = _ring(SAMPLES)
    position, velocity, engaged, valid = interpolate(ring.ring, int(ring.count[0]), t)
    position_ref, velocity_ref, engaged_ref = ref.interpolate(SAMPLES, t)
    assert valid
    np.testing.assert_allclose(position, position_ref, atol=1e-12)
    np.testing.assert_allclose(velocity, velocity_ref, atol=1e-9)
    assert engaged == engaged_ref


def test_interpolation_is_exact_between_samples_and_holds_after_the_last():
    ring = _ring(SAMPLES[:2])
    position, velocity, engaged, _ = interpolate(ring.ring, 2, 1.02)
    assert position == pytest.approx((0.004, 0.0, 0.0)) and velocity == pytest.approx((0.2, 0.0, 0.0))
    position, velocity, engaged, _ = interpolate(ring.ring, 2, 9.0)
    assert position == pytest.approx((0.01, 0.0, 0.0)) and velocity == (0.0, 0.0, 0.0) and engaged


def test_interpolation_of_an_empty_ring_is_invalid():
    ring = SampleRing()
    *_, engaged, valid = interpolate(ring.ring, 0, 1.0)
    assert not valid and not engaged


def test_the_ring_keeps_only_the_newest_samples_and_never_reads_the_row_being_written():
    ring = SampleRing()
    size = ring.ring.shape[0]
    for n in range(3 * size):
        ring.push(float(n), (float(n), 0.0, 0.0), True)
    # The oldest usable sample is size - 1 back; asking for older time holds it, disengaged.
    oldest = 3 * size - (size - 1)
    position, _, engaged, _ = interpolate(ring.ring, int(ring.count[0]), 0.0)
    assert position[0] == oldest and not engaged
    position, *_ = interpolate(ring.ring, int(ring.count[0]), oldest + 0.5)
    assert position[0] == pytest.approx(oldest + 0.5)


def test_ring_times_are_kept_increasing():
    ring = SampleRing()
    assert ring.push(2.0, (0.0, 0.0, 0.0), True) == 2.0
    assert ring.push(1.0, (1.0, 0.0, 0.0), True) == pytest.approx(2.0 + 1e-6)


def test_culling_keeps_exactly_the_organs_whose_grid_box_the_query_box_meets():
    vertices, faces = _sphere()
    _, _, index, slots = _index(vertices, faces, two_organs=True)
    grid_real, grid_int = index[4], index[5]
    rng = np.random.default_rng(5)
    out = np.zeros(2, dtype=np.int64)
    for _ in range(200):
        centre = rng.normal(size=3) * 0.04
        half = abs(rng.normal()) * 0.01
        lo, hi = tuple(centre - half), tuple(centre + half)
        cull(lo, hi, slots, grid_real, grid_int, out)
        for organ in range(2):
            g = slots[organ]
            box_lo = grid_real[organ, g, :3]
            box_hi = box_lo + grid_int[organ, g, :3] * grid_real[organ, g, 3]
            meets = bool(np.all(np.asarray(hi) >= box_lo) and np.all(np.asarray(lo) <= box_hi))
            assert out[organ] == (g if meets else -1)


def test_organ_displacements_are_each_organs_farthest_vertex_move():
    rng = np.random.default_rng(6)
    binned = rng.normal(size=(30, 3))
    now = binned + rng.normal(size=(30, 3)) * 0.01
    ranges = np.array([[0, 0, 0, 10], [0, 0, 10, 30]], dtype=np.int64)
    expected = [np.linalg.norm(now[a:b] - binned[a:b], axis=1).max() for a, b in ((0, 10), (10, 30))]
    np.testing.assert_allclose(_organ_displacements(now, binned, ranges), expected, rtol=1e-12)


def test_the_loop_clock_is_the_clock_python_timestamps_samples_with():
    gettime, _ = clock_functions()
    timespec = np.zeros(2, dtype=np.int64)
    before = time.monotonic()
    inside = monotonic_now(gettime, timespec)
    after = time.monotonic()
    assert before <= inside <= after
