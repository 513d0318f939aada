"""External meshes through a TOML manifest: loading, frame conversion, label transfer, and the
errors a user can make, each of which must name the manifest file and the offending key."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from anatomy.geometry import build_geometry
from anatomy.manifest import AXIS_PRESETS, ManifestError, _resolve, load_geometry

FIXTURES = Path(__file__).parent / "data" / "manifests" / "basic"
LPS_OFFSET = np.array([0.0, 0.0, -1.36])


@pytest.fixture(scope="module")
def procedural():
    return build_geometry("male")


@pytest.fixture(scope="module")
def loaded():
    return load_geometry(FIXTURES / "manifest.toml")


def write_manifest(folder: Path, body: str) -> Path:
    path = folder / "manifest.toml"
    path.write_text(body)
    return path


def icosphere_file(folder: Path, name: str, centre_m=(0.0, 0.05, -0.13), radius_m=0.03) -> Path:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=radius_m)
    mesh.vertices += np.asarray(centre_m)
    path = folder / name
    mesh.export(path)
    return path


# ----------------------------------------------------------------------------- loading


def test_listed_organs_are_replaced_and_the_rest_stay_procedural(loaded, procedural):
    assert list(loaded) == list(procedural)
    for organ_id in ("heart", "trachea", "rib_L12"):
        assert loaded[organ_id] is not procedural[organ_id]
        assert loaded[organ_id].n_vertices != procedural[organ_id].n_vertices
    for organ_id in ("rib_L11", "lung_L", "diaphragm"):
        assert loaded[organ_id] is procedural[organ_id]


def test_identity_is_kept_and_attribution_combined(loaded, procedural):
    heart = loaded["heart"]
    for field in ("name", "group", "ta98", "fma", "tissue"):
        assert getattr(heart, field) == getattr(procedural["heart"], field)
    assert heart.attribution == "ribcage test fixtures (CC0) icosphere stand-in"
    assert loaded["trachea"].attribution == "ribcage test fixtures (CC0)"
    assert loaded["rib_L12"].color == (200, 190, 170) and heart.color == procedural["heart"].color


def test_lps_millimetres_become_ras_metres(loaded, procedural):
    raw = trimesh.load(FIXTURES / "heart.obj", force="mesh", process=True)
    expected = (raw.vertices * 0.001) @ AXIS_PRESETS["LPS"].T + LPS_OFFSET
    np.testing.assert_allclose(np.sort(loaded["heart"].vertices, axis=0), np.sort(expected, axis=0), atol=1e-9)
    # The stand-in was made around the procedural heart: the round trip lands it there.
    np.testing.assert_allclose(loaded["heart"].vertices.mean(axis=0), procedural["heart"].vertices.mean(axis=0),
                               atol=2e-3)


def test_external_meshes_are_checked_for_closure(loaded):
    for organ_id in ("heart", "trachea", "rib_L12"):
        organ = loaded[organ_id]
        mesh = trimesh.Trimesh(organ.vertices, organ.faces, process=False)
        assert organ.closed == (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)
        assert organ.closed, organ_id


def test_landmarks_are_kept_only_near_the_new_surface(loaded, procedural):
    rib = loaded["rib_L12"]
    assert {"head", "distal_end"} <= set(rib.landmarks)
    np.testing.assert_array_equal(rib.landmarks["head"], procedural["rib_L12"].landmarks["head"])
    # The trachea stand-in is a plain cylinder: its hilum landmarks are far from it and dropped.
    assert "hilum_L" not in loaded["trachea"].landmarks
    assert "carina" in loaded["trachea"].landmarks


def test_vertex_sets_and_attachments_are_transferred_by_proximity(loaded):
    heart = loaded["heart"]
    assert "on_tendon" in heart.vertex_sets and "diaphragm" in heart.attachments
    bottom = heart.vertices[heart.vertex_sets["on_tendon"]][:, 2].mean()
    assert bottom < heart.vertices[:, 2].mean()
    rib = loaded["rib_L12"]
    assert "inner" in rib.vertex_sets


def test_scale_applies_to_external_meshes_too():
    small = load_geometry(FIXTURES / "manifest.toml", scale=0.8)
    normal = load_geometry(FIXTURES / "manifest.toml")
    np.testing.assert_allclose(small["heart"].vertices, 0.8 * normal["heart"].vertices, rtol=1e-12)


def test_axis_presets_and_explicit_matrices(tmp_path, procedural):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    centre_ras = procedural["heart"].vertices.mean(axis=0)
    # glTF: x = model's left, y = up, z = anterior.
    gltf_centre = np.array([-centre_ras[0], centre_ras[2], centre_ras[1]])
    (sphere.copy().apply_translation(gltf_centre)).export(tmp_path / "heart.glb")
    path = write_manifest(tmp_path, '[manifest]\naxes = "glTF"\n[organs.heart]\nfile = "heart.glb"\n')
    np.testing.assert_allclose(load_geometry(path)["heart"].vertices.mean(axis=0), centre_ras, atol=1e-6)
    # A mirroring matrix flips the winding; the loader turns it back so normals stay outward.
    (sphere.copy().apply_translation(centre_ras * [-1, 1, 1])).export(tmp_path / "mirror.stl")
    path = write_manifest(tmp_path, '[organs.heart]\nfile = "mirror.stl"\naxes = [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]\n')
    heart = load_geometry(path)["heart"]
    assert heart.closed and trimesh.Trimesh(heart.vertices, heart.faces).volume > 0
    np.testing.assert_allclose(heart.vertices.mean(axis=0), centre_ras, atol=1e-6)


def test_an_external_lung_gets_its_sets_and_lobes_recomputed(tmp_path, procedural):
    lung = procedural["lung_R"]
    centre = lung.vertices.mean(axis=0)
    shrunk = centre + 0.99 * (lung.vertices - centre)          # not the procedural mesh any more
    trimesh.Trimesh(shrunk, lung.faces, process=False).export(tmp_path / "lung.ply")
    path = write_manifest(tmp_path, '[organs.lung_R]\nfile = "lung.ply"\nattribution = "test"\n')
    external = load_geometry(path)["lung_R"]
    assert external.closed
    assert external.face_region_names == ("lung_R_upper", "lung_R_middle", "lung_R_lower")
    assert set(np.unique(external.face_regions)) == {0, 1, 2}
    for name in ("costal", "diaphragmatic", "mediastinal", "hilum", "apex"):
        assert len(external.vertex_sets[name]) > 10, name
    agreement = np.isin(external.vertex_sets["costal"], lung.vertex_sets["costal"]).mean()
    assert agreement > 0.8


# ----------------------------------------------------------------------------- errors


def expect_error(path: Path, *fragments: str):
    with pytest.raises(ManifestError) as caught:
        load_geometry(path)
    message = str(caught.value)
    assert str(path) in message or path.name in message, message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_missing_manifest(tmp_path):
    expect_error(tmp_path / "nowhere.toml", "not found")


def test_malformed_toml(tmp_path):
    expect_error(write_manifest(tmp_path, "[organs.heart\nfile = 1"), "not valid TOML")


def test_missing_mesh_file(tmp_path):
    expect_error(write_manifest(tmp_path, '[organs.heart]\nfile = "heart.obj"\n'), "organs.heart", "not found")


def test_unknown_organ_id_suggests_the_closest(tmp_path):
    icosphere_file(tmp_path, "lung.obj")
    message = expect_error(write_manifest(tmp_path, '[organs.lung_left]\nfile = "lung.obj"\n'), "lung_left",
                           "did you mean")
    assert "'lung_L'" in message


@pytest.mark.parametrize(("body", "fragments"), [
    ('[organs.heart]\nfile = "h.obj"\nunit = "mm"\n', ("organs.heart", "'unit'", "did you mean 'units'")),
    ('[manifest]\nattributions = "x"\n[organs.heart]\nfile = "h.obj"\n', ("[manifest]", "'attributions'")),
    ('[organ.heart]\nfile = "h.obj"\n', ("top-level", "'organ'")),
    ('[organs.heart]\npath = "h.obj"\n', ("organs.heart", "'path'")),
])
def test_unknown_keys(tmp_path, body, fragments):
    icosphere_file(tmp_path, "h.obj")
    expect_error(write_manifest(tmp_path, body), *fragments)


def test_missing_file_key(tmp_path):
    expect_error(write_manifest(tmp_path, '[organs.heart]\nunits = "mm"\n'), "organs.heart", "'file'")


@pytest.mark.parametrize(("setting", "fragment"), [
    ('units = "inch"', "units='inch'"),
    ('axes = "XYZ"', "axes='XYZ'"),
    ("axes = [[1, 0], [0, 1]]", "3x3"),
    ("axes = [[1, 0, 0], [0, 1, 0], [0, 0, 0]]", "singular"),
    ("offset = [0, 0]", "offset"),
])
def test_bad_units_axes_and_offsets(tmp_path, setting, fragment):
    icosphere_file(tmp_path, "h.obj")
    expect_error(write_manifest(tmp_path, f'[organs.heart]\nfile = "h.obj"\n{setting}\n'), "organs.heart", fragment)


@pytest.mark.parametrize("name", ["../outside.obj", "sub/../../outside.obj"])
def test_paths_may_not_leave_the_manifest_folder(tmp_path, name):
    folder = tmp_path / "pack"
    folder.mkdir()
    icosphere_file(tmp_path, "outside.obj")
    expect_error(write_manifest(folder, f'[organs.heart]\nfile = "{name}"\n'), "organs.heart", "inside the manifest")


def test_absolute_paths_are_refused(tmp_path):
    target = icosphere_file(tmp_path, "h.obj")
    expect_error(write_manifest(tmp_path, f'[organs.heart]\nfile = "{target}"\n'), "organs.heart", "absolute")


def test_unsupported_format(tmp_path):
    (tmp_path / "h.xyz").write_text("0 0 0\n")
    expect_error(write_manifest(tmp_path, '[organs.heart]\nfile = "h.xyz"\n'), "organs.heart", "unsupported format")


def test_non_finite_vertices(tmp_path):
    (tmp_path / "h.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 nan\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    expect_error(write_manifest(tmp_path, '[organs.heart]\nfile = "h.obj"\n'), "organs.heart", "non-finite")


@pytest.mark.parametrize(("content", "fragment"), [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "at least 4"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n", "no faces"),
    ("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n", "zero surface area"),
])
def test_degenerate_meshes(tmp_path, content, fragment):
    (tmp_path / "h.obj").write_text(content)
    expect_error(write_manifest(tmp_path, '[organs.heart]\nfile = "h.obj"\nunits = "m"\n'), "organs.heart",
                 fragment)


def test_deformable_organs_must_be_watertight(tmp_path):
    open_sheet = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    open_sheet.update_faces(np.arange(len(open_sheet.faces)) > 5)     # punch a hole
    open_sheet.export(tmp_path / "lung.obj")
    expect_error(write_manifest(tmp_path, '[organs.lung_L]\nfile = "lung.obj"\n'), "organs.lung_L", "watertight",
                 "boundary edges")
    # A rigid organ may be open: it is loaded with closed=False.
    path = write_manifest(tmp_path, '[organs.heart]\nfile = "lung.obj"\n')
    assert not load_geometry(path)["heart"].closed


def test_error_is_a_value_error():
    assert issubclass(ManifestError, ValueError)


@pytest.mark.parametrize("name", ["../../etc/passwd", "../../etc/passwd.obj", "sub/../../../etc/passwd.obj"])
def test_a_path_to_system_files_is_refused_naming_the_manifest_and_field(tmp_path, name):
    message = expect_error(write_manifest(tmp_path, f'[organs.heart]\nfile = "{name}"\n'), str(tmp_path),
                           "[organs.heart]", f"file {name!r}", "inside the manifest")
    assert "mesh file not found" not in message  # refused for where it points, before looking


def test_an_absolute_path_outside_the_folder_is_refused(tmp_path):
    folder = tmp_path / "pack"
    folder.mkdir()
    outside = icosphere_file(tmp_path, "outside.obj")
    expect_error(write_manifest(folder, f'[organs.heart]\nfile = "{outside}"\n'), "[organs.heart]", "absolute")


@pytest.mark.parametrize("link_target", ["file", "folder"])
def test_a_symlink_inside_the_folder_may_not_lead_out_of_it(tmp_path, link_target):
    folder = tmp_path / "pack"
    folder.mkdir()
    outside = icosphere_file(tmp_path, "outside.obj")
    if link_target == "file":
        (folder / "heart.obj").symlink_to(outside)
        name = "heart.obj"
    else:
        (folder / "meshes").symlink_to(tmp_path, target_is_directory=True)
        name = "meshes/outside.obj"
    expect_error(write_manifest(folder, f'[organs.heart]\nfile = "{name}"\n'), "[organs.heart]",
                 "resolves outside the manifest's folder")


def test_a_symlink_that_stays_inside_the_folder_is_followed(tmp_path):
    icosphere_file(tmp_path, "real.obj")
    (tmp_path / "heart.obj").symlink_to(tmp_path / "real.obj")
    organs = load_geometry(write_manifest(tmp_path, '[organs.heart]\nfile = "heart.obj"\n'))
    assert organs["heart"].n_vertices == 162


@pytest.mark.parametrize(("name", "fragment"), [
    ("heart\\u0000.obj", "not a usable path"),            # TOML escapes a NUL byte into the string
    ("x" * 300 + ".obj", "not a usable path"),            # longer than a file name may be
    ("loop.obj", "not a usable path"),                    # a symlink to itself
])
def test_paths_the_operating_system_rejects_are_manifest_errors(tmp_path, name, fragment):
    (tmp_path / "loop.obj").symlink_to(tmp_path / "loop.obj")
    expect_error(write_manifest(tmp_path, f'[organs.heart]\nfile = "{name}"\n'), "[organs.heart]", fragment)


# Path pieces a hostile or careless manifest might combine.
_PIECES = st.sampled_from(["..", ".", "", "heart.obj", "sub", "out", "link", "loop.obj", "~", "C:", "a\\..",
                           "heart.OBJ", "x.stl", "\x00", "%2e%2e", "é", " ", "x" * 120])


@settings(max_examples=200, deadline=None, derandomize=os.environ.get("CI") == "true",
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pieces=st.lists(_PIECES, min_size=1, max_size=6), absolute=st.booleans())
def test_any_file_name_resolves_inside_the_folder_or_is_a_manifest_error(tmp_path, pieces, absolute):
    folder = tmp_path / "pack"
    if not folder.exists():
        (folder / "sub").mkdir(parents=True)
        (tmp_path / "out").mkdir()
        (folder / "heart.obj").write_text("v 0 0 0\n")
        (folder / "sub" / "heart.obj").write_text("v 0 0 0\n")
        (tmp_path / "out" / "heart.obj").write_text("v 0 0 0\n")
        (folder / "link").symlink_to(tmp_path / "out", target_is_directory=True)
        (folder / "out").symlink_to(tmp_path / "out", target_is_directory=True)
        (folder / "loop.obj").symlink_to(folder / "loop.obj")
    name = ("/" if absolute else "") + "/".join(pieces)
    manifest = folder / "manifest.toml"
    try:
        resolved = _resolve(manifest, name, str(manifest), "organs.heart")
    except ManifestError as error:
        assert str(error).startswith(f"{manifest}: [organs.heart] "), str(error)
        return
    # Accepted: an existing mesh file really inside the folder, symlinks followed.
    real_folder = folder.resolve()
    assert real_folder in resolved.parents and resolved.is_file(), (name, resolved)
    assert (tmp_path / "out").resolve() not in resolved.parents
