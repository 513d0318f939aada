"""Procedural soft tissue: diaphragm, heart, airway, intercostal sheets and the lungs' fit.

The lung criteria are issue 3's acceptance criteria at rest: no vertex more than 2 mm outside the
inner chest wall, no gap over 5 mm between a costal vertex and the wall, diaphragmatic vertices
within 3 mm above the diaphragm and never below it, no intersection with the heart, spine or the
other lung, a total volume of 2.0–3.5 L with the right lung ≈55 %, and lobes that are proper
regions. Distances are computed on the meshes themselves (closest points, winding numbers).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from anatomy.geometry import build_geometry, chest_wall_signed_distance
from anatomy.geometry.meshing import edges_of, triangle_angles_deg
from anatomy.geometry.spatial import TriangleIndex, winding_numbers
from anatomy.organ import Organ

DIAPHRAGM_CARRIERS = (
    {"xiphoid", "vertebra_T12"}
    | {f"{kind}_{s}{n:02d}" for kind in ("rib", "cartilage") for s in "LR" for n in range(7, 13)}
)


@pytest.fixture(scope="module", params=["male", "female"])
def sex(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def organs(sex) -> dict[str, Organ]:
    return build_geometry(sex)


@pytest.fixture(scope="module")
def male() -> dict[str, Organ]:
    return build_geometry("male")


def mm(x) -> np.ndarray:
    return np.asarray(x) * 1000.0


def index_mm(organ: Organ, cell: float = 6.0) -> TriangleIndex:
    return TriangleIndex(mm(organ.vertices), organ.faces, cell=cell)


def face_components(faces: np.ndarray, selected: np.ndarray) -> int:
    """Edge-connected pieces among the selected faces."""
    chosen = faces[selected]
    label = np.arange(len(chosen))
    edges = np.sort(edges_of(chosen), axis=1)
    owner = np.repeat(np.arange(len(chosen)), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, o = edges[order], owner[order]
    same = (e[1:] == e[:-1]).all(axis=1)
    pairs = np.stack([o[:-1][same], o[1:][same]], axis=1)
    while True:
        low = np.minimum(label[pairs[:, 0]], label[pairs[:, 1]])
        new = label.copy()
        np.minimum.at(new, pairs[:, 0], low)
        np.minimum.at(new, pairs[:, 1], low)
        new = new[new]
        if np.array_equal(new, label):
            return len(np.unique(label))
        label = new


# ----------------------------------------------------------------------------- lungs


def test_lungs_are_single_closed_meshes_of_good_quality(organs):
    for side in "LR":
        lung = organs[f"lung_{side}"]
        mesh = trimesh.Trimesh(lung.vertices, lung.faces, process=False)
        assert lung.closed and mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        assert face_components(lung.faces, np.ones(lung.n_faces, dtype=bool)) == 1
        assert 1500 <= lung.n_vertices <= 8000
        lengths = np.linalg.norm(np.diff(mm(lung.vertices[edges_of(lung.faces)]), axis=1)[:, 0], axis=1)
        assert 5.0 <= np.median(lengths) <= 10.0 and lengths.max() < 30.0
        angles = triangle_angles_deg(lung.vertices, lung.faces).min(axis=1)
        assert angles.min() > 3.0 and np.percentile(angles, 1) > 20.0


def test_lung_volume_and_share(organs):
    volumes = {side: trimesh.Trimesh(organs[f"lung_{side}"].vertices, organs[f"lung_{side}"].faces).volume * 1000.0
               for side in "LR"}
    total = volumes["L"] + volumes["R"]
    print(f"\nlung volumes: left {volumes['L']:.3f} L, right {volumes['R']:.3f} L, total {total:.3f} L")
    assert 2.0 <= total <= 3.5
    assert 0.52 <= volumes["R"] / total <= 0.58


def test_no_lung_vertex_beyond_the_chest_wall_and_costal_contact_is_tight(sex, organs):
    for side in "LR":
        lung = organs[f"lung_{side}"]
        distance = mm(chest_wall_signed_distance(lung.vertices, sex, max_distance=0.03))
        near = np.isfinite(distance)
        assert near.mean() > 0.6
        assert distance[near].max() <= 2.0, side
        costal = lung.vertex_sets["costal"]
        assert len(costal) > 0.3 * lung.n_vertices
        gap = -distance[costal]
        assert np.isfinite(gap).all() and gap.max() <= 5.0, side


def test_lungs_rest_on_the_diaphragm_and_never_below_it(organs):
    diaphragm = organs["diaphragm"]
    thoracic = np.zeros(diaphragm.n_vertices, dtype=bool)
    thoracic[diaphragm.vertex_sets["thoracic_surface"]] = True
    upper_faces = diaphragm.faces[thoracic[diaphragm.faces].all(axis=1)]
    top = TriangleIndex(mm(diaphragm.vertices), upper_faces, cell=6.0)
    for side in "LR":
        lung = organs[f"lung_{side}"]
        resting = mm(lung.vertices[lung.vertex_sets["diaphragmatic"]])
        above = top.signed_distance(resting, 10.0)
        assert np.isfinite(above).all() and above.min() >= 0.0 and above.max() <= 3.0, side
        assert len(resting) > 0.08 * lung.n_vertices
        inside = winding_numbers(mm(lung.vertices), mm(diaphragm.vertices), diaphragm.faces)
        assert (inside < 0.5).all(), side


def test_lungs_keep_clear_of_heart_spine_airway_and_each_other(organs):
    obstacles = ["heart", "trachea"] + [f"{k}_T{n:02d}" for k in ("vertebra", "disc") for n in range(1, 13)]
    for side in "LR":
        lung = organs[f"lung_{side}"]
        points = mm(lung.vertices)
        for organ_id in obstacles:
            other = organs[organ_id]
            box_lo, box_hi = mm(other.vertices).min(axis=0) - 5, mm(other.vertices).max(axis=0) + 5
            candidates = points[((points > box_lo) & (points < box_hi)).all(axis=1)]
            if len(candidates):
                inside = winding_numbers(candidates, mm(other.vertices), other.faces)
                assert (inside < 0.5).all(), (side, organ_id)
        heart = organs["heart"]
        assert (winding_numbers(mm(heart.vertices), points, lung.faces) < 0.5).all()
    left, right = mm(organs["lung_L"].vertices), mm(organs["lung_R"].vertices)
    assert left[:, 0].max() < -5.0 and right[:, 0].min() > 5.0


def test_lung_apex_rises_two_to_three_centimetres_above_the_first_rib_in_front(organs):
    for side in "LR":
        rib = organs[f"rib_{side}01"]
        front = mm(rib.vertices)[np.linalg.norm(rib.vertices - rib.landmarks["distal_end"], axis=1) < 0.02]
        rise = mm(organs[f"lung_{side}"].vertices)[:, 2].max() - front[:, 2].max()
        assert 15.0 <= rise <= 35.0, side


def test_lobes_are_named_complete_and_connected(organs):
    expected = {"L": ("lung_L_upper", "lung_L_lower"), "R": ("lung_R_upper", "lung_R_middle", "lung_R_lower")}
    for side, names in expected.items():
        lung = organs[f"lung_{side}"]
        assert lung.face_region_names == names
        assert lung.face_regions.shape == (lung.n_faces,)
        assert set(np.unique(lung.face_regions)) == set(range(len(names)))
        for region in range(len(names)):
            selected = lung.face_regions == region
            assert selected.sum() > 0.05 * lung.n_faces, (side, names[region])
            assert face_components(lung.faces, selected) == 1, (side, names[region])
    # Anatomical placement: the lower lobe is posterior-inferior, the upper lobe holds the apex.
    for side in "LR":
        lung = organs[f"lung_{side}"]
        centre = lung.vertices[lung.faces].mean(axis=1)
        upper = centre[lung.face_regions == 0]
        lower = centre[lung.face_regions == len(lung.face_region_names) - 1]
        assert upper[:, 2].max() > lower[:, 2].max() and lower[:, 1].mean() < upper[:, 1].mean()


def test_lung_vertex_sets(organs):
    for side in "LR":
        lung = organs[f"lung_{side}"]
        sets = lung.vertex_sets
        assert {"costal", "diaphragmatic", "mediastinal", "hilum", "apex"} <= set(sets)
        assert all(len(v) for v in sets.values())
        hilum_point = mm(organs["trachea"].landmarks[f"hilum_{side}"])
        assert np.linalg.norm(mm(lung.vertices[sets["hilum"]]) - hilum_point, axis=1).max() < 25.0
        assert mm(lung.vertices[sets["apex"]])[:, 2].min() > mm(lung.vertices)[:, 2].max() - 30.0
        # Mediastinal vertices face the midline.
        assert np.abs(mm(lung.vertices[sets["mediastinal"]])[:, 0]).mean() < np.abs(mm(lung.vertices[sets["costal"]])[:, 0]).mean()


def test_right_lung_is_shorter_above_its_higher_dome(male):
    assert mm(male["lung_R"].vertices)[:, 2].min() > mm(male["lung_L"].vertices)[:, 2].min() - 20.0
    dia = male["diaphragm"]
    right = mm(dia.vertices[dia.vertex_sets["dome_right_apex"]])[:, 2].mean()
    left = mm(dia.vertices[dia.vertex_sets["dome_left_apex"]])[:, 2].mean()
    assert 8.0 <= right - left <= 30.0       # about one interspace, §4.6


def test_chest_wall_query_signs_and_range(male):
    inside = np.array([[0.08, 0.03, -0.10], [-0.08, 0.03, -0.10]])
    outside = np.array([[0.20, 0.03, -0.10], [-0.20, 0.03, -0.10]])
    assert (chest_wall_signed_distance(inside, max_distance=0.2) < -0.01).all()
    assert (chest_wall_signed_distance(outside, max_distance=0.2) > 0.01).all()
    assert np.isnan(chest_wall_signed_distance(np.array([[0.0, 0.0, 1.0]]))).all()
    np.testing.assert_allclose(chest_wall_signed_distance(inside * 1.2, scale=1.2, max_distance=0.2),
                               1.2 * chest_wall_signed_distance(inside, max_distance=0.2), rtol=1e-9)


# ----------------------------------------------------------------------------- diaphragm


def test_diaphragm_regions_and_sets(organs):
    dia = organs["diaphragm"]
    assert dia.closed and dia.face_region_names == ("central_tendon", "costal_part", "crural_part", "sternal_part")
    counts = np.bincount(dia.face_regions, minlength=4)
    assert (counts > 0).all()
    for name in ("central_tendon", "costal_margin", "crura", "dome_left_apex", "dome_right_apex", "muscle",
                 "thoracic_surface"):
        assert len(dia.vertex_sets[name]), name
    tendon = set(dia.vertex_sets["central_tendon"].tolist())
    assert tendon.isdisjoint(dia.vertex_sets["muscle"].tolist())
    assert len(tendon) + len(dia.vertex_sets["muscle"]) == dia.n_vertices
    tendon_faces = dia.faces[dia.face_regions == 0]
    assert np.isin(tendon_faces, list(tendon)).mean() > 0.9
    # The tendon is the flatter part: its upper surface varies less in height than the domes'.
    z = mm(dia.vertices[:, 2])
    assert np.ptp(z[list(tendon)]) < 0.6 * np.ptp(z)


def test_diaphragm_attachments_lie_on_their_carriers(organs):
    dia = organs["diaphragm"]
    assert set(dia.attachments) <= DIAPHRAGM_CARRIERS
    for required in ("xiphoid", "vertebra_T12", "cartilage_L07", "cartilage_R07", "rib_L12", "rib_R12"):
        assert required in dia.attachments, required
    for carrier, indices in dia.attachments.items():
        distance = index_mm(organs[carrier], 4.0).closest(mm(dia.vertices[indices]), 10.0)[0]
        # Upper rim on the carrier's surface; the lower rim one slab thickness (3 mm) away.
        assert np.isfinite(distance).all() and distance.max() <= 3.6, carrier
        assert np.median(distance) <= 1.6, carrier
    crura = set(dia.vertex_sets["crura"].tolist())
    assert set(dia.attachments["vertebra_T12"].tolist()) <= crura


def test_diaphragm_stays_inside_the_chest_wall(sex, organs):
    dia = organs["diaphragm"]
    rim = set(dia.vertex_sets["costal_margin"].tolist()) | set(dia.vertex_sets["crura"].tolist())
    free = np.array([i for i in dia.vertex_sets["thoracic_surface"] if i not in rim])
    distance = mm(chest_wall_signed_distance(dia.vertices[free], sex, max_distance=0.03))
    assert np.nanmax(distance) <= 0.5


# ----------------------------------------------------------------------------- heart, airway


def test_heart_rests_on_the_central_tendon(organs):
    heart, dia = organs["heart"], organs["diaphragm"]
    on = heart.vertex_sets["on_tendon"]
    assert heart.closed and len(on) > 20
    assert set(heart.attachments) == {"diaphragm"}
    np.testing.assert_array_equal(heart.attachments["diaphragm"], on)
    distance = index_mm(dia).closest(mm(heart.vertices[on]), 5.0)[0]
    assert distance.max() < 1.5
    tendon = index_mm(Organ(**{**_fields(dia), "faces": dia.faces[dia.face_regions == 0]}))
    assert np.mean(tendon.closest(mm(heart.vertices[on]), 3.0)[0] < 3.0) > 0.6
    assert (winding_numbers(mm(heart.vertices), mm(dia.vertices), dia.faces) < 0.5).all()
    volume = trimesh.Trimesh(heart.vertices, heart.faces).volume * 1e3
    assert 0.4 < volume < 1.0
    assert heart.vertices[:, 0].mean() < 0.0        # two thirds to the left


def test_heart_keeps_clear_of_the_sternum_cartilages_and_airway(organs):
    # Shaped against unsigned distances on a 3 mm grid, the heart took the inside of the sternum for its own
    # (3.7 mm into the body) and 7 mm of the carina.
    heart = mm(organs["heart"].vertices)
    solids = ["sternum_manubrium", "sternum_body", "xiphoid", "trachea"] + [
        f"cartilage_{side}{n:02d}" for side in "LR" for n in range(1, 13)]
    for organ_id in solids:
        other = organs[organ_id]
        points = mm(other.vertices)
        assert (winding_numbers(heart, points, other.faces) < 0.5).all(), organ_id
        assert (winding_numbers(points, heart, organs["heart"].faces) < 0.5).all(), organ_id
        gap = index_mm(other).closest(heart, 20.0)[0]
        assert np.nanmin(gap) > 0.9, (organ_id, np.nanmin(gap))


def _fields(organ: Organ) -> dict:
    return {f: getattr(organ, f) for f in ("id", "name", "group", "ta98", "fma", "color", "tissue", "vertices",
                                           "faces", "closed")}


def test_trachea_and_bronchi(organs):
    trachea = organs["trachea"]
    assert trachea.closed and not trachea.attachments and len(trachea.vertex_sets["carina"])
    carina = mm(trachea.landmarks["carina"])
    t4 = mm(organs["vertebra_T04"].landmarks["body_centre"])[2]
    t5 = mm(organs["vertebra_T05"].landmarks["body_centre"])[2]
    assert t5 - 15 < carina[2] < t4 + 5                      # sternal angle level, T4/T5
    hila = {s: mm(trachea.landmarks[f"hilum_{s}"]) for s in "LR"}
    assert hila["R"][0] > 20 and hila["L"][0] < -20
    assert mm(trachea.vertices)[:, 2].max() > 20.0           # continues up into the neck


# ----------------------------------------------------------------------------- intercostal sheets


def test_intercostal_sheets_span_their_two_ribs(male):
    for side in "LR":
        for n in range(1, 12):
            sheet = male[f"intercostal_{side}{n:02d}"]
            upper, lower = sheet.vertex_sets["upper_edge"], sheet.vertex_sets["lower_edge"]
            cols = len(upper)
            rows = sheet.n_vertices // cols
            assert rows * cols == sheet.n_vertices and rows >= 4 and len(lower) == cols
            np.testing.assert_array_equal(upper, np.arange(cols))
            np.testing.assert_array_equal(lower, (rows - 1) * cols + np.arange(cols))
            grid = sheet.vertices.reshape(rows, cols, 3)
            # Every row lies on the straight fibre between the two edges at fraction r / (rows - 1).
            t = np.linspace(0, 1, rows)[:, None, None]
            np.testing.assert_allclose(grid, (1 - t) * grid[0] + t * grid[-1], atol=1e-9)
            assert {f"rib_{side}{n:02d}", f"rib_{side}{n + 1:02d}"} <= set(sheet.attachments)
            attached = np.concatenate(list(sheet.attachments.values()))
            assert set(attached.tolist()) == set(upper.tolist()) | set(lower.tolist())
            for carrier, indices in sheet.attachments.items():
                distance = index_mm(male[carrier], 4.0).closest(mm(sheet.vertices[indices]), 5.0)[0]
                # Edge vertices are interpolated along the border between ring vertices; at a
                # rib–cartilage junction that line leaves the rib by a fraction of a millimetre.
                assert distance.max() < 1.0, (sheet.id, carrier)


def test_intercostal_sheets_face_the_cavity(male):
    sheet = male["intercostal_R05"]
    mesh = trimesh.Trimesh(sheet.vertices, sheet.faces, process=False)
    toward_midline = -np.sign(mesh.triangles_center[:, 0])
    assert np.mean(mesh.face_normals[:, 0] * toward_midline > 0) > 0.8
