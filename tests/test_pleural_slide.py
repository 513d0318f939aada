"""The lungs' glide up the pleura (anatomy/pleural_slide.py), on a sphere inside a slightly larger wall."""

import numpy as np
import pytest
import trimesh

from anatomy.binding import CarrierSpace, SurfaceBinding
from anatomy import pleural_slide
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


def _place_twin(glide: PleuralSlide, base, rest, wall_positions, drop=None):
    """Numpy twin of the glide kernel."""
    rows = glide.rows
    drop = np.zeros(len(rows)) if drop is None else drop
    rise = (base[glide.source, 2] - rest[glide.source, 2]) - (base[rows, 2] - rest[rows, 2])
    up = np.clip(glide.taper * rise, 0.0, glide.up.longest * glide.step_m)
    down = np.clip(glide.taper * drop, 0.0, glide.down.longest * glide.step_m)
    rising = up >= down
    slide = np.where(rising, up, down)
    steps = slide / glide.step_m
    below = np.minimum(steps.astype(np.int64), glide.up.points.shape[1] - 2)
    path = np.arange(len(rows))

    def sample(k):
        """The binding of each path's k-th sample, for the bound-point twin in test_binding."""
        pick = [np.where(rising[:, None] if a.ndim == 2 else rising, a, b)
                for a, b in ((glide.up.corners[path, k], glide.down.corners[path, k]),
                             (glide.up.weights[path, k], glide.down.weights[path, k]),
                             (glide.up.offset[path, k], glide.down.offset[path, k]))]
        return SurfaceBinding(*pick, np.zeros(len(rows)))

    low, high = (_follow_twin(sample(k), wall_positions) for k in (below, below + 1))
    out = base.copy()
    out[rows] = low + (steps - below)[:, None] * (high - low)
    return out, np.where(rising, up, -down)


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


def test_a_falling_floor_without_a_piston_drop_slides_nothing(scene):
    rest, _, _, _, wall_rest, glide = scene
    pose = bound_pose(scene, floor_rise=-0.01)
    before = pose.copy()
    assert (glide.place(pose, rest, wall_rest) == 0).all()
    np.testing.assert_allclose(pose, before, atol=1e-12)


def test_a_sinking_piston_slides_the_band_down_the_wall_by_the_tapered_drop(scene):
    rest, _, _, _, wall_rest, glide = scene
    pose = bound_pose(scene)
    start = pose[glide.rows].copy()
    drop = np.full(len(glide.rows), 0.01)
    slide = glide.place(pose, rest, wall_rest, drop)
    # Low on the sphere the wall turns toward the horizontal, and straight down is no longer along it.
    free = (glide.down.longest * STEP >= 0.01) & (rest[glide.rows, 2] > -0.04)
    assert free.sum() > 100
    np.testing.assert_allclose(slide[free], -glide.taper[free] * 0.01, atol=1e-15)
    moved = pose[glide.rows] - start
    going = glide.taper > 0.1
    assert (moved[going & free, 2] < 0).all(), "every band vertex that slides goes down"
    # Straight down, each sample bound to the wall: it keeps to the wall, which curves in under the
    # equator, so it goes down by less than the slide, but not by much less.
    fell, wanted = -moved[going & free, 2], -slide[going & free]
    assert (fell <= wanted + 1e-4).all() and (fell >= 0.5 * wanted).all()
    radius = np.linalg.norm(pose[glide.rows], axis=1)
    assert np.abs(radius - RADIUS).max() < 1e-3


def test_the_kernel_agrees_with_its_numpy_twin_going_down(scene):
    rest, _, _, wall, wall_rest, glide = scene
    turn = trimesh.transformations.rotation_matrix(0.03, [1.0, 0.2, 0.0])[:3, :3]
    moved_wall = wall_rest @ turn.T + np.array([0.001, -0.002, -0.004])
    drop = np.random.default_rng(7).uniform(0.0, 0.04, len(glide.rows))
    # The floor rising 12 mm slides the rows beside it up; the rest, unrisen, go down by their drop.
    pose = bound_pose(scene, floor_rise=0.012)
    pose[glide.rows] = SurfaceBinding.bind(rest[glide.rows], wall, wall_rest, 0.02).follow(moved_wall)
    expected, expected_slide = _place_twin(glide, pose, rest, moved_wall, drop)
    slide = glide.place(pose, rest, moved_wall, drop)
    assert (slide > 0.001).any() and (slide < -0.001).any()
    np.testing.assert_allclose(slide, expected_slide, atol=1e-15)
    np.testing.assert_allclose(pose, expected, atol=1e-14)


@pytest.fixture(scope="module")
def gapped(scene):
    """The band above the equator on a wall with a band missing between z = -0.05 and -0.04."""
    rest, faces, floor, _, wall_rest, _ = scene
    shell = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS * 1.01)
    height = wall_rest[np.asarray(shell.faces)][:, :, 2]
    kept = np.asarray(shell.faces)[~((height > -0.05) & (height < -0.04)).any(axis=1)]
    wall = CarrierSpace.of(["wall"], {"wall": wall_rest}, {"wall": kept})
    band = np.setdiff1d(np.flatnonzero((rest[:, 2] > -0.035) & (rest[:, 2] < 0.0)), floor)
    binding = SurfaceBinding.bind(rest[band], wall, wall_rest, 0.02)
    glide = PleuralSlide.build(rest, faces, band, floor, np.flatnonzero(rest[:, 2] > 0.095), wall, wall_rest,
                               0.02, 1.0, STEP, LONGEST, (float(binding.offset.min()), float(binding.offset.max())))
    return wall, glide


def test_a_path_down_ends_before_its_bound_samples_leap(scene, gapped):
    # Straight down into the missing band, the samples' wall points stay on its upper edge and then leap
    # to its lower one; each path ends before the leap.
    wall_rest = scene[4]
    _, glide = gapped
    down = glide.down
    ended = down.longest < down.points.shape[1] - 1
    assert ended.any(), "some paths run down into the missing band"
    path = np.arange(len(glide.rows))

    def bound(k):
        return _follow_twin(SurfaceBinding(down.corners[path, k], down.weights[path, k], down.offset[path, k],
                                           np.zeros(len(path))), wall_rest)

    places = np.stack([bound(k) for k in range(down.points.shape[1])], axis=1)
    # The kept faces above the band reach down to z = -0.04; a bound sample below that has leapt it.
    assert places[ended, :, 2].min() > -0.04 - 0.002, "every path ends before the leap over the band"
    leaps = np.linalg.norm(np.diff(places, axis=1), axis=2)
    np.testing.assert_array_less(leaps, pleural_slide.DOWN_LEAP * STEP + 1e-12)


def test_paths_down_shorten_gradually_from_one_vertex_to_the_next(scene, gapped):
    # On the wall with a missing band the paths end at many lengths: along every edge of the
    # band, one path is at most DOWN_GROWTH of the edge's length longer than the other.
    rest, faces, _, _, _, _ = scene
    _, glide = gapped
    longest = glide.down.longest
    assert longest.max() - longest.min() >= 4, "the paths end at many lengths"
    edges = trimesh.Trimesh(rest, faces, process=False).edges_unique
    at = {int(r): i for i, r in enumerate(glide.rows)}
    inside = np.array([int(a) in at and int(b) in at for a, b in edges])
    a = np.array([at[int(v)] for v in edges[inside, 0]])
    b = np.array([at[int(v)] for v in edges[inside, 1]])
    length = np.linalg.norm(rest[edges[inside, 0]] - rest[edges[inside, 1]], axis=1)
    allowance = pleural_slide.DOWN_GROWTH * length / STEP
    assert (np.abs(longest[a] - longest[b]) <= allowance + 1).all()
    # Later samples repeat each path's end, as for the paths up.
    for k in range(glide.down.points.shape[1]):
        past = longest < k
        np.testing.assert_array_equal(glide.down.points[past, k], glide.down.points[past, longest[past]])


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
    np.testing.assert_allclose(slide, np.minimum(glide.taper * 1.0, glide.up.longest * STEP))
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
    up = glide.up
    ends = up.points[np.arange(len(glide.rows)), up.longest]
    assert (up.longest < up.points.shape[1] - 1).any(), "some paths run off the wall's top"
    # Every sample up to a path's end is within reach of the wall; the samples after it repeat the end.
    assert ends[:, 2].max() < -0.02 + index_reach + 1e-9
    for k in range(up.points.shape[1]):
        past = up.longest < k
        np.testing.assert_array_equal(up.points[past, k], ends[past])
    pose = rest.copy()
    pose[floor, 2] += 0.05
    pose[glide.rows] = binding.follow(wall_rest)[np.searchsorted(band, glide.rows)]
    slide = glide.place(pose, rest, wall_rest)
    assert (slide <= up.longest * STEP + 1e-15).all() and (slide == up.longest * STEP).any()


def test_wrong_shapes_are_refused_before_any_kernel(scene):
    rest, faces, floor, wall, wall_rest, glide = scene
    with pytest.raises(ValueError, match=r"base: expected shape"):
        glide.place(rest[:-1].copy(), rest, wall_rest)
    with pytest.raises(ValueError, match=r"wall_positions: expected \(N, 3\)"):
        glide.place(rest.copy(), rest, wall_rest[:10])
    with pytest.raises(ValueError, match=r"base: expected a C-contiguous float64"):
        glide.place(np.asfortranarray(rest), rest, wall_rest)
    with pytest.raises(ValueError, match=r"drop: expected \d+ finite values \(one per band row\)"):
        glide.place(rest.copy(), rest, wall_rest, np.zeros(3))
    with pytest.raises(ValueError, match=r"drop: expected"):
        glide.place(rest.copy(), rest, wall_rest, np.full(len(glide.rows), np.nan))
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
    # (Straight down, the paths under the equator cross the wall: only the paths up are all beyond it.)
    for paths in (glide.up,):
        assert np.abs(paths.offset).min() > 0.005, "the samples lie beyond the near search"
        expected = SurfaceBinding.bind(paths.points.reshape(-1, 3), far_wall, far_rest, 0.02)
        np.testing.assert_array_equal(paths.corners.reshape(-1, 3), expected.corners)
        np.testing.assert_allclose(paths.weights.reshape(-1, 3), expected.weights, atol=1e-15)
        np.testing.assert_allclose(paths.offset.ravel(), expected.offset, atol=1e-15)
