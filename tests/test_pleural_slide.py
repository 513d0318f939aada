"""The lungs' glide up the pleura (anatomy/pleural_slide.py), on a sphere inside a slightly larger wall."""

import numpy as np
import pytest
import trimesh

from anatomy.binding import CarrierSpace, SurfaceBinding
from anatomy.pleural_slide import PleuralSlide
from tests.test_binding import _follow_twin

RADIUS = 0.1
BAND = 0.08
STEP = 0.002
LONGEST = 0.03


@pytest.fixture(scope="module")
def scene():
    lung = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS)
    rest = np.asarray(lung.vertices, dtype=float)
    faces = np.asarray(lung.faces, dtype=np.int64)
    # The wall is turned a little so that its corners do not line up with the lung's.
    shell = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS * 1.01)
    turn = trimesh.transformations.rotation_matrix(0.05, [0.3, 0.5, 0.8])[:3, :3]
    wall_rest = np.asarray(shell.vertices, dtype=float) @ turn.T
    wall = CarrierSpace.of(["wall"], {"wall": wall_rest}, {"wall": np.asarray(shell.faces)})
    floor = np.flatnonzero(rest[:, 2] < -0.07)
    apex = np.flatnonzero(rest[:, 2] > 0.095)
    band = np.setdiff1d(np.arange(len(rest)), np.union1d(floor, apex))
    binding = SurfaceBinding.bind(rest[band], wall, wall_rest, 0.02)
    glide = PleuralSlide.build(rest, faces, band, floor, apex, wall, wall_rest, 0.02, BAND, STEP, LONGEST,
                               (float(binding.offset.min()), float(binding.offset.max())))
    return rest, faces, floor, wall, wall_rest, glide


def _place_twin(glide: PleuralSlide, base, rest, wall_positions):
    """Numpy twin of the glide kernel."""
    rows = glide.rows
    rise = (base[glide.source, 2] - rest[glide.source, 2]) - (base[rows, 2] - rest[rows, 2])
    slide = np.clip(glide.taper * rise, 0.0, glide.longest * glide.step_m)
    steps = slide / glide.step_m
    below = np.minimum(steps.astype(np.int64), glide.points.shape[1] - 2)
    path = np.arange(len(rows))

    def sample(k):
        """The binding of each path's k-th sample, for the bound-point twin in test_binding."""
        return SurfaceBinding(glide.corners[path, k], glide.weights[path, k], glide.offset[path, k],
                              np.zeros(len(rows)))

    low, high = (_follow_twin(sample(k), wall_positions) for k in (below, below + 1))
    out = base.copy()
    out[rows] = low + (steps - below)[:, None] * (high - low)
    return out, slide


def bound_pose(scene, floor_rise=0.0, wall_shift=(0.0, 0.0, 0.0)):
    """The pose before the glide: the band where its carriers put it, the floor raised."""
    rest, _, floor, wall, wall_rest, glide = scene
    pose = rest.copy()
    pose[floor, 2] += floor_rise
    moved_wall = wall_rest + np.asarray(wall_shift)
    pose[glide.rows] = SurfaceBinding.bind(rest[glide.rows], wall, wall_rest, 0.02).follow(moved_wall)
    return pose


def test_the_band_is_the_surface_within_its_height_of_the_floor_and_tapers_from_it(scene):
    rest, faces, floor, _, _, glide = scene
    assert len(glide.rows) > 100
    assert not np.intersect1d(glide.rows, floor).size
    assert (glide.taper > 0).all() and (glide.taper <= 1).all()
    # A band vertex one edge from the floor takes all but that edge's share of the band; the highest less.
    edges = trimesh.Trimesh(rest, faces, process=False).edges_unique
    touching = edges[np.isin(edges, floor).sum(axis=1) == 1]
    length = np.linalg.norm(rest[touching[:, 0]] - rest[touching[:, 1]], axis=1)
    next_to_floor = np.isin(glide.rows, touching.ravel())
    assert next_to_floor.sum() > 10
    assert glide.taper[next_to_floor].min() >= 1.0 - length.max() / BAND - 1e-12
    highest = np.argmax(rest[glide.rows, 2])
    assert glide.taper[highest] < glide.taper[next_to_floor].min()


def test_with_the_floor_at_rest_nothing_glides_and_the_band_stays_where_its_carriers_put_it(scene):
    rest, _, _, _, wall_rest, glide = scene
    pose = bound_pose(scene)
    before = pose.copy()
    slide = glide.place(pose, rest, wall_rest)
    assert slide.max() < 1e-15  # the carriers' rounding, not a slide
    np.testing.assert_allclose(pose, before, atol=1e-12)


def test_a_rising_floor_slides_the_band_up_its_surface_by_the_tapered_rise(scene):
    rest, _, _, _, wall_rest, glide = scene
    pose = bound_pose(scene, floor_rise=0.01)
    start = pose[glide.rows].copy()
    slide = glide.place(pose, rest, wall_rest)
    np.testing.assert_allclose(slide, glide.taper * 0.01, atol=1e-15)
    moved = pose[glide.rows] - start
    assert (moved[:, 2] > 0).all(), "every band vertex goes up"
    # Along its path, so by about the slide (paths bend with the sphere), and it stays against the wall.
    np.testing.assert_allclose(np.linalg.norm(moved, axis=1), slide, rtol=0.05, atol=2e-4)
    radius = np.linalg.norm(pose[glide.rows], axis=1)
    assert np.abs(radius - RADIUS).max() < 1e-3


def test_the_kernel_agrees_with_its_numpy_twin_on_a_moving_wall(scene):
    rest, _, _, _, wall_rest, glide = scene
    turn = trimesh.transformations.rotation_matrix(0.03, [1.0, 0.2, 0.0])[:3, :3]
    shift = np.array([0.001, -0.002, 0.004])
    moved_wall = wall_rest @ turn.T + shift
    pose = bound_pose(scene, floor_rise=0.012)
    pose[glide.rows] = SurfaceBinding.bind(rest[glide.rows], scene[3], wall_rest, 0.02).follow(moved_wall)
    expected, expected_slide = _place_twin(glide, pose, rest, moved_wall)
    slide = glide.place(pose, rest, moved_wall)
    assert slide.max() > 0.005
    np.testing.assert_allclose(slide, expected_slide, atol=1e-15)
    np.testing.assert_allclose(pose, expected, atol=1e-14)


def test_a_falling_floor_slides_nothing(scene):
    rest, _, _, _, wall_rest, glide = scene
    pose = bound_pose(scene, floor_rise=-0.01)
    before = pose.copy()
    assert (glide.place(pose, rest, wall_rest) == 0).all()
    np.testing.assert_allclose(pose, before, atol=1e-12)


def test_the_glide_reads_the_rise_relative_to_the_wall(scene):
    # The floor and the wall rising together: nothing slides, the wall carries the band up with it.
    rest, _, _, _, wall_rest, glide = scene
    shift = np.array([0.0, 0.0, 0.005])
    pose = bound_pose(scene, floor_rise=0.005, wall_shift=shift)
    slide = glide.place(pose, rest, wall_rest + shift)
    assert np.abs(slide).max() < 1e-12
    np.testing.assert_allclose(pose[glide.rows], bound_pose(scene, 0.0, shift)[glide.rows], atol=1e-12)
    # The floor rising 5 mm past the risen wall slides the band by the tapered 5 mm.
    pose = bound_pose(scene, floor_rise=0.01, wall_shift=shift)
    np.testing.assert_allclose(glide.place(pose, rest, wall_rest + shift), glide.taper * 0.005, atol=1e-15)


def test_no_vertex_glides_past_the_end_of_its_path(scene):
    rest, _, _, _, wall_rest, glide = scene
    pose = bound_pose(scene, floor_rise=1.0)
    slide = glide.place(pose, rest, wall_rest)
    np.testing.assert_allclose(slide, np.minimum(glide.taper * 1.0, glide.longest * STEP))
    assert slide.max() == pytest.approx(LONGEST, abs=STEP)
    assert np.isfinite(pose).all()


def test_a_path_ends_where_it_leaves_the_wall(scene):
    # A wall that stops at z = -0.02: paths climbing past it end at their last sample within reach.
    rest, faces, floor, _, wall_rest, _ = scene
    shell = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS * 1.01)
    low = np.asarray(shell.faces)[(wall_rest[np.asarray(shell.faces)][:, :, 2] < -0.02).all(axis=1)]
    wall = CarrierSpace.of(["wall"], {"wall": wall_rest}, {"wall": low})
    index_reach = 0.005
    band = np.flatnonzero((rest[:, 2] >= -0.07) & (rest[:, 2] < -0.03))
    band = np.setdiff1d(band, floor)
    binding = SurfaceBinding.bind(rest[band], wall, wall_rest, index_reach)
    glide = PleuralSlide.build(rest, faces, band, floor, np.flatnonzero(rest[:, 2] > 0.095), wall, wall_rest,
                               index_reach, BAND, STEP, LONGEST, (float(binding.offset.min()),
                                                                  float(binding.offset.max())))
    ends = glide.points[np.arange(len(glide.rows)), glide.longest]
    assert (glide.longest < glide.points.shape[1] - 1).any(), "some paths run off the wall's top"
    # Every sample up to a path's end is within reach of the wall; the samples after it repeat the end.
    assert ends[:, 2].max() < -0.02 + index_reach + 1e-9
    for k in range(glide.points.shape[1]):
        past = glide.longest < k
        np.testing.assert_array_equal(glide.points[past, k], ends[past])
    pose = rest.copy()
    pose[floor, 2] += 0.05
    pose[glide.rows] = binding.follow(wall_rest)[np.searchsorted(band, glide.rows)]
    slide = glide.place(pose, rest, wall_rest)
    assert (slide <= glide.longest * STEP + 1e-15).all() and (slide == glide.longest * STEP).any()


def test_wrong_shapes_are_refused_before_any_kernel(scene):
    rest, faces, floor, wall, wall_rest, glide = scene
    with pytest.raises(ValueError, match=r"base: expected shape"):
        glide.place(rest[:-1].copy(), rest, wall_rest)
    with pytest.raises(ValueError, match=r"wall_positions: expected \(N, 3\)"):
        glide.place(rest.copy(), rest, wall_rest[:10])
    with pytest.raises(ValueError, match=r"base: expected a C-contiguous float64"):
        glide.place(np.asfortranarray(rest), rest, wall_rest)
    with pytest.raises(ValueError, match=r"band and floor rows overlap"):
        PleuralSlide.build(rest, faces, floor, floor, np.array([0]), wall, wall_rest, 0.02, BAND, STEP, LONGEST,
                           (-0.01, 0.01))


def test_samples_beyond_the_near_search_are_bound_as_closely_as_those_within_it(scene):
    # A wall 6 mm out, past the first, near search (pleural_slide.NEAR_M): every sample is found by the
    # search over the whole reach, and bound exactly as a binding of the same points would be.
    rest, faces, floor, _, _, _ = scene
    shell = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS * 1.06)
    far_rest = np.asarray(shell.vertices, dtype=float)
    far_wall = CarrierSpace.of(["wall"], {"wall": far_rest}, {"wall": np.asarray(shell.faces)})
    band = np.setdiff1d(np.flatnonzero(rest[:, 2] < -0.03), floor)
    glide = PleuralSlide.build(rest, faces, band, floor, np.flatnonzero(rest[:, 2] > 0.095), far_wall, far_rest,
                               0.02, BAND, STEP, LONGEST, (-0.01, 0.01))
    assert np.abs(glide.offset).min() > 0.005, "the samples lie beyond the near search"
    samples = glide.points.reshape(-1, 3)
    expected = SurfaceBinding.bind(samples, far_wall, far_rest, 0.02)
    np.testing.assert_array_equal(glide.corners.reshape(-1, 3), expected.corners)
    np.testing.assert_allclose(glide.weights.reshape(-1, 3), expected.weights, atol=1e-15)
    np.testing.assert_allclose(glide.offset.ravel(), expected.offset, atol=1e-15)
