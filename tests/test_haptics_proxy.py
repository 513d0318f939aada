"""God-object proxy rendering: the scripted stylus pressing into every tissue, fall-through, moving
surfaces, friction, creases, and the checked Python API (``server.haptics.proxy.Probe``)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from anatomy.feel import TISSUE_FEEL
from anatomy.geometry import build_geometry
from anatomy.ids import TISSUES
from server.haptics import DeviceLimits, Probe, ScriptedStylus, SurfaceSet, TouchableMesh
from server.haptics.grid import closest_face, first_hit
from server.haptics.proxy import OFFSET_M, tissue_table
from tests import haptics_reference as ref

LIMITS = DeviceLimits()
#: The real organ standing for each tissue; "tendon" has no organ of its own in the procedural model.
TISSUE_ORGANS = {"bone": "rib_L05", "cartilage": "cartilage_L05", "muscle": "diaphragm", "lung": "lung_R",
                 "heart": "heart", "airway": "trachea", "disc": "disc_T05"}
#: 0.5 m/s at 1 kHz.
STEP_M = 0.0005


@pytest.fixture(scope="module")
def organs():
    return build_geometry()


def _k(tissue: str) -> float:
    return TISSUE_FEEL[tissue].stiffness * LIMITS.max_stiffness_n_per_m


def _box(tissue="bone", extents=(0.04, 0.04, 0.04), closed=True):
    mesh = trimesh.creation.box(extents=extents)
    return TouchableMesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces), tissue, closed)


def _sphere(tissue, radius=0.03, subdivisions=3):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return TouchableMesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces), tissue)


def _frictionless(tissue: str):
    return {**TISSUE_FEEL, tissue: replace(TISSUE_FEEL[tissue], static_friction=0.0, dynamic_friction=0.0)}


def _press_site(surfaces: SurfaceSet, organ_id: str, clearance=0.02):
    """(centroid, outward normal, face) of a large face of ``organ_id`` with nothing in front of it."""
    a = surfaces.arrays
    vertices = a["vertices"][0]
    faces = a["faces"]
    candidates = surfaces.organ_faces(organ_id)
    corners = vertices[faces[candidates]]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    areas = np.linalg.norm(normals, axis=1)
    for index in np.argsort(-areas)[:200]:
        face = int(candidates[index])
        centroid = corners[index].mean(axis=0)
        normal = normals[index] / areas[index]
        start, end = centroid + 1e-5 * normal, centroid + clearance * normal
        _, blocker, _ = first_hit(tuple(start), tuple(end), vertices, faces, a["two_sided"], surfaces.index,
                                  surfaces.slots(), (-1, -1, -1), 0, 0.0)
        if blocker < 0:
            return centroid, normal, face
    raise AssertionError(f"no clear face on {organ_id}")


def _press(surfaces, organ_id, depths, *, probe=None):
    """Contacts of a scripted stylus that approaches from 2 mm outside and presses to each depth."""
    centroid, normal, face = _press_site(surfaces, organ_id)
    probe = probe or Probe(surfaces)
    keyframes = [(0.0, centroid + 0.002 * normal)] + [(1.0 + i, centroid - d * normal) for i, d in enumerate(depths)]
    stylus = ScriptedStylus(keyframes, clock=lambda: 0.0, start=0.0)
    contacts = []
    t = 0.0
    # Ticks of 1 ms, and the keyframes a second apart: the stylus reaches every depth slowly.
    while t <= keyframes[-1][0]:
        contact = probe.step(stylus.position_at(t), t=t)
        if abs(t - round(t)) < 1e-9 and t >= 1.0:
            contacts.append(contact)
        t = round(t + 0.02, 6)
    return contacts, normal, face


@pytest.mark.parametrize("tissue", TISSUES)
def test_pressing_into_each_tissue_pushes_back_along_the_outward_normal_in_proportion_to_depth(organs, tissue):
    if tissue in TISSUE_ORGANS:
        organ_id = TISSUE_ORGANS[tissue]
        surfaces = SurfaceSet({organ_id: organs[organ_id]})
    else:
        organ_id = "ball"
        surfaces = SurfaceSet({organ_id: _sphere(tissue)})
    assert surfaces.organ_tissue[0] == tissue
    depths = np.arange(0.5, 16.0, 0.5) * 1e-3
    contacts, normal, face = _press(surfaces, organ_id, depths)
    k = _k(tissue)
    magnitudes = []
    for depth, contact in zip(depths, contacts):
        assert contact.touching and contact.organ_id == organ_id and contact.tissue == tissue
        assert contact.face == face
        np.testing.assert_allclose(contact.normal, normal, atol=1e-12)
        magnitude = np.linalg.norm(contact.force)
        magnitudes.append(magnitude)
        # Straight in along the normal: the proxy stays where the tip entered, the force is a spring.
        np.testing.assert_allclose(contact.force / magnitude, normal, atol=1e-9)
        assert magnitude == pytest.approx(min(k * depth, LIMITS.max_force_n), rel=1e-6)
        assert contact.depth == pytest.approx(depth, abs=1e-9)
    magnitudes = np.array(magnitudes)
    assert (np.diff(magnitudes) >= -1e-12).all()
    unclamped = magnitudes < LIMITS.max_force_n - 1e-9
    assert (np.diff(magnitudes[unclamped]) > 0).all()
    assert magnitudes.max() <= LIMITS.max_force_n + 1e-12


def test_stiffer_tissue_pushes_back_harder_at_equal_depth(organs):
    force = {}
    for tissue, organ_id in TISSUE_ORGANS.items():
        contacts, _, _ = _press(SurfaceSet({organ_id: organs[organ_id]}), organ_id, [0.003])
        force[tissue] = np.linalg.norm(contacts[0].force)
    assert force["bone"] > force["cartilage"] > force["muscle"] > force["lung"]
    assert force["muscle"] > 2 * force["lung"]  # the thesis could not tell diaphragm from lung
    by_stiffness = sorted(force, key=lambda t: TISSUE_FEEL[t].stiffness)
    assert all(force[a] <= force[b] + 1e-12 for a, b in itertools.pairwise(by_stiffness))


def test_the_force_never_exceeds_the_device_clamp_even_with_damping(organs):
    surfaces = SurfaceSet({"lung_R": organs["lung_R"], "rib_R05": organs["rib_R05"]})
    probe = Probe(surfaces)
    rng = np.random.default_rng(7)
    centroid, normal, _ = _press_site(surfaces, "lung_R")
    worst = 0.0
    tip = centroid + 0.003 * normal
    for _ in range(3000):
        velocity = rng.normal(size=3) * 2.0
        tip = tip + rng.normal(size=3) * 0.002 - 0.0005 * normal
        contact = probe.step(tip, velocity)
        worst = max(worst, float(np.linalg.norm(contact.force)))
    assert 1.0 < worst <= LIMITS.max_force_n + 1e-12


@pytest.mark.parametrize("organ_id", ["lung_R", "rib_L05"])
def test_the_proxy_never_falls_through_an_organ_at_half_a_metre_per_second(organs, organ_id):
    organ = organs[organ_id]
    surfaces = SurfaceSet({organ_id: organ})
    centroid, normal, _ = _press_site(surfaces, organ_id)
    probe = Probe(surfaces)
    vertices, faces = organ.vertices, organ.faces
    # The whole way through the organ and 5 mm out of its far side.
    _, exit_t = _far_side(centroid, normal, vertices, faces)
    travel = exit_t + 0.005
    steps = int(np.ceil((travel + 0.003) / STEP_M))
    inside_ticks = 0
    for i in range(steps + 1):
        tip = centroid + (0.003 - i * STEP_M) * normal
        contact = probe.step(tip, -0.5 * normal)
        if i * STEP_M > 0.003 + 1e-9:
            assert contact.touching and contact.organ_id == organ_id, f"lost contact at tick {i}"
            assert not ref.inside_closed_mesh(probe.proxy, vertices, faces), f"proxy inside at tick {i}"
            distance = _distance_to_surface(surfaces, probe.proxy)
            assert distance == pytest.approx(OFFSET_M, abs=1e-7)
            if ref.inside_closed_mesh(tip, vertices, faces):
                inside_ticks += 1
    assert inside_ticks > 10  # the tip really went through the organ


def _distance_to_surface(surfaces, point) -> float:
    a = surfaces.arrays
    return closest_face(tuple(point), 0.01, a["vertices"][surfaces.active_buffer], a["faces"], surfaces.index,
                        surfaces.slots())[3]


def _far_side(point, normal, vertices, faces):
    """(face, distance) where the inward ray from ``point`` leaves the organ."""
    two_sided = np.ones(len(faces), dtype=np.uint8)
    best = (None, 0.0)
    for f, (i, j, k) in enumerate(faces):
        t, _ = ref.segment_hit(point - 1e-6 * normal, point - 0.3 * normal, vertices[i], vertices[j], vertices[k], True)
        if np.isfinite(t) and t * 0.3 > best[1]:
            best = (f, t * 0.3)
    del two_sided
    return best


def test_a_thin_sheet_is_felt_from_either_side():
    square = TouchableMesh(np.array([[-0.02, -0.02, 0.0], [0.02, -0.02, 0.0], [0.02, 0.02, 0.0], [-0.02, 0.02, 0.0]]),
                           np.array([[0, 1, 2], [0, 2, 3]]), "muscle", closed=False)
    surfaces = SurfaceSet({"sheet": square})
    k = _k("muscle")
    for side in (1.0, -1.0):
        probe = Probe(surfaces)
        for z in np.arange(0.002, -0.0031, -STEP_M):
            contact = probe.step((0.001, 0.003, side * z))
        assert contact.touching
        np.testing.assert_allclose(contact.force, (0.0, 0.0, side * k * 0.003), atol=1e-9)
        np.testing.assert_allclose(contact.normal, (0.0, 0.0, side), atol=1e-12)


def test_the_proxy_rides_a_surface_that_moves_under_a_pressing_tip():
    box = _box("muscle")
    surfaces = SurfaceSet({"box": box})
    probe = Probe(surfaces)
    top = np.array([0.003, -0.004, 0.02])
    for z in np.arange(0.002, -0.0011, -STEP_M):
        contact = probe.step(top + (0.0, 0.0, z))
    assert contact.touching
    first = contact.proxy.copy()
    k = _k("muscle")
    shift = np.zeros(3)
    for step in range(1, 80):
        # The organ rises and drifts sideways; the hand follows it, still 1 mm deep.
        shift = np.array([0.0003, 0.0001, 0.0002]) * step
        surfaces.update({"box": box.vertices + shift})
        contact = probe.step(top + shift + (0.0, 0.0, -0.001))
        assert contact.touching
        np.testing.assert_allclose(contact.proxy, first + shift, atol=1e-12)
        np.testing.assert_allclose(contact.force, (0.0, 0.0, k * 0.001), atol=1e-9)


def test_a_surface_sweeping_over_a_still_tip_catches_it():
    box = _box("muscle")
    surfaces = SurfaceSet({"box": box})
    probe = Probe(surfaces)
    tip = np.array([0.001, 0.002, 0.022])  # 2 mm above the top face
    assert not probe.step(tip).touching
    for step in range(1, 6):
        # 1 mm per frame: faster than any breathing organ, and far beyond one tick's worth.
        surfaces.update({"box": box.vertices + (0.0, 0.0, 0.001 * step)})
        contact = probe.step(tip)
    assert contact.touching
    np.testing.assert_allclose(contact.proxy, (0.001, 0.002, 0.025), atol=1e-12)
    np.testing.assert_allclose(contact.force, (0.0, 0.0, _k("muscle") * 0.003), atol=1e-9)


def test_a_moving_lung_carries_the_contact_with_it(organs):
    lung = organs["lung_L"]
    surfaces = SurfaceSet({"lung_L": lung})
    centroid, normal, face = _press_site(surfaces, "lung_L")
    probe = Probe(surfaces)
    for d in np.arange(-0.002, 0.0021, STEP_M):
        contact = probe.step(centroid - d * normal)
    barycentric = contact.barycentric.copy()
    rest = lung.vertices
    for step in range(1, 60):
        # A breath-like swelling about the lung's centre.
        scale = 1.0 + 0.0005 * step
        moved = rest.mean(axis=0) + (rest - rest.mean(axis=0)) * scale
        surfaces.update({"lung_L": moved})
        target = moved[lung.faces[face - surfaces.organ_faces("lung_L")[0]]].T @ barycentric
        contact = probe.step(target - 0.002 * normal)
        assert contact.touching and contact.face == face
        np.testing.assert_allclose(contact.barycentric, barycentric, atol=1e-9)
        np.testing.assert_allclose(contact.proxy, target, atol=1e-9)


def test_static_friction_holds_the_proxy_and_dynamic_friction_trails_it():
    surfaces = SurfaceSet({"box": _box("muscle")})
    probe = Probe(surfaces)
    start = np.array([0.0, 0.0, 0.022])
    for z in np.arange(0.0, 0.0041, STEP_M):  # to 2 mm deep
        contact = probe.step(start - (0.0, 0.0, z))
    entry = contact.proxy.copy()
    feel = TISSUE_FEEL["muscle"]
    depth = 0.002
    # Within the static cone (0.35 x 2 mm = 0.7 mm): the proxy does not move.
    for x in np.arange(0.0, 0.0005, 0.00005):
        contact = probe.step(entry + (x, 0.0, -depth))
    np.testing.assert_allclose(contact.proxy, entry, atol=1e-15)
    # Far outside it: the proxy slides, trailing the tip by the dynamic cone.
    for x in np.arange(0.0005, 0.01, 0.0002):
        contact = probe.step(entry + (x, 0.0, -depth))
    tangential, normal_force = -contact.force[0], contact.force[2]
    assert normal_force == pytest.approx(_k("muscle") * depth, rel=1e-9)
    assert tangential / normal_force == pytest.approx(feel.dynamic_friction, rel=1e-6)


def test_a_concave_crease_holds_the_proxy_on_both_faces():
    # Floor (z = 0, normal +z) and wall (y = 0, normal +y) meeting along the x axis.
    vertices = np.array([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0], [0.02, 0.03, 0.0], [-0.02, 0.03, 0.0],
                         [-0.02, 0.0, 0.03], [0.02, 0.0, 0.03]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 5], [0, 5, 1]])
    corner = TouchableMesh(vertices, faces, "lung", closed=False)
    surfaces = SurfaceSet({"corner": corner})
    probe = Probe(surfaces, feel=_frictionless("lung"))
    start, end = np.array([0.001, 0.01, 0.004]), np.array([0.001, -0.002, -0.003])
    for alpha in np.linspace(0.0, 1.0, 60):
        contact = probe.step(start + alpha * (end - start))
    assert contact.touching
    k = _k("lung")
    np.testing.assert_allclose(contact.proxy, (0.001, 0.0, 0.0), atol=2e-6)
    np.testing.assert_allclose(contact.force, k * (contact.proxy - end), atol=1e-12)
    assert contact.force[1] > 0 and contact.force[2] > 0
    assert np.linalg.norm(contact.force) == pytest.approx(k * np.hypot(0.002, 0.003), rel=1e-3)


def test_a_stylus_put_down_just_inside_an_organ_starts_on_its_surface():
    surfaces = SurfaceSet({"box": _box("cartilage")})
    probe = Probe(surfaces)
    contact = probe.step((0.004, 0.001, 0.0195))  # 0.5 mm under the top face
    assert contact.touching
    np.testing.assert_allclose(contact.proxy, (0.004, 0.001, 0.02), atol=1e-12)
    np.testing.assert_allclose(contact.force, (0.0, 0.0, _k("cartilage") * 0.0005), atol=1e-9)


def test_lifting_releases_the_probe():
    surfaces = SurfaceSet({"box": _box()})
    probe = Probe(surfaces)
    probe.step((0.0, 0.0, 0.0195))
    released = probe.step((0.0, 0.0, 0.0195), engaged=False)
    assert not released.touching and not released.engaged and not released.force.any()
    assert released.organ == -1 and released.tissue is None
    # Put down again deep inside (beyond the snap reach): no surface nearby, nothing felt.
    assert not probe.step((0.0, 0.0, 0.0)).touching


def test_the_pseudo_haptic_display_point_lags_by_the_tissue_factor():
    surfaces = SurfaceSet({"box": _box("bone")})
    probe = Probe(surfaces)
    for z in np.arange(0.002, -0.0021, -STEP_M):
        contact = probe.step((0.0, 0.0, 0.02 + z))
    lag = TISSUE_FEEL["bone"].lag
    np.testing.assert_allclose(contact.display, (0.0, 0.0, 0.018 + lag * 0.002), atol=1e-12)


def test_the_probe_checks_its_arguments():
    surfaces = SurfaceSet({"box": _box()})
    probe = Probe(surfaces)
    with pytest.raises(ValueError, match=r"tip must have shape \(3,\); shape is \(2,\)"):
        probe.step((0.0, 0.0))
    with pytest.raises(ValueError, match="velocity must be finite"):
        probe.step((0.0, 0.0, 0.0), (np.nan, 0.0, 0.0))
    with pytest.raises(TypeError, match="surfaces must be a SurfaceSet"):
        Probe({"box": _box()})


def _compare_with_the_twin(mesh: TouchableMesh, path, moves=None):
    surfaces = SurfaceSet({"m": mesh})
    probe = Probe(surfaces)
    a = surfaces.arrays
    twin = ref.ReferenceProbe(a["vertices"][0], a["faces"], a["face_tissue"], a["two_sided"], tissue_table(),
                              LIMITS.as_array())
    touching = 0
    for i, (tip, velocity, engaged) in enumerate(path):
        if moves is not None and i % 5 == 0 and i:
            moved = mesh.vertices + moves(i)
            surfaces.update({"m": moved})
            twin.move_surface(moved)
        got = probe.step(tip, velocity, engaged=engaged)
        want = twin.step(tip, velocity, engaged)
        assert got.touching == want["touching"], f"tick {i}"
        np.testing.assert_allclose(got.proxy, want["proxy"], atol=1e-9, err_msg=f"tick {i}")
        np.testing.assert_allclose(got.force, want["force"], atol=1e-7, err_msg=f"tick {i}")
        touching += got.touching
    return touching


def _wander(rng, start, n, scale=0.001, pull=None):
    tip = np.array(start, dtype=float)
    path = []
    for i in range(n):
        step = rng.normal(size=3) * scale + (pull if pull is not None else 0.0)
        tip = tip + step
        path.append((tip.copy(), step / 0.001, i % 97 != 96))
    return path


def test_the_probe_matches_its_twin_on_a_sphere_with_friction():
    rng = np.random.default_rng(11)
    path = _wander(rng, (0.0, 0.0, 0.035), 250, pull=np.array([0.0, 0.0, -0.0004]))
    assert _compare_with_the_twin(_sphere("lung", subdivisions=1), path) > 50


def test_the_probe_matches_its_twin_on_a_moving_box():
    rng = np.random.default_rng(12)
    path = _wander(rng, (0.005, 0.0, 0.023), 250, pull=np.array([0.0001, 0.0, -0.0003]))
    touching = _compare_with_the_twin(_box("cartilage"), path, moves=lambda i: np.array([0.0, 0.0, 0.00002 * i]))
    assert touching > 50


def test_an_untouchable_organ_is_passed_through_and_lets_go_when_hidden():
    plate = _box("bone", extents=(0.04, 0.04, 0.004))
    plate = TouchableMesh(plate.vertices + (0.0, 0.0, 0.03), plate.faces, "bone")  # 28-32 mm, over the lung
    surfaces = SurfaceSet({"rib": plate, "lung": _box("lung")})  # the lung's top face at 20 mm
    probe = Probe(surfaces)
    probe.set_touchable(["lung"])  # the ribs are hidden: the stylus goes through them to the lung
    for z in np.arange(0.035, 0.0179, -STEP_M):
        contact = probe.step((0.0, 0.0, z))
    assert contact.organ_id == "lung" and contact.depth == pytest.approx(0.002)
    probe = Probe(surfaces)
    for z in np.arange(0.035, 0.0309, -STEP_M):
        contact = probe.step((0.0, 0.0, z))
    assert contact.organ_id == "rib"
    probe.set_touchable(["lung"])
    contact = probe.step((0.0, 0.0, 0.031))
    assert not contact.touching and not contact.force.any()
