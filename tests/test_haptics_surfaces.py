"""The touchable surface set: concatenation, checked updates, refit vs rebuild, the double buffer."""

from __future__ import annotations

from multiprocessing import shared_memory
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from anatomy.geometry import build_geometry
from anatomy.ids import TISSUES
from server.haptics import SurfaceSet, TouchableMesh, positions_from_frame
from server.haptics.shared import ArrayBlock
from server.haptics.surfaces import SYNC_ACTIVE, SYNC_ATTACHED, SYNC_DONE


def _box(tissue="bone", closed=True, offset=(0.0, 0.0, 0.0)):
    mesh = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    return TouchableMesh(np.asarray(mesh.vertices) + offset, np.asarray(mesh.faces), tissue, closed)


def test_organs_are_concatenated_with_their_organ_tissue_and_sidedness():
    surfaces = SurfaceSet({"a": _box("bone"), "b": _box("lung", closed=False, offset=(0.05, 0.0, 0.0))})
    a = surfaces.arrays
    assert surfaces.organ_ids == ("a", "b") and surfaces.organ_tissue == ("bone", "lung")
    assert surfaces.n_vertices == 16 and surfaces.n_faces == 24
    np.testing.assert_array_equal(a["face_organ"], [0] * 12 + [1] * 12)
    np.testing.assert_array_equal(a["face_tissue"], [TISSUES.index("bone")] * 12 + [TISSUES.index("lung")] * 12)
    np.testing.assert_array_equal(a["two_sided"], [0] * 12 + [1] * 12)
    assert a["faces"][12:].min() == 8  # the second organ's faces index its own vertices
    np.testing.assert_allclose(surfaces.positions("b"), _box(offset=(0.05, 0.0, 0.0)).vertices)
    np.testing.assert_array_equal(surfaces.organ_faces("b"), np.arange(12, 24))


def test_the_real_thorax_fits(tmp_path):
    organs = build_geometry()
    surfaces = SurfaceSet(organs)
    assert surfaces.n_faces == sum(o.n_faces for o in organs.values())
    intercostal = surfaces.organ_index["intercostal_L05"]
    assert surfaces.arrays["two_sided"][surfaces.arrays["face_organ"] == intercostal].all()


@pytest.mark.parametrize(
    ("meshes", "message"),
    [
        ({}, "meshes is empty"),
        ({"a": object()}, r"meshes\['a'\] must have .vertices, .faces and .tissue"),
        ({"a": TouchableMesh(np.zeros((3, 2)), np.array([[0, 1, 2]]), "bone")},
         r"meshes\['a'\].vertices must have shape \(N, 3\)"),
        ({"a": TouchableMesh(np.zeros((3, 3)), np.array([[0, 1, 3]]), "bone")}, r"faces index outside 0..2"),
        ({"a": TouchableMesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), "skin")}, "tissue 'skin' is not one of"),
        ({"a": TouchableMesh(np.full((3, 3), np.nan), np.array([[0, 1, 2]]), "bone")}, "must be finite floats"),
    ],
)
def test_bad_meshes_are_refused(meshes, message):
    with pytest.raises(ValueError, match=message):
        SurfaceSet(meshes)


def test_updates_are_checked():
    surfaces = SurfaceSet({"a": _box()})
    with pytest.raises(ValueError, match=r"unknown organ 'b'"):
        surfaces.update({"b": np.zeros((8, 3))})
    with pytest.raises(ValueError, match=r"positions\['a'\] must have shape \(8, 3\); shape is \(7, 3\)"):
        surfaces.update({"a": np.zeros((7, 3))})
    with pytest.raises(ValueError, match="non-finite"):
        surfaces.update({"a": np.full((8, 3), np.inf)})


def test_an_update_publishes_the_other_buffer_and_keeps_organs_not_given():
    box_a, box_b = _box(), _box(offset=(0.05, 0.0, 0.0))
    surfaces = SurfaceSet({"a": box_a, "b": box_b})
    sync = surfaces.arrays["sync"]
    assert surfaces.sequence == 1 and sync[SYNC_ACTIVE] == 0
    assert surfaces.update({"a": box_a.vertices + 0.001})
    assert surfaces.sequence == 2 and sync[SYNC_ACTIVE] == 1
    np.testing.assert_allclose(surfaces.positions("a"), box_a.vertices + 0.001)
    np.testing.assert_allclose(surfaces.positions("b"), box_b.vertices)
    # The previous snapshot is untouched: the loop may still be reading it.
    np.testing.assert_allclose(surfaces.arrays["vertices"][0][:8], box_a.vertices)


def test_the_grid_is_refit_for_small_motion_and_rebuilt_beyond_the_margin():
    box = _box()
    still = _box(offset=(0.05, 0.0, 0.0))
    surfaces = SurfaceSet({"a": box, "still": still}, margin_m=0.002)
    grid_of = surfaces.arrays["grid_of"]
    along_x = np.array([1.0, 0.0, 0.0])
    assert surfaces.rebuilds == 2  # one binning per organ
    surfaces.update({"a": box.vertices + 0.0015 * along_x})
    assert surfaces.rebuilds == 2 and (grid_of[0] == grid_of[1]).all()  # both snapshots share the binnings
    surfaces.update({"a": box.vertices + 0.0025 * along_x})
    # Only the organ that moved past the margin is re-binned, into its other slot.
    assert surfaces.rebuilds == 3 and list(grid_of[surfaces.active_buffer]) == [1, 0]
    # Measured from where the organ was last binned, not from its rest pose.
    surfaces.update({"a": box.vertices + 0.0035 * along_x})
    assert surfaces.rebuilds == 3


def test_an_update_waits_for_an_attached_loop_to_leave_the_previous_snapshot():
    box = _box()
    surfaces = SurfaceSet({"a": box})
    sync = surfaces.arrays["sync"]
    sync[SYNC_ATTACHED] = 1
    sync[SYNC_DONE] = 0  # the loop has finished a tick on the active buffer 0
    assert surfaces.update({"a": box.vertices + 0.001})
    # The loop has not ticked on buffer 1 yet, so buffer 0 (which it may still read) must stay as it is.
    assert not surfaces.update({"a": box.vertices + 0.002})
    assert surfaces.skipped == 1 and sync[SYNC_ACTIVE] == 1
    np.testing.assert_allclose(surfaces.arrays["vertices"][0][:8], box.vertices)
    sync[SYNC_DONE] = 1
    assert surfaces.update({"a": box.vertices + 0.002})
    np.testing.assert_allclose(surfaces.positions("a"), box.vertices + 0.002)


def test_shared_surfaces_can_be_attached_by_name_and_are_unlinked_on_close():
    surfaces = SurfaceSet({"a": _box()}, shared=True)
    assert surfaces.shared and surfaces.spec.name
    other = ArrayBlock.attach(surfaces.spec)
    np.testing.assert_array_equal(other["faces"], surfaces.arrays["faces"])
    surfaces.update({"a": _box().vertices + 0.001})
    np.testing.assert_allclose(other["vertices"][1][:8], _box().vertices + 0.001)
    other.close()
    name = surfaces.spec.name
    surfaces.close()
    with pytest.raises(FileNotFoundError):
        shared_memory.SharedMemory(name=name)


def test_private_blocks_cannot_be_attached():
    with pytest.raises(ValueError, match="private"):
        ArrayBlock.attach(SurfaceSet({"a": _box()}).spec)


def test_frame_positions_pose_rigid_organs_and_pass_deformed_ones():
    box, sheet = _box(), _box("muscle", closed=False)
    angle = np.pi / 2
    frame = SimpleNamespace(
        rigid_wxyz=np.array([[np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)]]),
        rigid_position=np.array([[0.1, 0.0, 0.0]]),
        deformed={"sheet": (sheet.vertices + 0.5).astype(np.float32)},
    )
    positions = positions_from_frame(frame, {"box": box, "sheet": sheet}, ("box",))
    rotation = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(positions["box"], box.vertices @ rotation.T + (0.1, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(positions["sheet"], sheet.vertices + 0.5, atol=1e-6)
    assert positions["sheet"].dtype == np.float64
    only = positions_from_frame(frame, {"box": box, "sheet": sheet}, ("box",), organ_ids=["sheet"])
    assert set(only) == {"sheet"}


def test_a_segment_can_be_cast_against_the_surfaces_or_some_organs_only():
    near, far = _box("bone"), _box("lung", offset=(-0.05, 0.0, 0.0))
    surfaces = SurfaceSet({"near": near, "far": far})
    start, end = (0.1, 0.0, 0.0), (-0.1, 0.0, 0.0)
    t, face, organ = surfaces.first_hit(start, end)
    assert organ == "near" and t == pytest.approx(0.09 / 0.2) and surfaces.arrays["face_organ"][face] == 0
    t, _, organ = surfaces.first_hit(start, end, organ_ids=["far"])
    assert organ == "far" and t == pytest.approx(0.14 / 0.2)
    assert surfaces.first_hit((0.1, 0.5, 0.0), (-0.1, 0.5, 0.0)) == (np.inf, -1, None)
    with pytest.raises(ValueError, match=r"start must be a finite point of shape \(3,\)"):
        surfaces.first_hit((0.0, 0.0), end)
    with pytest.raises(ValueError, match="unknown organ 'middle'"):
        surfaces.first_hit(start, end, organ_ids=["middle"])
    with pytest.raises(TypeError, match="not the string"):
        surfaces.organ_mask("near")
