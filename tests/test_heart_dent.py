"""The heart taking the lungs' imprint: the tracked kernels against a slow numpy twin, and what an imprint
may and may not move."""

import numpy as np
import pytest
import trimesh

from anatomy.geometry.meshing import vertex_neighbours
from anatomy.geometry.spatial import TriangleIndex, winding_numbers
from anatomy.heart_dent import CLEARANCE_M, MAX_DENT_M, NORMAL_PASSES, SPREAD_PASSES, TURNED_COS, HeartDent


def _heart():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    # Squashed and bulged so the surface is smooth but not a sphere (a walk on a sphere is too easy).
    vertices = np.asarray(sphere.vertices, dtype=float) * np.array([1.0, 0.8, 1.2])
    vertices[:, 2] += 0.3 * vertices[:, 0] ** 2 / 0.05
    return np.ascontiguousarray(vertices), np.asarray(sphere.faces, dtype=np.int64)


def _over_faces(heart: np.ndarray, faces: np.ndarray, chosen: np.ndarray, offset_m: np.ndarray) -> np.ndarray:
    """A point over the middle of each ``chosen`` face, ``offset_m`` along its normal (negative: inside). So
    near the surface, each point's nearest triangle is its own face, and no twin can pick another."""
    tri = heart[faces[chosen]]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return np.ascontiguousarray(tri.mean(axis=1) + offset_m[:, None] * normal)


def _imprint_twin(points, heart, faces, give):
    """Slow reference: each point's nearest of all the triangles (a grid search, no walk), signed by its
    normal; the shortfall at that triangle's corners, spread by whole-mesh averaging and scaled by ``give``,
    and the heart sunk along its smoothed area-weighted normals."""
    index = TriangleIndex(heart, faces, cell=0.01)
    _, closest, face = index.closest(points, 1.0)
    normals = index.face_normals[face]
    gap = np.einsum("ij,ij->i", points - closest, normals)
    depth = np.zeros(len(heart))
    short = gap < CLEARANCE_M
    for corners, need in zip(faces[face[short]], CLEARANCE_M - gap[short]):
        depth[corners] = np.maximum(depth[corners], need)
    movable = give > 0.0
    depth = np.where(movable, np.minimum(depth, MAX_DENT_M), 0.0)
    start, neighbours = vertex_neighbours(len(heart), faces)
    owner = np.repeat(np.arange(len(heart)), np.diff(start))
    count = np.diff(start)
    raw = depth.copy()
    for _ in range(SPREAD_PASSES):
        mean = np.bincount(owner, weights=depth[neighbours], minlength=len(heart)) / count
        depth = np.where(movable, np.maximum(raw, mean), 0.0)
    depth *= give
    area_normals = np.cross(heart[faces[:, 1]] - heart[faces[:, 0]], heart[faces[:, 2]] - heart[faces[:, 0]])
    vertex_normals = np.zeros_like(heart)
    for k in range(3):
        np.add.at(vertex_normals, faces[:, k], area_normals)
    vertex_normals /= np.linalg.norm(vertex_normals, axis=1, keepdims=True)
    inside = depth > 0.0
    for _ in range(NORMAL_PASSES):
        summed = vertex_normals + np.column_stack([np.bincount(owner, weights=(vertex_normals[neighbours, k]
                                                                             * inside[neighbours]),
                                                               minlength=len(heart)) for k in range(3)])
        vertex_normals = np.where(inside[:, None], summed, vertex_normals)
        vertex_normals /= np.linalg.norm(vertex_normals, axis=1, keepdims=True)
    sunk = heart - depth[:, None] * vertex_normals
    sunk_normals = np.cross(sunk[faces[:, 1]] - sunk[faces[:, 0]], sunk[faces[:, 2]] - sunk[faces[:, 0]])
    alignment = np.einsum("ij,ij->i", area_normals, sunk_normals)
    turned = (depth[faces] > 0.0).any(axis=1) & (alignment < TURNED_COS * np.sqrt(
        np.einsum("ij,ij->i", area_normals, area_normals) * np.einsum("ij,ij->i", sunk_normals, sunk_normals)))
    return sunk, int(short.sum()), np.flatnonzero(turned)


def _rising(heart: np.ndarray, step: int) -> np.ndarray:
    """The heart lifted 1 mm and tilted a little more at every step, as the diaphragm lifts it."""
    turn = trimesh.transformations.rotation_matrix(0.01 * step, [1.0, 0.3, 0.0])[:3, :3]
    return np.ascontiguousarray(heart @ turn.T + np.array([0.0, 0.0, 0.001 * step]))


def test_every_frame_of_a_rising_heart_is_imprinted_as_the_slow_twin_imprints_it():
    heart, faces = _heart()
    rng = np.random.default_rng(3)
    chosen = rng.choice(len(faces), 300, replace=False)
    phase = rng.uniform(0.0, 2.0 * np.pi, len(chosen))
    # Points from 1.5 mm inside to 14 mm outside the heart, each moving in and out from frame to frame.
    base = np.where(np.arange(len(chosen)) < 200, 0.0005, 0.012)

    def offsets(step: int) -> np.ndarray:
        return base + 0.002 * np.sin(0.7 * step + phase)

    # Held below, giving fully above, and a taper between.
    give = np.clip((heart[:, 2] + 0.03) / 0.02, 0.0, 1.0)
    dent = HeartDent.build(_over_faces(heart, faces, chosen, offsets(0)), np.arange(len(chosen)), heart, faces,
                           give, reach_m=0.02)
    assert len(dent.rows) == len(chosen)
    pressed, listed = [], []
    for step in range(12):
        # The walk starts from the triangles nearest at rest, which the lifted, tilted heart has left.
        now = _rising(heart, step + 5)
        lungs = _over_faces(now, faces, chosen, offsets(step))
        sunk = dent.imprint(lungs, now)
        expected, short, turned = _imprint_twin(lungs, now, faces, give)
        # Most frames skip the points still clear of the heart; none may skip one the heart has reached.
        assert dent.last_pressing == short, f"step {step}"
        np.testing.assert_allclose(sunk, expected, rtol=0, atol=1e-12, err_msg=f"step {step}")
        assert dent.last_faces.tolist() == turned.tolist(), f"step {step}"
        pressed.append(short)
        listed.append(len(turned))
    assert min(pressed) > 20 and max(pressed) > min(pressed), pressed
    assert min(listed) > 0, listed


def test_an_imprint_takes_the_pressing_points_out_of_the_heart_and_never_moves_the_held_part():
    heart, faces = _heart()
    rng = np.random.default_rng(5)
    top = np.flatnonzero(heart[:, 2] > 0.04)
    # A patch of points pressed 1-5 mm into the heart's top, and the bottom half held (it rides the diaphragm).
    outward = heart[top] / np.linalg.norm(heart[top], axis=1, keepdims=True)
    lungs = np.ascontiguousarray(heart[top] - outward * rng.uniform(0.001, 0.005, (len(top), 1)))
    movable = heart[:, 2] > 0.0
    dent = HeartDent.build(lungs, np.arange(len(lungs)), heart, faces, movable.astype(float), reach_m=0.02)
    sunk = dent.imprint(lungs, heart)
    assert dent.last_pressing == len(lungs)
    assert 0.005 < dent.last_depth_m <= MAX_DENT_M
    assert (sunk[~movable] == heart[~movable]).all()
    assert (winding_numbers(lungs, sunk, faces) < 0.5).all(), "a pressing point is still inside the heart"
    # The imprint sinks the heart inward, never outward.
    assert (np.einsum("ij,ij->i", sunk - heart, heart) <= 1e-12).all()


def test_a_heart_every_point_clears_is_handed_back_untouched():
    heart, faces = _heart()
    lungs = np.ascontiguousarray(heart[::7] * 1.3)
    dent = HeartDent.build(lungs, np.arange(len(lungs)), heart, faces, np.ones(len(heart)), reach_m=0.05)
    before = heart.copy()
    assert dent.imprint(lungs, heart) is heart
    assert dent.last_pressing == 0 and dent.last_depth_m == 0.0
    assert (heart == before).all()


def test_points_beyond_the_reach_are_not_tracked():
    heart, faces = _heart()
    lungs = np.ascontiguousarray(np.vstack([heart[:50] * 1.1, heart[:50] * 3.0]))
    dent = HeartDent.build(lungs, np.arange(len(lungs)), heart, faces, np.ones(len(heart)), reach_m=0.02)
    assert dent.rows.tolist() == list(range(50))


def test_bad_input_is_refused_by_name():
    heart, faces = _heart()
    lungs = np.ascontiguousarray(heart[::5] * 0.9)
    every = np.arange(len(lungs))
    give = np.ones(len(heart))
    with pytest.raises(ValueError, match=r"pressing_rest: expected finite points of shape \(N, 3\)"):
        HeartDent.build(lungs[:, :2], every, heart, faces, give, 0.01)
    with pytest.raises(ValueError, match=r"heart_faces: expected \(F > 0, 3\) corner ids"):
        HeartDent.build(lungs, every, heart, faces + len(heart), give, 0.01)
    with pytest.raises(ValueError, match=r"rows: ids of pressing points must lie in 0\.\."):
        HeartDent.build(lungs, every + 1, heart, faces, give, 0.01)
    with pytest.raises(ValueError, match=r"give: expected \(\d+,\) shares in \[0, 1\]"):
        HeartDent.build(lungs, every, heart, faces, give[1:], 0.01)
    with pytest.raises(ValueError, match=r"give: expected \(\d+,\) shares in \[0, 1\]"):
        HeartDent.build(lungs, every, heart, faces, give * 2.0, 0.01)
    with pytest.raises(ValueError, match="reach_m: expected a distance > 0"):
        HeartDent.build(lungs, every, heart, faces, give, 0.0)
    dent = HeartDent.build(lungs, every, heart, faces, give, 0.01)
    with pytest.raises(ValueError, match="pressing: expected a C-contiguous float64"):
        dent.imprint(lungs.astype(np.float32), heart)
    with pytest.raises(ValueError, match="heart_positions: expected a C-contiguous float64"):
        dent.imprint(lungs, heart[:, :2].copy())
    with pytest.raises(ValueError, match=r"pressing: expected more than \d+ rows"):
        dent.imprint(lungs[:3].copy(), heart)
    with pytest.raises(ValueError, match=r"heart_positions: expected \d+ rows"):
        dent.imprint(lungs, heart[:-1].copy())
    for below in (-1, len(lungs) + 1, 2.5):
        with pytest.raises(ValueError, match=rf"below: expected None or a row id in 0\.\.{len(lungs)}, got"):
            dent.imprint(lungs, heart, below)


def test_rows_left_out_are_not_tested_and_are_walked_afresh_when_brought_back():
    heart, faces = _heart()
    rng = np.random.default_rng(9)
    chosen = rng.choice(len(faces), 60, replace=False)
    points = _over_faces(heart, faces, chosen, np.full(len(chosen), 0.003))
    give = np.ones(len(heart))
    dent = HeartDent.build(points, np.arange(len(chosen)), heart, faces, give, reach_m=0.02)
    assert dent.imprint(points, heart) is heart
    # The heart swells past the points while the last 30 are left out, then holds still: only a fresh walk
    # of those finds them inside, for neither they nor the heart move between the last two calls.
    swollen = np.ascontiguousarray(heart * 1.1)
    dent.imprint(points, swollen, below=30)
    first, first_short, _ = _imprint_twin(points[:30], swollen, faces, give)
    assert dent.last_pressing == first_short > 0
    sunk = dent.imprint(points, swollen)
    expected, short, _ = _imprint_twin(points, swollen, faces, give)
    assert dent.last_pressing == short > first_short
    np.testing.assert_allclose(sunk, expected, rtol=0, atol=1e-12)
