"""Procedural geometry: the organ contract, ids and codes, and the skeleton's measured numbers.

Oracles come from thorax-data.md: Holcombe arc lengths and peak heights (§2.3), cage size and
rib-head spacing (§3), sternum lengths (§4.2), vertebral shape (§4.3), FMA/TA98 codes (§7).
Soft tissue (diaphragm, heart, lungs, sheets) is checked in test_geometry_soft.py.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import trimesh

from anatomy.geometry import build_geometry, rib_centroid_path
from anatomy.geometry.holcombe import HOLCOMBE_2016
from anatomy.geometry.meshing import surface_samples, vertex_normals
from anatomy.geometry.spatial import TriangleIndex, winding_numbers
from anatomy.ids import GROUPS, ORGAN_IDS, TISSUES
from anatomy.organ import Organ

# thorax-data §2.3 [estimate: independent re-implementation], mm, ribs 1 -> 12.
ARC_LENGTH_MM = {
    "male": (113, 213, 266, 294, 309, 314, 312, 300, 280, 248, 195, 106),
    "female": (107, 201, 250, 275, 289, 293, 288, 275, 257, 226, 175, 95),
}
PEAK_HEIGHT_MM = {
    "male": (37.6, 71.2, 86.1, 90.9, 91.9, 90.1, 85.6, 80.2, 75.0, 63.5, 45.2, 17.4),
    "female": (35.2, 67.1, 80.6, 84.8, 86.2, 84.4, 79.3, 72.9, 67.9, 56.7, 38.8, 15.1),
}
NAKO_CAGE_MM = np.array([297.0, 187.0, 322.0])   # L-R x A-P x S-I, §3
STERNUM_MM = {"male": (53.6, 101.1, 161.4), "female": (47.6, 87.5, 160.5)}  # manubrium, body, angle (deg)

EXPECTED_IDS = (
    [f"rib_{s}{n:02d}" for s in "LR" for n in range(1, 13)]
    + [f"cartilage_{s}{n:02d}" for s in "LR" for n in range(1, 13)]
    + ["sternum_manubrium", "sternum_body", "xiphoid"]
    + [f"vertebra_T{n:02d}" for n in range(1, 13)]
    + [f"disc_T{n:02d}" for n in range(1, 13)]
    + ["diaphragm", "lung_L", "lung_R", "heart", "trachea"]
    + [f"intercostal_{s}{n:02d}" for s in "LR" for n in range(1, 12)]
)


@pytest.fixture(scope="module")
def male() -> dict[str, Organ]:
    start = time.perf_counter()
    organs = build_geometry("male")
    print(f"\nbuild_geometry('male'): {time.perf_counter() - start:.2f} s (includes any cache load)")
    return organs


@pytest.fixture(scope="module")
def female() -> dict[str, Organ]:
    return build_geometry("female")


def mm(x) -> np.ndarray:
    return np.asarray(x) * 1000.0


def component_count(faces: np.ndarray, n_vertices: int) -> int:
    """Connected pieces of a mesh (trimesh's split needs scipy or networkx, which we lack)."""
    label = np.arange(n_vertices)
    edges = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    while True:
        low = np.minimum(label[edges[:, 0]], label[edges[:, 1]])
        new = label.copy()
        np.minimum.at(new, edges[:, 0], low)
        np.minimum.at(new, edges[:, 1], low)
        new = new[new]
        if np.array_equal(new, label):
            return len(np.unique(label[np.unique(faces)]))
        label = new


# ----------------------------------------------------------------------------- contract


def test_ids_are_exactly_the_contract_in_order(male):
    assert list(male) == EXPECTED_IDS
    assert list(ORGAN_IDS) == EXPECTED_IDS


def test_every_organ_has_complete_valid_fields(male):
    for organ_id, organ in male.items():
        assert organ.id == organ_id
        assert organ.group in GROUPS and organ.tissue in TISSUES
        assert organ.name and organ.ta98.startswith("A") and organ.fma.startswith("FMA")
        assert len(organ.color) == 3 and all(0 <= c <= 255 for c in organ.color)
        assert organ.vertices.dtype == np.float64 and organ.vertices.flags.c_contiguous
        assert organ.faces.dtype == np.int32 and organ.faces.shape[1] == 3
        assert not organ.vertices.flags.writeable and not organ.faces.flags.writeable
        assert np.isfinite(organ.vertices).all()
        for mapping in (organ.vertex_sets, organ.attachments):
            for indices in mapping.values():
                assert indices.dtype == np.int32 and not indices.flags.writeable
                assert indices.size and indices.min() >= 0 and indices.max() < organ.n_vertices
        for point in organ.landmarks.values():
            assert point.shape == (3,) and point.dtype == np.float64
        if organ.face_regions is not None:
            assert organ.face_regions.shape == (organ.n_faces,) and organ.face_regions.dtype == np.int16


def test_groups_and_tissues(male):
    groups = {organ.group for organ in male.values()}
    assert groups == set(GROUPS)
    assert male["rib_L03"].group == "ribs" and male["rib_L03"].tissue == "bone"
    assert male["cartilage_R11"].group == "cartilages" and male["cartilage_R11"].tissue == "cartilage"
    assert male["disc_T05"].tissue == "disc" and male["diaphragm"].tissue == "muscle"
    assert male["intercostal_L04"].group == "intercostals"


def test_names_and_codes_come_from_the_explicit_tables(male):
    assert male["rib_L03"].name == "Left 3rd rib"
    assert male["cartilage_R12"].name == "Right 12th costal cartilage"
    # Irregular BodyParts3D ids (§7.1): never a formula.
    assert male["rib_L04"].fma == "FMA8148" and male["rib_L05"].fma == "FMA8093"
    assert male["rib_R11"].fma == "FMA8531" and male["rib_R12"].fma == "FMA8533"
    assert male["rib_L01"].fma == "FMA7987" and male["rib_R01"].fma == "FMA7857"
    assert male["cartilage_L05"].fma == "FMA8112" and male["cartilage_R10"].fma == "FMA8464"
    assert male["cartilage_L11"].fma == "FMA7591"           # generic: no side-specific id exists
    assert male["vertebra_T05"].fma == "FMA9922" and male["disc_T01"].fma == "FMA10458"
    assert male["rib_R01"].ta98 == "A02.3.02.014" and male["rib_R02"].ta98 == "A02.3.02.018"
    assert male["rib_R07"].ta98 == "A02.3.02.001"
    assert (male["lung_R"].fma, male["lung_L"].fma) == ("FMA7309", "FMA7310")
    assert male["diaphragm"].ta98 == "A04.4.02.001" and male["trachea"].fma == "FMA7394"


def test_closed_organs_are_watertight_outward_and_free_of_degenerate_triangles(male):
    for organ in male.values():
        mesh = trimesh.Trimesh(organ.vertices, organ.faces, process=False)
        areas = mesh.area_faces
        assert areas.min() > 1e-10, organ.id                       # > 1e-4 mm²
        if organ.group == "intercostals":
            assert not organ.closed
            continue
        assert organ.closed, organ.id
        assert mesh.is_watertight and mesh.is_winding_consistent, organ.id
        assert mesh.volume > 0, organ.id


def test_returns_a_fresh_dict_of_shared_immutable_organs(male):
    again = build_geometry("male")
    assert again is not male and again["rib_L01"] is male["rib_L01"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        male["rib_L01"].name = "x"
    with pytest.raises(ValueError):
        male["rib_L01"].vertices[0, 0] = 1.0
    with pytest.raises(TypeError):
        male["rib_L01"].landmarks["head"] = np.zeros(3)


@pytest.mark.parametrize("sex", ["Male", "", "other", None])
def test_rejects_unknown_sex(sex):
    with pytest.raises(ValueError, match="sex"):
        build_geometry(sex)


@pytest.mark.parametrize("scale", [0.49, 2.01, math.nan, math.inf, "big"])
def test_rejects_bad_scale(scale):
    with pytest.raises(ValueError, match="scale"):
        build_geometry("male", scale)


def test_scale_is_uniform_about_the_origin(male):
    bigger = build_geometry("male", 1.25)
    for organ_id in ("rib_L07", "lung_R", "vertebra_T06"):
        np.testing.assert_allclose(bigger[organ_id].vertices, 1.25 * male[organ_id].vertices, rtol=1e-12)
        np.testing.assert_array_equal(bigger[organ_id].faces, male[organ_id].faces)
    np.testing.assert_allclose(bigger["rib_L07"].landmarks["head"], 1.25 * male["rib_L07"].landmarks["head"])


def test_progress_callback_is_not_called_for_a_cached_build(male):
    calls = []
    organs = build_geometry("male", progress=lambda stage, fraction: calls.append((stage, fraction)))
    assert calls == [] and organs["lung_L"] is male["lung_L"]


def test_frame_origin_is_the_centre_of_t1_upper_endplate(male):
    np.testing.assert_allclose(mm(male["vertebra_T01"].landmarks["upper_endplate_centre"]), 0.0, atol=0.5)


# ----------------------------------------------------------------------------- Organ validation


def _minimal(**overrides) -> dict:
    fields = dict(id="test_organ", name="Test", group="ribs", ta98="A02.3.02.001", fma="FMA7574",
                  color=(1, 2, 3), tissue="bone", vertices=np.eye(3, dtype=float) + np.array([0.0, 0.0, 0.0]),
                  faces=np.array([[0, 1, 2]]), closed=False)
    fields.update(overrides)
    return fields


@pytest.mark.parametrize(("override", "field"), [
    (dict(vertices=np.zeros((3, 2))), "vertices"),
    (dict(vertices=np.full((3, 3), np.nan)), "vertices"),
    (dict(faces=np.array([[0, 1, 5]])), "faces"),
    (dict(faces=np.array([[0.0, 1.0, 2.0]])), "faces"),
    (dict(group="bones"), "group"),
    (dict(tissue="skin"), "tissue"),
    (dict(color=(0, 0, 300)), "color"),
    (dict(vertex_sets={"inner": np.array([7])}), "vertex_sets"),
    (dict(attachments={"rib_L01": np.array([[0]])}), "attachments"),
    (dict(landmarks={"head": np.zeros(2)}), "landmarks"),
    (dict(face_regions=np.array([0, 0]), face_region_names=("a",)), "face_regions"),
    (dict(face_regions=np.array([1]), face_region_names=("a",)), "face_regions"),
])
def test_organ_validation_names_organ_and_field(override, field):
    with pytest.raises(ValueError, match=rf"test_organ.*{field}"):
        Organ(**_minimal(**override))


def test_organ_copies_and_freezes_caller_arrays():
    vertices = np.eye(3)
    organ = Organ(**_minimal(vertices=vertices))
    assert vertices.flags.writeable and not organ.vertices.flags.writeable


# ----------------------------------------------------------------------------- ribs


def _arc_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


@pytest.mark.parametrize("sex", ["male", "female"])
def test_holcombe_arc_lengths_within_2_percent(sex):
    for number, expected in enumerate(ARC_LENGTH_MM[sex], start=1):
        measured = _arc_length(mm(rib_centroid_path(sex, number)))
        assert measured == pytest.approx(expected, rel=0.02), (sex, number)
        assert measured == pytest.approx(expected, abs=1.5), (sex, number)    # §2.3 suggests ±1 mm


@pytest.mark.parametrize("sex", ["male", "female"])
def test_holcombe_peak_heights_and_chords_are_the_coefficients(sex):
    for number, expected in enumerate(PEAK_HEIGHT_MM[sex], start=1):
        path = mm(rib_centroid_path(sex, number))
        chord = path[-1] - path[0]
        assert np.linalg.norm(chord) == pytest.approx(HOLCOMBE_2016[sex][number - 1].chord_mm, abs=0.05)
        unit = chord / np.linalg.norm(chord)
        offsets = path - path[0]
        height = np.linalg.norm(offsets - np.outer(offsets @ unit, unit), axis=1).max()
        assert height == pytest.approx(expected, abs=0.15), (sex, number)


def test_centroid_path_scales_and_mirrors():
    right = rib_centroid_path("male", 6)
    left = rib_centroid_path("male", 6, side="L")
    np.testing.assert_allclose(left * [-1, 1, 1], right, atol=1e-12)
    np.testing.assert_allclose(rib_centroid_path("male", 6, 0.8), 0.8 * right, rtol=1e-12)
    with pytest.raises(ValueError, match="number"):
        rib_centroid_path("male", 13)


def test_rib_cage_size_matches_the_nako_mean_within_10_percent(male):
    ribs = np.vstack([mm(male[f"rib_{s}{n:02d}"].vertices) for s in "LR" for n in range(1, 13)])
    extent = ribs.max(axis=0) - ribs.min(axis=0)
    np.testing.assert_allclose(extent, NAKO_CAGE_MM, rtol=0.10)


def test_rib_heads_are_about_22_mm_apart_and_sit_on_their_vertebrae(male):
    for side in "LR":
        heads = np.array([mm(male[f"rib_{side}{n:02d}"].landmarks["head"]) for n in range(1, 13)])
        spacing = -np.diff(heads[:, 2])
        assert 20.0 <= spacing.mean() <= 24.0
        assert spacing.min() > 15.0 and spacing.max() < 30.0
        for n in range(1, 13):
            vertebra = male[f"vertebra_T{n:02d}"]
            index = TriangleIndex(mm(vertebra.vertices), vertebra.faces, cell=5.0)
            # Joint centre within a head's radius of its vertebra; tubercle on the transverse process.
            assert index.closest(heads[n - 1][None], 10.0)[0][0] < 7.0, (side, n)
            tubercle = mm(male[f"rib_{side}{n:02d}"].landmarks["tubercle"])
            assert index.closest(tubercle[None], 10.0)[0][0] < 6.0, (side, n)


def test_rib_neck_runs_back_and_out_from_the_head(male):
    for side, sign in (("L", -1.0), ("R", 1.0)):
        for n in range(1, 11):
            marks = male[f"rib_{side}{n:02d}"].landmarks
            neck = mm(marks["tubercle"] - marks["head"])
            assert sign * neck[0] > 5.0 and neck[1] < 0.0, (side, n)
            assert 10.0 < np.linalg.norm(neck) < 30.0


def test_rib_inner_set_faces_the_thoracic_cavity(male):
    for side in "LR":
        for n in (1, 6, 11):
            rib = male[f"rib_{side}{n:02d}"]
            inner = rib.vertex_sets["inner"]
            normals = vertex_normals(rib.vertices, rib.faces)[inner]
            # The concave side of a rib faces the middle of its own chord, inside the cage.
            chord_middle = 0.5 * (rib.landmarks["head"] + rib.landmarks["distal_end"])
            toward = chord_middle - rib.vertices[inner]
            toward /= np.linalg.norm(toward, axis=1, keepdims=True)
            assert np.mean(np.einsum("ij,ij->i", normals, toward) > 0.0) > 0.95, rib.id
            assert 0.3 < len(inner) / rib.n_vertices < 0.6


def test_rib_distal_end_is_the_last_section_centre(male):
    for side in "LR":
        for n in (1, 6, 12):
            rib = male[f"rib_{side}{n:02d}"]
            path = rib_centroid_path("male", n, side=side)
            np.testing.assert_allclose(rib.landmarks["distal_end"], path[-1], atol=1e-6)
            np.testing.assert_allclose(rib.landmarks["head"], path[0], atol=1e-6)


# ----------------------------------------------------------------------------- sternum


@pytest.mark.parametrize("sex", ["male", "female"])
def test_sternum_lengths_and_angle(sex, male, female):
    organs = male if sex == "male" else female
    top = mm(organs["sternum_manubrium"].landmarks["jugular_notch"])
    angle = mm(organs["sternum_body"].landmarks["sternal_angle"])
    joint = mm(organs["sternum_body"].landmarks["xiphisternal_joint"])
    manubrium, body, sternal_angle = STERNUM_MM[sex]
    assert np.linalg.norm(angle - top) == pytest.approx(manubrium, abs=0.1)
    assert np.linalg.norm(joint - angle) == pytest.approx(body, abs=0.1)
    a, b = angle - top, joint - angle
    between = math.degrees(math.acos(a @ b / (np.linalg.norm(a) * np.linalg.norm(b))))
    assert 180.0 - between == pytest.approx(sternal_angle, abs=0.1)
    for name, length in (("sternum_manubrium", manubrium), ("sternum_body", body)):
        v = mm(organs[name].vertices)
        axis = b / np.linalg.norm(b) if name == "sternum_body" else a / np.linalg.norm(a)
        assert np.ptp(v @ axis) == pytest.approx(length, rel=0.05)


def test_sternum_levels_follow_the_spine(male):
    level = {n: mm(male[f"vertebra_T{n:02d}"].landmarks["body_centre"])[2] for n in range(1, 13)}
    assert level[3] < mm(male["sternum_manubrium"].landmarks["jugular_notch"])[2] < level[2]    # T2/T3
    assert level[5] < mm(male["sternum_body"].landmarks["sternal_angle"])[2] < level[4]           # T4/T5
    assert level[9] < mm(male["sternum_body"].landmarks["xiphisternal_joint"])[2] < level[8]       # T8/T9


def test_sternum_carries_all_fourteen_notches(male):
    manubrium, body = male["sternum_manubrium"].landmarks, male["sternum_body"].landmarks
    assert {"notch_L01", "notch_R01"} <= set(manubrium)
    assert {f"notch_{s}{n:02d}" for s in "LR" for n in range(2, 8)} <= set(body)
    for organ_id, marks in (("sternum_manubrium", manubrium), ("sternum_body", body)):
        organ = male[organ_id]
        index = TriangleIndex(mm(organ.vertices), organ.faces, cell=5.0)
        for key, point in marks.items():
            if key.startswith("notch_"):
                assert index.closest(mm(point)[None], 5.0)[0][0] < 1.0, key      # on the lateral border


# ----------------------------------------------------------------------------- cartilages


def test_cartilage_attachments_follow_the_costal_rules(male):
    for side in "LR":
        for n in range(1, 13):
            cartilage = male[f"cartilage_{side}{n:02d}"]
            carriers = set(cartilage.attachments)
            expected = {f"rib_{side}{n:02d}"}
            if n == 1:
                expected.add("sternum_manubrium")
            elif n <= 7:
                expected.add("sternum_body")
            elif n <= 10:
                expected.add(f"cartilage_{side}{n - 1:02d}")
            assert carriers == expected, (side, n)


def test_cartilages_meet_their_ribs_without_a_gap(male):
    for side in "LR":
        for n in range(1, 13):
            cartilage, rib = male[f"cartilage_{side}{n:02d}"], male[f"rib_{side}{n:02d}"]
            ends = mm(cartilage.vertices[cartilage.attachments[rib.id]])
            index = TriangleIndex(mm(rib.vertices), rib.faces, cell=4.0)
            distance = index.closest(ends, 5.0)[0]
            assert distance.max() < 1.0, (side, n)
            centre = mm(cartilage.vertices[cartilage.attachments[rib.id]]).mean(axis=0)
            assert np.linalg.norm(centre - mm(rib.landmarks["distal_end"])) < 1.0


def test_cartilages_reach_their_notches_and_carriers(male):
    notches = {**male["sternum_manubrium"].landmarks, **male["sternum_body"].landmarks}
    for side in "LR":
        for n in range(1, 11):
            cartilage = male[f"cartilage_{side}{n:02d}"]
            carrier_id = next(k for k in cartilage.attachments if not k.startswith("rib_"))
            carrier = male[carrier_id]
            medial = mm(cartilage.vertices[cartilage.attachments[carrier_id]])
            if n <= 7:
                notch = mm(notches[f"notch_{side}{n:02d}"])
                # The end section is centred on the notch and the notch lies inside the cartilage.
                assert winding_numbers(notch[None], mm(cartilage.vertices), cartilage.faces)[0] > 0.5, (side, n)
                assert np.linalg.norm(medial.mean(axis=0) - notch) < 4.0, (side, n)
            # The rounded end is sunk into its carrier: part of it lies inside the carrier's volume.
            inside = winding_numbers(medial, mm(carrier.vertices), carrier.faces) > 0.5
            assert inside.mean() > 0.3, (side, n)


def test_cartilage_lengths_grow_down_to_the_seventh(male):
    def span(side, n):
        cartilage = male[f"cartilage_{side}{n:02d}"]
        ends = [mm(cartilage.vertices[indices]).mean(axis=0) for indices in cartilage.attachments.values()]
        return np.linalg.norm(ends[0] - ends[-1])

    for side in "LR":
        # §4.4: ≈2–3 cm for the first, ≈12–15 cm along the curve for the seventh (chord shorter).
        assert 15.0 < span(side, 1) < 45.0
        assert 80.0 < span(side, 7) < 150.0
        assert span(side, 1) < span(side, 4) < span(side, 7)


# ----------------------------------------------------------------------------- spine


def test_vertebrae_and_discs_have_landmarks_inside_them(male):
    for n in range(1, 13):
        for prefix in ("vertebra", "disc"):
            organ = male[f"{prefix}_T{n:02d}"]
            assert {"body_centre", "upper_endplate_centre"} <= set(organ.landmarks)
            inside = winding_numbers(mm(organ.landmarks["body_centre"])[None], mm(organ.vertices), organ.faces)
            assert inside[0] > 0.5, organ.id


def test_discs_lie_between_consecutive_bodies(male):
    for n in range(1, 12):
        above = mm(male[f"vertebra_T{n:02d}"].landmarks["body_centre"])[2]
        below = mm(male[f"vertebra_T{n + 1:02d}"].landmarks["body_centre"])[2]
        disc = mm(male[f"disc_T{n:02d}"].landmarks["body_centre"])[2]
        assert below < disc < above


def test_vertebrae_are_recognisable(male):
    for n in (1, 6, 12):
        organ = male[f"vertebra_T{n:02d}"]
        v = mm(organ.vertices)
        centre = mm(organ.landmarks["body_centre"])
        body_half_width = 0.5 * (27.0 + 15.0 * (n - 1) / 11.0)
        # Transverse processes reach well beyond the body; the spinous process well behind it.
        assert np.abs(v[:, 0]).max() > 1.6 * body_half_width
        assert centre[1] - v[:, 1].min() > 35.0
        # One piece, with a vertebral foramen: the arch makes the surface a torus (genus >= 1).
        assert component_count(organ.faces, organ.n_vertices) == 1, organ.id
        mesh = trimesh.Trimesh(organ.vertices, organ.faces, process=False)
        assert mesh.euler_number <= 0, organ.id


def test_thoracic_kyphosis_is_about_40_degrees(male):
    def axis(n):
        marks = male[f"vertebra_T{n:02d}"].landmarks
        d = mm(marks["upper_endplate_centre"] - marks["body_centre"])
        return d / np.linalg.norm(d)

    # Body axes at T4 and T12 differ by the Cobb angle less half a body at each end.
    angle = math.degrees(math.acos(np.clip(axis(4) @ axis(12), -1.0, 1.0)))
    assert 33.0 < angle < 42.0
    heads = [mm(male[f"vertebra_T{n:02d}"].landmarks["body_centre"])[1] for n in range(1, 13)]
    assert int(np.argmin(heads)) + 1 in (6, 7, 8)      # most posterior near the apex, T7


def test_surface_samples_cover_every_triangle_to_the_spacing():
    # A long sliver and a small triangle: the sliver is gridded, the small one gives its corners only.
    vertices = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.003, 0.0],
                         [0.02, 0.0, 0.0], [0.021, 0.0, 0.0], [0.02, 0.001, 0.0]])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    samples = surface_samples(vertices, faces, 0.002)
    np.testing.assert_array_equal(samples[:6], vertices)
    # ceil(10.44 / 2) = 6 steps a side: 28 grid points, less the 3 corners.
    assert len(samples) == 6 + 25
    rng = np.random.default_rng(1)
    u, v = rng.uniform(size=(2, 2000))
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    for face in faces:
        a, b, c = vertices[face]
        points = a + u[:, None] * (b - a) + v[:, None] * (c - a)
        gaps = np.linalg.norm(points[:, None] - samples[None], axis=2).min(axis=1)
        assert gaps.max() <= 0.002
    with pytest.raises(ValueError, match="spacing: expected a distance > 0"):
        surface_samples(vertices, faces, 0.0)
