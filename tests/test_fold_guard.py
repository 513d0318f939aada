"""The fold guard: its kernel against the numpy fold test, and the mending of a fold as it happens."""

import numpy as np
import pytest
import trimesh

from anatomy import fold_guard
from anatomy.fold_guard import ESCALATED_CAP_FACTOR, MEND_COS, FoldGuard, watched_faces
from anatomy.geometry.meshing import vertex_neighbours
from anatomy.triangulation_fit import facing


def _sphere():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    return np.ascontiguousarray(sphere.vertices, dtype=float), np.asarray(sphere.faces, dtype=np.int64)


def _ring(faces: np.ndarray, vertex: int) -> np.ndarray:
    ring = np.unique(faces[(faces == vertex).any(axis=1)])
    return ring[ring != vertex]


def _dragged(rest: np.ndarray, faces: np.ndarray, vertex: int, turn: np.ndarray | None = None) -> np.ndarray:
    """``rest`` turned by ``turn``, with ``vertex`` dragged along the surface past a neighbour: the faces on
    it turn over (as in tests/test_triangulation_fit.py)."""
    pose = rest @ (np.eye(3) if turn is None else turn).T
    ring = _ring(faces, vertex)
    pose[vertex] = pose[ring[0]] + 0.5 * (pose[ring[0]] - pose[ring].mean(axis=0))
    return np.ascontiguousarray(pose)


def _guard(rest, faces, watch=None, movable=None, cap_m=None) -> FoldGuard:
    count = len(rest)
    return FoldGuard.build(rest, faces, np.arange(len(faces)) if watch is None else watch,
                           np.ones(count, bool) if movable is None else movable,
                           np.full(count, np.inf) if cap_m is None else cap_m)


def test_the_kernel_finds_the_faces_the_numpy_fold_test_finds():
    rest, faces = _sphere()
    rng = np.random.default_rng(3)
    every = np.arange(len(faces))
    for k, min_cos in enumerate((0.0, 0.0, 0.3, 0.6)):
        turn = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        pose = _dragged(rest, faces, 17 * k + 5, turn) * (1.0 + 0.1 * k)
        pose += 0.005 * rng.standard_normal(pose.shape)
        # A fresh guard starts every face's rotation tracker from the identity, the hardest start.
        found = _guard(rest, faces).turned(np.ascontiguousarray(pose), every, min_cos)
        expected = np.flatnonzero(facing(rest, pose, faces) <= min_cos)
        assert len(expected) > 0
        assert found.tolist() == expected.tolist()


def test_a_dragged_corner_is_smoothed_back_and_nothing_else_moves():
    rest, faces = _sphere()
    pose = _dragged(rest, faces, 40)
    assert (facing(rest, pose, faces) <= 0).any()
    guard = _guard(rest, faces)
    mended = pose.copy()
    guard.mend(mended)
    assert guard.last_mended > 0 and guard.last_unmended == 0
    assert (facing(rest, mended, faces) > MEND_COS).all()
    # Only the folded faces' corners and one ring around them move.
    moved = np.flatnonzero(np.linalg.norm(mended - pose, axis=1) > 0)
    near = np.unique(np.concatenate([_ring(faces, v) for v in np.unique(faces[(faces == 40).any(axis=1)])]))
    assert 40 in moved
    assert set(moved.tolist()) <= set(near.tolist())


def test_anchored_corners_stay_and_held_ones_move_at_most_the_cap():
    rest, faces = _sphere()
    pose = _dragged(rest, faces, 40)
    ring = _ring(faces, 40)
    movable = np.ones(len(rest), bool)
    movable[ring[:2]] = False
    cap = np.full(len(rest), np.inf)
    cap[ring[2:]] = 0.01
    guard = _guard(rest, faces, movable=movable, cap_m=cap)
    mended = pose.copy()
    guard.mend(mended)
    assert guard.last_unmended == 0
    assert (mended[ring[:2]] == pose[ring[:2]]).all()
    assert np.linalg.norm(mended[ring[2:]] - pose[ring[2:]], axis=1).max() <= 0.01 + 1e-12
    assert np.linalg.norm(mended[40] - pose[40]) > 0.01


def test_an_unfolded_pose_is_left_exactly_as_it_is():
    rest, faces = _sphere()
    bent = np.ascontiguousarray(rest * np.array([1.3, 0.8, 1.0]) + 0.2 * rest[:, :1] ** 2)
    assert not (facing(rest, bent, faces) <= MEND_COS).any()
    guard = _guard(rest, faces)
    kept = bent.copy()
    guard.mend(kept)
    assert (kept == bent).all()
    assert (guard.last_mended, guard.last_unmended) == (0, 0)


def test_a_fold_outside_the_watched_faces_is_not_touched():
    rest, faces = _sphere()
    pose = _dragged(rest, faces, 40)
    far = np.flatnonzero(~np.isin(faces, np.unique(faces[(faces == 40).any(axis=1)])).any(axis=1))
    far = far[np.linalg.norm(rest[faces[far]].mean(axis=1) - rest[40], axis=1) > 1.0]
    guard = _guard(rest, faces, watch=far)
    kept = pose.copy()
    guard.mend(kept)
    assert (kept == pose).all()


def test_faces_watched_for_one_mend_are_mended_then_and_only_then():
    rest, faces = _sphere()
    pose = _dragged(rest, faces, 40)
    around = np.flatnonzero((faces == 40).any(axis=1))
    guard = _guard(rest, faces, watch=np.zeros(0, dtype=np.int64))
    mended = pose.copy()
    guard.mend(mended, also=around)
    assert guard.last_mended > 0 and guard.last_unmended == 0
    assert (facing(rest, mended, faces) > MEND_COS).all()
    again = pose.copy()
    guard.mend(again)
    assert guard.last_mended == 0 and (again == pose).all()
    for bad in ([len(faces)], [3, -1]):
        untouched = pose.copy()
        with pytest.raises(ValueError, match=r"also: face ids must lie in 0\.\.1279"):
            guard.mend(untouched, also=np.array(bad))
        assert (untouched == pose).all()


def test_the_watch_list_is_the_faces_near_turning_and_rings_around_them():
    rest, faces = _sphere()
    pose = _dragged(rest, faces, 40)
    close = np.flatnonzero(facing(rest, pose, faces) < 0.5)
    assert watched_faces(rest, faces, np.stack([rest, pose]), rings=0).tolist() == close.tolist()
    once = watched_faces(rest, faces, pose[None], rings=1)
    corners = np.unique(faces[close])
    assert once.tolist() == np.flatnonzero(np.isin(faces, corners).any(axis=1)).tolist()
    assert len(watched_faces(rest, faces, rest[None])) == 0


def test_mending_that_cannot_cure_a_fold_never_leaves_the_pose_worse():
    rest, faces = _sphere()
    pose = _dragged(rest, faces, 40)
    before = int((facing(rest, pose, faces) <= MEND_COS).sum())
    # Only the dragged corner's far neighbours may move, by a hair: no round can cure the fold.
    movable = np.zeros(len(rest), bool)
    movable[_ring(faces, 40)] = True
    guard = _guard(rest, faces, movable=movable, cap_m=np.full(len(rest), 1e-4))
    kept = pose.copy()
    guard.mend(kept)
    assert guard.last_mended == before and 0 < guard.last_unmended <= before
    assert int((facing(rest, kept, faces) <= MEND_COS).sum()) == guard.last_unmended
    assert np.linalg.norm(kept - pose, axis=1).max() <= ESCALATED_CAP_FACTOR * 1e-4 + 1e-12


def test_a_fold_the_first_smoothing_cannot_mend_is_mended_wider_within_the_larger_caps(monkeypatch):
    rest, faces = _sphere()
    pose = _dragged(rest, faces, 40)
    # Every corner may move 0.03 (a fifth of an edge): too little for the first smoothing.
    cap = np.full(len(rest), 0.03)
    monkeypatch.setattr(fold_guard, "ESCALATED_CAP_FACTOR", 1.0)
    guard = _guard(rest, faces, cap_m=cap)
    kept = pose.copy()
    guard.mend(kept)
    assert guard.last_mended == 2 and guard.last_unmended == 2
    assert (kept == pose).all()
    monkeypatch.undo()
    guard = _guard(rest, faces, cap_m=cap)
    mended = pose.copy()
    guard.mend(mended)
    assert (guard.last_mended, guard.last_unmended) == (2, 0)
    assert (facing(rest, mended, faces) > MEND_COS).all()
    assert np.linalg.norm(mended - pose, axis=1).max() <= ESCALATED_CAP_FACTOR * 0.03 + 1e-12


def test_the_ring_kernel_grows_the_rings_numpy_grows_edge_by_edge():
    rest, faces = _sphere()
    start, neighbours = vertex_neighbours(len(rest), faces)
    owners = np.repeat(np.arange(len(rest)), np.diff(start))
    rng = np.random.default_rng(5)
    for rings in range(4):
        seeds = faces[rng.choice(len(faces), 3, replace=False)].ravel()
        expected = np.zeros(len(rest), dtype=bool)
        expected[seeds] = True
        for _ in range(rings):
            expected[neighbours[expected[owners]]] = True
        grown = fold_guard._ringed(seeds, start, neighbours, rings, len(rest))
        assert grown.tolist() == expected.tolist()
        distinct = len(np.unique(seeds))
        assert (grown.sum() == distinct) if rings == 0 else (grown.sum() > distinct)


def test_a_smoothing_round_tests_again_only_the_faces_its_moves_reach(monkeypatch):
    rest, faces = _sphere()
    pose = _dragged(rest, faces, 40)
    # A second fold on the far side, which the round below does not reach.
    far_vertex = int(np.argmin(rest @ rest[40]))
    ring = _ring(faces, far_vertex)
    pose[far_vertex] = pose[ring[0]] + 0.5 * (pose[ring[0]] - pose[ring].mean(axis=0))
    every = np.arange(len(faces))
    guard = _guard(rest, faces)
    bad = guard.turned(pose, every, MEND_COS)
    far_fold = np.flatnonzero((faces == far_vertex).any(axis=1))
    assert np.isin(far_fold, bad).any() and np.isin(np.flatnonzero((faces == 40).any(axis=1)), bad).any()
    # The round puts the first dragged corner back among its neighbours.
    pose[40] = pose[_ring(faces, 40)].mean(axis=0)
    tested = []
    full_test = guard.turned
    monkeypatch.setattr(guard, "turned", lambda p, which=None, min_cos=0.0: tested.append(which.copy())
                        or full_test(p, which, min_cos))
    verdict = guard._retested(pose, every, np.array([40]), bad)
    assert verdict.tolist() == _guard(rest, faces).turned(pose, every, MEND_COS).tolist()
    assert set(verdict.tolist()) == set(bad.tolist()) & set(far_fold.tolist())
    # The faces whose test reads a moved corner: those on it or on one of its neighbours.
    reached = np.append(_ring(faces, 40), 40)
    assert len(tested) == 1
    assert tested[0].tolist() == np.flatnonzero(np.isin(faces, reached).any(axis=1)).tolist()


def test_bad_input_is_refused_by_name():
    rest, faces = _sphere()
    count = len(rest)
    yes, cap = np.ones(count, bool), np.full(count, 0.001)
    with pytest.raises(ValueError, match="rest and faces: expected"):
        FoldGuard.build(rest[:, :2], faces, [0], yes, cap)
    with pytest.raises(ValueError, match=r"faces: corner ids must lie in 0\.\."):
        FoldGuard.build(rest, faces + count, [0], yes, cap)
    with pytest.raises(ValueError, match=r"watch: face ids must lie in 0\.\."):
        FoldGuard.build(rest, faces, [len(faces)], yes, cap)
    with pytest.raises(ValueError, match=r"movable: expected \(642,\) booleans"):
        FoldGuard.build(rest, faces, [0], yes[:-1], cap)
    with pytest.raises(ValueError, match=r"cap_m: expected \(642,\) distances >= 0 \(inf for no cap\)"):
        FoldGuard.build(rest, faces, [0], yes, -cap)
    with pytest.raises(ValueError, match=r"cap_m: expected \(642,\) distances"):
        FoldGuard.build(rest, faces, [0], yes, cap[:-1])
    guard = FoldGuard.build(rest, faces, [0], yes, cap)
    with pytest.raises(ValueError, match=r"positions: expected a C-contiguous float64 array of shape \(642, 3\)"):
        guard.mend(rest[:, :2].copy())
    with pytest.raises(ValueError, match="positions: expected a C-contiguous float64"):
        guard.turned(rest.astype(np.float32))
