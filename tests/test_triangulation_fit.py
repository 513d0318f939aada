"""The lungs' triangulation fitted to their motion: the fold test, the flips, their cache."""

import numpy as np
import pytest
import trimesh

from anatomy import triangulation_fit
from anatomy.triangulation_fit import (
    EdgeFlip,
    apply_flips,
    cached_fit,
    facing,
    fit_flips,
    mesh_key,
    read_shipped_flips,
    store_fit,
    turned_over,
    write_shipped_flips,
)
from tests.test_thorax import inverted_faces


def _grid(n: int = 4):
    """A flat n x n grid of unit squares in z = 0, each split by the diagonal from its lower right to its
    upper left, with upward normals."""
    points = np.array([(x, y, 0.0) for y in range(n + 1) for x in range(n + 1)], dtype=float)
    faces = []
    for y in range(n):
        for x in range(n):
            a, b, c, d = y * (n + 1) + x, y * (n + 1) + x + 1, (y + 1) * (n + 1) + x + 1, (y + 1) * (n + 1) + x
            faces += [(a, b, d), (b, c, d)]
    return points, np.array(faces)


def test_the_fold_test_is_the_one_the_thorax_tests_use():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    rest = np.asarray(sphere.vertices)
    faces = np.asarray(sphere.faces)
    rng = np.random.default_rng(7)
    poses = []
    for k in range(4):
        turn = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        pose = rest @ turn.T * (1.0 + 0.2 * k) + 0.01 * rng.standard_normal(rest.shape)
        # One vertex dragged along the surface past a neighbour, out of the ring around it: faces on it turn
        # over (a dent straight in would only tilt them).
        pushed = k * 40
        ring = np.unique(faces[(faces == pushed).any(axis=1)])
        ring = ring[ring != pushed]
        pose[pushed] = pose[ring[0]] + 0.5 * (pose[ring[0]] - pose[ring].mean(axis=0))
        poses.append(pose)
    poses = np.stack(poses)
    over = turned_over(rest, poses, faces)
    assert over.sum() > 0
    for k, pose in enumerate(poses):
        assert np.flatnonzero(over[k]).tolist() == inverted_faces(rest, pose, faces).tolist()
    some = np.arange(100, 160)
    assert (turned_over(rest, poses, faces, some) == over[:, some]).all()
    assert (turned_over(rest, poses[1], faces) == over[1]).all()
    cosines = facing(rest, poses, faces)
    assert ((cosines <= 0) == over).all()
    assert np.abs(cosines).max() <= 1.0 + 1e-12
    assert np.allclose(facing(rest, rest, faces), 1.0)


def test_a_flip_turns_back_the_triangle_that_a_dragged_corner_turned_over():
    rest, faces = _grid()
    pose = rest.copy()
    # Corner 12 of the square 6-7-12-11 dragged back over its diagonal 7-11: the triangle (7, 12, 11) turns
    # over, while split by the other diagonal (6-12) both halves keep their side.
    pose[12] = (1.2, 1.3, 0.0)
    assert turned_over(rest, pose, faces).sum() > 0
    fitted, flips, before, after = fit_flips(rest, faces, pose[None])
    assert before > 0 and after == 0
    assert flips == [EdgeFlip(11, 7, 12, 6)] or flips == [EdgeFlip(7, 11, 6, 12)]
    assert not turned_over(rest, pose, fitted).any()
    assert (apply_flips(faces, flips) == fitted).all()
    # The flip keeps the mesh's edges manifold and its normals upward.
    mesh = trimesh.Trimesh(rest, fitted, process=False)
    assert len(mesh.edges_unique) == len(trimesh.Trimesh(rest, faces, process=False).edges_unique)
    assert (mesh.face_normals[:, 2] > 0).all()


def test_a_flip_never_crosses_a_region_border():
    rest, faces = _grid()
    pose = rest.copy()
    pose[12] = (1.2, 1.3, 0.0)
    quad = [f for f, face in enumerate(faces.tolist()) if 7 in face and 11 in face]
    regions = np.zeros(len(faces), dtype=int)
    regions[quad[0]] = 1  # a fissure along the diagonal 7-11
    fitted, flips, _, _ = fit_flips(rest, faces, pose[None], regions)
    assert EdgeFlip(11, 7, 12, 6) not in flips and EdgeFlip(7, 11, 6, 12) not in flips
    assert (fitted[quad] == faces[quad]).all()


def test_a_flip_that_would_leave_a_sliver_at_rest_is_refused():
    rest, faces = _grid()
    # Corner 12 of the square 6-7-12-11 nearly on the line through 6 and 7: split by the diagonal 6-12, the
    # square would leave the sliver (6, 7, 12).
    rest[12] = (2.9, 1.1, 0.0)
    pose = rest.copy()
    pose[12] = (1.2, 1.3, 0.0)
    _, flips, before, _ = fit_flips(rest, faces, pose[None])
    assert before > 0
    assert all({f.c, f.d} != {6, 12} for f in flips)


def test_nothing_is_flipped_when_nothing_turns_over():
    rest, faces = _grid()
    bent = rest.copy()
    bent[:, 2] = 0.1 * bent[:, 0] ** 2
    fitted, flips, before, after = fit_flips(rest, faces, np.stack([rest, bent]))
    assert (before, after, flips) == (0, 0, [])
    assert (fitted == faces).all()


def test_bad_input_is_refused_by_name():
    rest, faces = _grid()
    with pytest.raises(ValueError, match=r"poses: expected \(K, 25, 3\) like rest"):
        turned_over(rest, np.zeros((2, 24, 3)), faces)
    with pytest.raises(ValueError, match="rest and faces: expected"):
        turned_over(rest[:, :2], rest[:, :2], faces)
    with pytest.raises(ValueError, match="regions: expected one per face"):
        fit_flips(rest, faces, rest[None], np.zeros(3))
    with pytest.raises(ValueError, match="over: expected shape"):
        fit_flips(rest, faces, rest[None], over=np.zeros((2, len(faces)), dtype=bool))
    with pytest.raises(ValueError, match=r"no edge \(0, 24\)"):
        apply_flips(faces, [EdgeFlip(0, 24, 1, 5)])


def test_fitted_flips_and_their_watch_list_are_kept_on_disk_and_a_damaged_file_is_ignored(tmp_path, monkeypatch):
    monkeypatch.setenv("RIBCAGE_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(triangulation_fit, "_memory", {})
    key = triangulation_fit.fit_key([np.arange(6.0)], "test")
    assert key != triangulation_fit.fit_key([np.arange(6.0) + 1], "test")
    assert key != triangulation_fit.fit_key([np.arange(6.0)], "other materials")
    assert cached_fit(key) is None
    flips = [EdgeFlip(1, 2, 3, 4), EdgeFlip(5, 6, 7, 8)]
    store_fit(key, flips, {"lungs": np.array([3, 9, 27]), "heart": np.array([5])})
    monkeypatch.setattr(triangulation_fit, "_memory", {})
    kept, watches = cached_fit(key)
    assert kept == flips
    assert {name: faces.tolist() for name, faces in watches.items()} == {"lungs": [3, 9, 27], "heart": [5]}
    assert all(faces.dtype == np.int64 for faces in watches.values())
    monkeypatch.setattr(triangulation_fit, "_memory", {})
    (tmp_path / f"lung-fit-{key}.npz").write_bytes(b"not a numpy file")
    assert cached_fit(key) is None
    store_fit(key, [], {})
    monkeypatch.setattr(triangulation_fit, "_memory", {})
    assert cached_fit(key) == ([], {})


def test_shipped_flips_are_read_back_only_for_the_meshes_they_were_written_for(tmp_path):
    path = tmp_path / "flips.txt"
    key = mesh_key([np.arange(6.0), np.arange(3)], "settings")
    assert key == mesh_key([np.arange(6.0), np.arange(3)], "settings")
    assert key != mesh_key([np.arange(6.0) + 1e-12, np.arange(3)], "settings")
    assert key != mesh_key([np.arange(6.0), np.arange(3)], "other settings")
    assert read_shipped_flips(path, key) is None
    flips = [EdgeFlip(1, 2, 3, 4), EdgeFlip(50, 60, 70, 80)]
    write_shipped_flips(path, key, flips, "what they are\n\nwhere they came from")
    assert path.read_text().splitlines() == ["# what they are", "#", "# where they came from", f"mesh {key}",
                                             "1 2 3 4", "50 60 70 80"]
    assert read_shipped_flips(path, key) == flips
    assert read_shipped_flips(path, mesh_key([np.arange(7.0)], "settings")) is None
    write_shipped_flips(path, key, [], "none needed")
    assert read_shipped_flips(path, key) == []


@pytest.mark.parametrize(("text", "message"), [
    ("", r"flips\.txt: expected a first line 'mesh <key>' before the flips"),
    ("1 2 3 4\n", r"flips\.txt: expected a first line 'mesh <key>'"),
    ("# note\nmesh KEY\n1 2 3 4\n1 2 three 4\n", r"flips\.txt, line 4: expected four vertex ids 'a b c d', got '1 2 three 4'"),
    ("mesh KEY\n1 2 3\n", r"flips\.txt, line 2: expected four vertex ids"),
    ("mesh KEY\n1 -2 3 4\n", r"flips\.txt, line 2: expected four vertex ids"),
])
def test_a_damaged_shipped_flips_file_is_an_error_naming_it_and_the_line(tmp_path, text, message):
    path = tmp_path / "flips.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        read_shipped_flips(path, "KEY")
