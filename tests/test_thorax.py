"""The breathing thorax, checked the way a physiology teacher would: everything recomputed from the
deformed meshes (positions() and faces), never read back from the pattern."""

from __future__ import annotations

import math

import numpy as np
import pytest

from anatomy import kinematics
from anatomy import thorax as thorax_module
from anatomy.cage import fit_rigid
from anatomy.geometry import build_geometry
from anatomy.geometry.meshing import signed_volume
from anatomy.geometry.spatial import TriangleIndex, winding_numbers
from anatomy.rotations import rotation_vector
from anatomy.soft import Combined, DiaphragmCoupler
from anatomy.thorax import DEFAULT_MATERIALS, LUNG_IDS, Thorax, build_thorax
from anatomy.triangulation_fit import apply_flips, read_shipped_flips


@pytest.fixture(scope="module")
def thorax() -> Thorax:
    return build_thorax()


def lung_volume_ml(thorax: Thorax) -> float:
    return 1e6 * sum(signed_volume(thorax.positions(i), thorax.organs[i].faces) for i in ("lung_L", "lung_R"))


def breathe(thorax: Thorax, seconds: float, dt: float = 1 / 60):
    """Advance, yielding after every frame."""
    for _ in range(int(round(seconds / dt))):
        thorax.advance(dt)
        yield


def measured_rib_rotation(thorax: Thorax, side: str, number: int) -> tuple[float, float]:
    organ_id = f"rib_{'L' if side == 'left' else 'R'}{number:02d}"
    rest = thorax.organs[organ_id].vertices
    pose = fit_rigid(rest, thorax.positions(organ_id))
    return kinematics.rib_rotation_components(side, pose.rotation)


def test_rib_rotations_at_tlc_reproduce_table_3_1(thorax):
    thorax.set_inspiration(1.0)
    table = kinematics.rib_motion_table()
    for side in ("left", "right"):
        for number in range(1, 13):
            pump, bucket = measured_rib_rotation(thorax, side, number)
            expected = table[(side, number)]
            assert pump == pytest.approx(expected.pump_tlc_deg, abs=0.1), (side, number)
            assert bucket == pytest.approx(expected.bucket_tlc_deg, abs=0.1), (side, number)
            assert thorax.rib_rotation(side, number) == pytest.approx((pump, bucket), abs=1e-6)
    thorax.set_pattern("quiet")


def test_frc_lungs_enclose_a_plausible_volume(thorax):
    thorax.set_inspiration(0.0)
    volume = lung_volume_ml(thorax)
    assert 2000 <= volume <= 3500
    assert thorax.readouts()["lung_volume_ml"] == pytest.approx(volume, rel=1e-9)
    thorax.set_pattern("quiet")


def test_a_quiet_breath_moves_its_tidal_volume_and_the_tendon_1_5_to_2_1_cm(thorax):
    thorax.set_pattern("quiet")
    period = thorax.pattern.period_s
    for _ in breathe(thorax, period):  # one breath to settle into the rhythm
        pass
    volumes, excursions = [], []
    for _ in breathe(thorax, period):
        volumes.append(lung_volume_ml(thorax))
        excursions.append(thorax.readouts()["diaphragm_excursion_mm"])
    tidal = thorax.pattern.params["tidal_volume_ml"]
    assert max(volumes) - min(volumes) == pytest.approx(tidal, rel=0.10)
    assert 15.0 <= max(excursions) - min(excursions) <= 21.0


def test_a_deep_breath_moves_the_tendon_more_than_5_cm(thorax):
    thorax.set_pattern("deep")
    assert thorax.pattern.params["tidal_volume_ml"] >= 2500
    excursions = [thorax.readouts()["diaphragm_excursion_mm"] for _ in breathe(thorax, thorax.pattern.period_s, 1 / 30)]
    assert max(excursions) - min(excursions) > 50.0
    thorax.set_pattern("quiet")


def test_a_deep_breath_takes_more_volume_as_the_dome_descends_as_a_piston(thorax):
    # Bent about its margin as a cone all the way, the diaphragm left a held 3 L breath at 2,102 ml, with the
    # domes at their 100 mm limit; for 30 mm of a deep breath the dome proper now descends as a piston
    # (2,324 ml while the lungs' costal band stayed bound where it was and the piston was tapered over
    # 5-30 mm from it; 2,397 ml with the band sliding down the wall and the taper over 4-18 mm).
    thorax.set_pattern("deep")
    thorax.set_inspiration(3000.0 / thorax.pattern.volumes.ic_ml)
    assert lung_volume_ml(thorax) - thorax.readouts()["model_frc_volume_ml"] >= 2360.0
    thorax.set_pattern("quiet")


def test_the_piston_is_held_back_by_the_lungs_costal_vertices_that_cannot_slide_down(thorax):
    lungs, coupler = thorax.lungs, thorax.diaphragm
    glide = lungs.glide
    held = lungs.held_costal_points(coupler.PISTON_DESCENT_M)
    short = glide.down.longest * glide.step_m < lungs.HELD_SHARE * glide.taper * coupler.PISTON_DESCENT_M
    assert 0 < len(held) == short.sum() < len(glide.rows) / 2
    np.testing.assert_array_equal(held, lungs.mesh.vertices[glide.rows[short]])
    # None of the piston within 5 mm of them, all of the rest's share past 20 mm, linearly between.
    low, high = coupler.PISTON_HELD_M
    rest = thorax.organs["diaphragm"].vertices[coupler.free]
    distance = np.linalg.norm(rest[:, None, :] - held[None, :, :], axis=2).min(axis=1)
    near = distance < high
    assert near.sum() > 20 and (coupler._unheld_share[near] > 0.5).sum() > 10
    np.testing.assert_allclose(coupler._piston_share,
                               coupler._unheld_share * np.clip((distance - low) / (high - low), 0.0, 1.0),
                               rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"points: expected finite \(N, 3\) positions, got shape \(3,\)"):
        coupler.hold_piston_near(np.zeros(3))


def test_past_the_cone_the_dome_proper_descends_with_the_tendon(thorax):
    coupler = thorax.diaphragm
    cone, piston = coupler.CONE_DESCENT_M, coupler.PISTON_DESCENT_M
    descents = (-0.04, 0.0, cone, cone + piston / 2, cone + piston, cone + piston + 0.01)
    assert [coupler.cone_share_m(d) for d in descents] == pytest.approx(
        [-0.04, 0.0, cone, cone, cone, cone + 0.01])
    organ = thorax.organs["diaphragm"]
    share = np.full(len(organ.vertices), np.nan)
    share[coupler.free] = coupler._piston_share
    assert 0.0 <= np.nanmin(share) and np.nanmax(share) <= 1.0
    # Most of the dome proper takes at least half the piston and much of it all (less near the lungs' costal
    # face and the crura); the ring beside the costal margin none (beside the crura it is the cone's own).
    dome = np.setdiff1d(organ.vertex_sets["dome"], coupler.sponsors)
    assert len(dome) > 1000 and np.mean(share[dome] >= 0.5) > 0.6 and np.mean(share[dome] == 1.0) > 0.15
    margin = np.setdiff1d(coupler.sponsors, coupler.tendon)
    costal_margin = np.concatenate([indices for carrier, indices, _ in coupler.groups
                                    if thorax.organs[carrier].group != "spine"])
    edges = np.vstack([organ.faces[:, [0, 1]], organ.faces[:, [1, 2]], organ.faces[:, [2, 0]]])
    beside = np.setdiff1d(edges[np.isin(edges[:, 0], costal_margin), 1], coupler.sponsors)
    assert len(beside) > 100 and np.mean(share[beside] == 0.0) > 0.5 and (share[beside] <= 0.05).all()
    # Within the cone's stretch the muscle bends to the whole tendon pose; in the piston's, to a pose short of
    # it, and the dome proper makes up the difference: each of its vertices sinks, past where the cone
    # alone would put it, by as much as the tendon's pose sinks that point past the cone's.
    same_full, same_cone = coupler.carrier_poses(cone, cone, 0.0)
    assert same_cone is same_full
    tendon, cone_pose = coupler.carrier_poses(cone + piston, cone + piston, 0.0)
    assert tendon.translation[2] < cone_pose.translation[2] - 0.01
    # A coupler of its own, so the model's stays as it is.
    fresh = DiaphragmCoupler(organ, thorax.organs, DEFAULT_MATERIALS["diaphragm"])
    deformable = {carrier: thorax.organs[carrier].vertices
                  for carrier, _, follower in fresh.groups if follower is not None}
    fresh.step(cone_pose, {}, deformable)
    as_cone = fresh.base.copy()
    fresh.step(tendon, {}, deformable, cone=cone_pose)
    whole = np.flatnonzero(share == 1.0)
    rest = organ.vertices[whole]
    np.testing.assert_allclose(fresh.base[whole, 2] - as_cone[whole, 2],
                               tendon.apply(rest)[:, 2] - cone_pose.apply(rest)[:, 2], rtol=0, atol=1e-9)
    # (Least near the front, where the tendon hinges: its pitch spares its front.)
    sunk = as_cone[whole, 2] - fresh.base[whole, 2]
    assert np.median(sunk) > 0.25 * piston and sunk.max() > 0.75 * piston
    # The margin stays on its carriers whatever the piston does.
    np.testing.assert_array_equal(fresh.base[margin], as_cone[margin])


def _inner_wall(thorax: Thorax) -> TriangleIndex:
    wall_ids = [i for i, o in thorax.organs.items() if o.group in ("ribs", "cartilages", "intercostals", "sternum")]
    vertices, faces, offset = [], [], 0
    for organ_id in wall_ids:
        vertices.append(thorax.positions(organ_id))
        faces.append(thorax.organs[organ_id].faces + offset)
        offset += len(vertices[-1])
    return TriangleIndex(np.vstack(vertices), np.vstack(faces), cell=0.01)


@pytest.mark.parametrize("fraction", [-0.31, -0.2, 0.0, 0.15, 0.3, 0.6, 1.0])
def test_lungs_stay_against_the_moving_chest_wall(thorax, fraction):
    thorax.set_inspiration(fraction)
    wall = _inner_wall(thorax)
    for organ_id in ("lung_L", "lung_R"):
        organ = thorax.organs[organ_id]
        costal = np.asarray(organ.vertex_sets["costal"])
        positions = thorax.positions(organ_id)
        distance, closest, _ = wall.closest(positions[costal], 0.05)
        assert np.isfinite(distance).all()
        assert distance.max() <= 0.005, f"{organ_id}: a gap of {1000 * distance.max():.1f} mm at f={fraction}"
        # Outside the wall means past it, away from the cavity: how far along the lung's own outward
        # normal the vertex lies beyond the closest wall point. (The whole distance, counted whenever that
        # component is positive, jumped between 0 and 2.5 mm for a 0.03 mm move of a vertex beside a
        # rib's edge, its normal nearly square to the rib.)
        normals = _vertex_normals(positions, organ.faces)[costal]
        beyond = np.einsum("ij,ij->i", positions[costal] - closest, normals)
        assert beyond.max() <= 0.002, f"{organ_id}: {1000 * beyond.max():.1f} mm past the wall at f={fraction}"
    thorax.set_pattern("quiet")


@pytest.mark.parametrize("fraction", [-0.31, 1.0])
def test_the_cartilages_and_intercostal_sheets_never_fold_from_residual_volume_to_tlc(thorax, fraction):
    thorax.set_inspiration(fraction)
    for organ_id in thorax.deformable_ids:
        organ = thorax.organs[organ_id]
        if organ.group not in ("cartilages", "intercostals"):
            continue
        flipped = inverted_faces(organ.vertices, thorax.positions(organ_id), organ.faces)
        assert not len(flipped), f"{organ_id}: {len(flipped)} triangles inverted at f={fraction}"
    thorax.set_pattern("quiet")


def test_below_frc_the_lungs_lower_faces_glide_up_the_pleura_and_in_a_deep_breath_down_it(thorax):
    # The dome rises past the sinking wall on expiration: the band above the lung's base slides up, most
    # at the base. On inspiration the dome falls away and the bound pose already fits, until the dome
    # proper sinks as a piston: then the band slides down the wall with it, as far as its paths go.
    glide = thorax.lungs.glide
    thorax.set_inspiration(-0.2)
    rise = thorax.lungs.last_glide
    assert (rise > 0).all() and rise.max() > 0.015
    lowest = glide.taper > 0.9
    assert rise[lowest].mean() > 2 * rise[glide.taper < 0.3].mean()
    thorax.set_inspiration(0.1)
    assert (thorax.lungs.last_glide == 0).all(), "within the cone's stretch nothing slides"
    thorax.set_inspiration(0.857)
    slide = thorax.lungs.last_glide
    assert (slide <= 0).all() and slide.min() < -0.01
    assert (-slide <= glide.down.longest * glide.step_m + 1e-12).all()
    assert -slide[lowest].mean() > 2 * -slide[glide.taper < 0.3].mean()
    thorax.set_pattern("quiet")


def _vertex_normals(vertices, faces):
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(out, faces[:, k], normal)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def inverted_faces(rest: np.ndarray, now: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces turned over relative to the surface around them: a fold, not a bend.

    A triangle's rest normal is carried by the best rotation (Kabsch) of the edges around its corners;
    the triangle is inverted when its current normal points against that. A bending surface (the dome
    whose front slope turns to face backward as the tendon sinks below the xiphoid) turns its normals
    with its neighbourhood and passes; a fold turns one strip of triangles against the surface beside it.
    """
    faces = np.asarray(faces)
    edges = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    both = np.vstack([edges, edges[:, ::-1]])
    d_rest = rest[both[:, 1]] - rest[both[:, 0]]
    d_now = now[both[:, 1]] - now[both[:, 0]]
    per_vertex = np.zeros((len(rest), 3, 3))
    np.add.at(per_vertex, both[:, 0], np.einsum("ei,ej->eij", d_rest, d_now))
    covariance = per_vertex[faces].sum(axis=1)
    u, _, vt = np.linalg.svd(covariance)
    reflection = np.sign(np.linalg.det(np.einsum("fij,fjk->fik", u, vt)))
    u[:, :, 2] *= reflection[:, None]
    rotation = np.einsum("fij,fjk->fik", u, vt).transpose(0, 2, 1)
    rest_normal = np.cross(rest[faces[:, 1]] - rest[faces[:, 0]], rest[faces[:, 2]] - rest[faces[:, 0]])
    now_normal = np.cross(now[faces[:, 1]] - now[faces[:, 0]], now[faces[:, 2]] - now[faces[:, 0]])
    carried = np.einsum("fij,fj->fi", rotation, rest_normal)
    return np.flatnonzero(np.einsum("fi,fi->f", carried, now_normal) <= 0)


def test_the_fold_detector_sees_a_fold_and_passes_a_bend():
    # A strip of squares along x, bent through 150 degrees about the y axis: no fold.
    xs = np.linspace(0.0, 1.0, 11)
    grid = np.array([(x, y, 0.0) for x in xs for y in (0.0, 0.1)])
    faces = np.array([f for i in range(10) for f in ((2 * i, 2 * i + 2, 2 * i + 1), (2 * i + 1, 2 * i + 2, 2 * i + 3))])
    angle = np.radians(150.0) * xs / xs[-1]
    bent = np.array([(np.sin(a) / np.radians(150.0), y, (1 - np.cos(a)) / np.radians(150.0))
                     for a in angle for y in (0.0, 0.1)])
    assert len(inverted_faces(grid, bent, faces)) == 0
    # Push one column of vertices past its neighbour: the two triangles between them fold over.
    folded = grid.copy()
    folded[10:12, 0] = 0.35
    assert set(inverted_faces(grid, folded, faces).tolist()) == {8, 9}


# Besides RV and TLC, the fractions lie between the ones the lungs' triangulation is fitted to (RV + 0.05 k),
# so the fit is checked where it did not look: no soft organ folds anywhere upright, nor supine (issue 3;
# with one hemidiaphragm paralysed, or all of a quiet breath on the diaphragm or the rib cage, the lungs
# need the fold guard, below, and the heart and the diaphragm still fold at a few fractions).
STYLES_THAT_HOLD = {"upright": {}, "supine": {"posture": "supine"}}
_ABOVE_FRC = [0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.36, 0.45, 0.6, 0.7, 0.8, 0.86, 0.94, 1.0]


@pytest.mark.parametrize(("style", "fraction"),
                         [("upright", f) for f in [-0.314, -0.28, -0.25, -0.2, -0.15, -0.1] + _ABOVE_FRC]
                         + [("supine", f) for f in [-0.12, -0.1, -0.05] + _ABOVE_FRC])
def test_soft_organs_stay_closed_and_uninverted(thorax, style, fraction):
    thorax.set_pattern("quiet", **STYLES_THAT_HOLD[style])
    thorax.set_inspiration(fraction)
    for organ_id in thorax.deformable_ids:
        organ = thorax.organs[organ_id]
        now = thorax.positions(organ_id)
        assert np.isfinite(now).all(), organ_id
        flipped = inverted_faces(organ.vertices, now, organ.faces)
        assert not len(flipped), f"{organ_id}: {len(flipped)} triangles inverted at f={fraction} ({style})"
        if organ.closed:
            assert signed_volume(now, organ.faces) > 0
    thorax.set_pattern("quiet")


# With one hemidiaphragm paralysed, or all of a quiet breath on the diaphragm or on the rib cage, the fitted
# triangulation still let a lung or heart triangle turn over at these fractions; the fold guards mend them
# as they happen.
_MENDED = {"paralysis left": ({"paralysis": "left"}, [-0.314, -0.274, -0.174]),
           "paralysis right": ({"paralysis": "right"}, [-0.314, -0.274, -0.174]),
           "all diaphragm": ({"ribcage_share": 0.0}, [-0.314, -0.294, -0.274, 0.406, 0.446]),
           "all rib cage": ({"ribcage_share": 1.0}, [-0.314, -0.294])}


def _soft_folds(thorax: Thorax, fraction: float) -> dict:
    thorax.set_inspiration(fraction)
    return {i: inverted_faces(thorax.organs[i].vertices, thorax.positions(i), thorax.organs[i].faces).tolist()
            for i in thorax.deformable_ids}


@pytest.mark.parametrize(("style", "fraction"), [(s, f) for s, (_, fs) in _MENDED.items() for f in fs])
def test_the_fold_guards_keep_the_soft_organs_unfolded_in_the_other_breathing_styles(thorax, style, fraction):
    thorax.set_pattern("quiet", **_MENDED[style][0])
    guards = (thorax.lungs.fold_guard, thorax.diaphragm.fold_guard, thorax.heart_fold_guard,
              thorax.imprint_fold_guard)
    assert all(g is not None and len(g.watch) > 0 for g in guards)
    thorax.lungs.fold_guard = thorax.diaphragm.fold_guard = thorax.heart_fold_guard = None
    thorax.imprint_fold_guard = None
    try:
        unguarded = _soft_folds(thorax, fraction)
    finally:
        (thorax.lungs.fold_guard, thorax.diaphragm.fold_guard, thorax.heart_fold_guard,
         thorax.imprint_fold_guard) = guards
    assert any(unguarded.values()), "without the guards nothing folded here: the test shows nothing"
    assert _soft_folds(thorax, fraction) == {i: [] for i in thorax.deformable_ids}, f"f={fraction} ({style})"
    thorax.set_pattern("quiet")


def test_a_held_pose_is_walked_to_in_steps_a_breath_could_take(thorax, monkeypatch):
    # Jumped to in one solve from f = 0.226 with the right side paralysed (fresh from FRC), residual volume
    # with all of the breath on the diaphragm kept five right-lung triangles turned over.
    solved = []
    solve = Thorax._solve

    def recording(self, volume, settle, dt=0.0):
        solved.append((volume, settle))
        return solve(self, volume, settle, dt)

    thorax.set_pattern("quiet", paralysis="right")
    thorax.set_inspiration(0.226)
    thorax.set_pattern("quiet", ribcage_share=0.0)
    monkeypatch.setattr(Thorax, "_solve", recording)
    thorax.set_inspiration(-0.314)
    ic = thorax.pattern.volumes.ic_ml
    volumes = [0.226 * ic] + [v for v, _ in solved]
    # A frame per step on the way; only the held volume is settled.
    assert [settle for _, settle in solved] == [False] * (len(solved) - 1) + [True]
    assert len(solved) == math.ceil((0.226 + 0.314) / thorax_module.HOLD_STEP - 1e-9) == 11
    assert max(abs(np.diff(volumes))) <= thorax_module.HOLD_STEP * ic + 1e-9
    assert volumes[-1] == -0.314 * ic
    assert _soft_folds(thorax, -0.314) == {i: [] for i in thorax.deformable_ids}
    # From TLC supine (a larger inspiratory capacity), the walk starts at this pattern's TLC.
    monkeypatch.undo()
    thorax.set_pattern("quiet", posture="supine")
    thorax.set_inspiration(1.0)
    thorax.set_pattern("quiet")
    solved.clear()
    monkeypatch.setattr(Thorax, "_solve", recording)
    thorax.set_inspiration(0.9)
    ic = thorax.pattern.volumes.ic_ml
    assert [round(v, 6) for v, _ in solved] == [round(0.95 * ic, 6), round(0.9 * ic, 6)]
    monkeypatch.undo()
    thorax.set_pattern("quiet")


def test_a_held_pose_does_not_depend_on_the_breathing_style_before_it(thorax):
    # The volume feedback of the right side paralysed, carried into all of a breath on the diaphragm, held
    # both domes 100 mm up at residual volume, and right-lung triangles folded.
    shapes = []
    for style, fraction in (({"paralysis": "right"}, -0.174), ({}, 0.0)):
        thorax.set_pattern("quiet", **style)
        thorax.set_inspiration(fraction)
        thorax.set_pattern("quiet", ribcage_share=0.0)
        thorax.set_inspiration(-0.314)
        shapes.append({i: thorax.positions(i) for i in ("lung_L", "lung_R", "diaphragm")})
        assert _soft_folds(thorax, -0.314) == {i: [] for i in thorax.deformable_ids}, style
    # (Where the heart's fold guards mend it, a few of its vertices differ by up to 7 mm between the two ways.)
    for organ_id, after_paralysis in shapes[0].items():
        np.testing.assert_allclose(after_paralysis, shapes[1][organ_id], rtol=0, atol=5e-4, err_msg=organ_id)
    thorax.set_pattern("quiet")


def test_a_diaphragm_vertex_a_hair_from_the_costal_margin_rides_it(thorax):
    diaphragm = thorax.diaphragm
    rest = diaphragm.organ.vertices
    attached = np.concatenate([np.asarray(v) for v in diaphragm.organ.attachments.values()])
    muscle = np.setdiff1d(np.arange(len(rest)), np.concatenate([attached, diaphragm.tendon]))
    gap = np.linalg.norm(rest[muscle][:, None] - rest[attached][None], axis=2).min(axis=1)
    close = muscle[gap < diaphragm.MARGIN_SNAP_M]
    assert len(close) == 3
    assert set(close.tolist()) <= set(diaphragm.sponsors.tolist())
    assert not set(close.tolist()) & set(diaphragm.free.tolist())
    # The sliver beside cartilage 7 that such a vertex made turned over with the right side paralysed.
    thorax.set_pattern("quiet", paralysis="right")
    for fraction in (0.17, 0.21, 0.25):
        thorax.set_inspiration(fraction)
        assert not len(inverted_faces(rest, thorax.positions("diaphragm"), diaphragm.organ.faces)), fraction
    thorax.set_pattern("quiet")


def test_the_built_in_thorax_breathes_the_shipped_lung_flips(thorax):
    shipped = read_shipped_flips(thorax_module.SHIPPED_LUNG_FLIPS, thorax.lung_mesh_key)
    # Otherwise the thorax fits flips of its own, which may fold where these do not: rewrite the file with
    # `ribcage fit-lungs` after changing the procedural geometry, and see that the fold tests still pass.
    assert shipped is not None, f"{thorax_module.SHIPPED_LUNG_FLIPS.name} was written for other meshes"
    assert thorax.lung_flips == tuple(shipped)
    assert len(shipped) > 0


def test_the_lungs_are_their_generated_meshes_with_the_fitted_flips_inside_each_lobe(thorax):
    generated = build_geometry()
    assert len(thorax.lung_flips) > 0
    fitted = apply_flips(Combined.of(generated, LUNG_IDS).faces, thorax.lung_flips)
    assert (fitted == Combined.of(thorax.organs, LUNG_IDS).faces).all()
    for organ_id in LUNG_IDS:
        organ, before = thorax.organs[organ_id], generated[organ_id]
        assert (organ.vertices == before.vertices).all()
        assert (organ.face_regions == before.face_regions).all()
        edges = np.sort(np.vstack([organ.faces[:, [0, 1]], organ.faces[:, [1, 2]], organ.faces[:, [2, 0]]]), axis=1)
        _, uses = np.unique(edges, axis=0, return_counts=True)
        assert (uses == 2).all(), f"{organ_id} is no longer closed"
        assert abs(signed_volume(organ.vertices, organ.faces) - signed_volume(before.vertices, before.faces)) < 2e-6


@pytest.mark.parametrize("fraction", [-0.31, -0.2, 0.45, 0.6, 0.8, 1.0])
def test_the_diaphragm_bends_without_folding_from_residual_volume_to_tlc(thorax, fraction):
    thorax.set_inspiration(fraction)
    organ = thorax.organs["diaphragm"]
    flipped = inverted_faces(organ.vertices, thorax.positions("diaphragm"), organ.faces)
    assert not len(flipped), f"{len(flipped)} diaphragm triangles inverted at f={fraction}"
    thorax.set_pattern("quiet")


def _deepest_inside_mm(vertices, faces, points) -> float:
    """How far the deepest of ``points`` lies inside the closed mesh, mm (0 if none is inside)."""
    inside = winding_numbers(points, vertices, faces) > 0.5
    if not inside.any():
        return 0.0
    return 1000.0 * float(TriangleIndex(vertices, faces, cell=0.01).closest(points[inside], 0.2)[0].max())


@pytest.mark.parametrize("fraction", [-0.31, 0.15, 0.6, 1.0])
def test_the_heart_rides_the_diaphragm_and_neither_it_nor_the_lungs_enter_it(thorax, fraction):
    thorax.set_inspiration(fraction)
    heart = thorax.organs["heart"]
    now = thorax.positions("heart")
    assert not len(inverted_faces(heart.vertices, now, heart.faces)), f"the heart folds at f={fraction}"
    assert signed_volume(now, heart.faces) > 0
    diaphragm = thorax.positions("diaphragm")
    assert _deepest_inside_mm(now, heart.faces, diaphragm) <= 1.0, f"f={fraction}"
    # The underside stays on the diaphragm as it tilts and bends.
    underside = now[heart.vertex_sets["on_tendon"]]
    gap = TriangleIndex(diaphragm, thorax.organs["diaphragm"].faces, cell=0.01).closest(underside, 0.05)[0]
    assert np.nanmax(gap) <= 0.003, f"the heart's underside is {1000 * np.nanmax(gap):.1f} mm off, f={fraction}"
    # The lungs' faces on the heart are bound to it; below FRC, where the heart's front rises past the lungs'
    # anterior borders on the sinking chest wall (16 mm into it at residual volume), it takes their imprint.
    # Its lower rim, riding the diaphragm, does not give, and at residual volume the lungs beside it stay up
    # to 6 mm inside.
    allowed = 4.0 if fraction >= 0.0 else 6.5
    for organ_id in ("lung_L", "lung_R"):
        depth = _deepest_inside_mm(now, heart.faces, thorax.positions(organ_id))
        assert depth <= allowed, f"{organ_id} is {depth:.1f} mm inside the heart at f={fraction}"
    thorax.set_pattern("quiet")


#: Where the rising heart meets the chest wall with no lung between.
HEART_FRONT_NEIGHBOURS = ("sternum_body", "sternum_manubrium", "cartilage_L03", "cartilage_R02")


def _wall_and_heart_overlap_mm(thorax: Thorax) -> tuple[dict[str, float], dict[str, float]]:
    """How deep the vertices of the chest wall and the airway near the heart lie inside it, and how deep
    the heart lies inside each of ``HEART_FRONT_NEIGHBOURS``, mm, per organ."""
    heart = thorax.organs["heart"]
    now = thorax.positions("heart")
    near = TriangleIndex(heart.vertices, heart.faces, cell=0.01)
    wall_in_heart = {}
    for organ_id, organ in thorax.organs.items():
        if organ.group not in thorax_module.HEART_OBSTACLE_GROUPS:
            continue
        rows = np.flatnonzero(near.closest_far(organ.vertices, thorax_module.HEART_DENT_REACH_M)[2] >= 0)
        if len(rows):
            wall_in_heart[organ_id] = _deepest_inside_mm(now, heart.faces, thorax.positions(organ_id)[rows])
    heart_in_wall = {organ_id: _deepest_inside_mm(thorax.positions(organ_id), thorax.organs[organ_id].faces, now)
                     for organ_id in HEART_FRONT_NEIGHBOURS}
    return wall_in_heart, heart_in_wall


@pytest.mark.parametrize("style", thorax_module.FIT_STYLES, ids=lambda style: str(style or "upright"))
def test_at_residual_volume_the_heart_takes_the_chest_wall_s_and_the_bronchi_s_imprint(thorax, style):
    # The domes lift the heart as the wall sinks; carried alone, it went 13.8 mm into the left third costal
    # cartilage, 13.7 mm into the intercostal sheets beside it, 8 mm into the sternum and 9.3 mm into the
    # bronchi (their vertices that deep inside it), and its front 5.4 mm into the sternum's body.
    thorax.set_pattern("quiet", **style)
    thorax.set_inspiration(-thorax.pattern.volumes.erv_ml / thorax.pattern.volumes.ic_ml)
    heart = thorax.organs["heart"]
    assert not len(inverted_faces(heart.vertices, thorax.positions("heart"), heart.faces))
    wall_in_heart, heart_in_wall = _wall_and_heart_overlap_mm(thorax)
    # Upright and supine the heart's lower front takes all of the imprint: faded out over twice the share of
    # the diaphragm's motion, the trachea and the cartilages stayed 2.9-3.0 mm inside it upright (1.6 mm now).
    # With one side paralysed the domes below FRC once moved as the wound-up feedback drove them, and the
    # wall reached 4.6 mm into the heart (right side paralysed); they now move as upright.
    wall_limit = 2.0 if style in STYLES_THAT_HOLD.values() else 3.0
    for organ_id, depth in wall_in_heart.items():
        assert depth <= wall_limit, f"{organ_id}'s vertices are {depth:.1f} mm inside the heart"
    for organ_id, depth in heart_in_wall.items():
        assert depth <= 3.5, f"the heart is {depth:.1f} mm inside {organ_id}"
    thorax.set_pattern("quiet")


@pytest.mark.parametrize("style", thorax_module.FIT_STYLES, ids=lambda style: str(style or "upright"))
def test_from_frc_up_the_chest_wall_and_the_bronchi_stay_out_of_the_heart_untracked(thorax, style):
    # At FRC and above the thorax leaves the wall out of the heart's imprint (it costs 1.7 ms a frame), unless
    # a paralysed dome rises; that holds only while the sinking heart keeps clear of it. Tracked, the wall
    # may stay a fraction of a millimetre in where the heart's held underside gives little (0.24 mm of the
    # trachea at TLC with the left dome paralysed).
    thorax.set_pattern("quiet", **style)
    for fraction in (0.0, 1.0):
        thorax.set_inspiration(fraction)
        wall_in_heart, heart_in_wall = _wall_and_heart_overlap_mm(thorax)
        for organ_id, depth in wall_in_heart.items():
            assert depth <= 0.5, f"at f={fraction} {organ_id}'s vertices are {depth:.2f} mm inside the heart"
        for organ_id, depth in heart_in_wall.items():
            assert depth <= 0.5, f"at f={fraction} the heart is {depth:.2f} mm inside {organ_id}"
    thorax.set_pattern("quiet")


def test_readouts_are_measured_and_exaggeration_is_display_only(thorax):
    thorax.set_inspiration(0.4)
    before = thorax.readouts()
    thorax.exaggeration = 4.0
    after = thorax.readouts()
    for key in ("lung_volume_ml", "diaphragm_excursion_mm", "pleural_pressure_cmh2o"):
        assert after[key] == before[key]
    rest = thorax.organs["lung_R"].vertices
    np.testing.assert_allclose(thorax.display_positions("lung_R") - rest, 4.0 * (thorax.positions("lung_R") - rest))
    thorax.exaggeration = 1.0
    assert before["target_volume_above_frc_ml"] == pytest.approx(0.4 * thorax.pattern.volumes.ic_ml)
    assert before["lung_volume_above_frc_ml"] == pytest.approx(before["target_volume_above_frc_ml"], rel=0.02)
    thorax.set_pattern("quiet")


@pytest.mark.parametrize("side", ["left", "right"])
def test_a_paralysed_hemidiaphragm_rises_all_through_inspiration(thorax, side):
    # Once the healthy dome was at its limit (from f = 0.2-0.25), the rigid tendon at its largest tilt
    # carried the paralysed summit down with it: 4 mm (left) and 10 mm (right) below FRC from there to TLC.
    healthy = "right" if side == "left" else "left"
    diaphragm = thorax.organs["diaphragm"]

    def descent_mm(dome: str) -> float:
        summit = diaphragm.vertex_sets[f"dome_{dome}_apex"]
        return 1000.0 * float((diaphragm.vertices[summit, 2] - thorax.positions("diaphragm")[summit, 2]).mean())

    thorax.set_pattern("quiet", paralysis=side)
    for fraction in (0.05, thorax.pattern.params["tidal_volume_ml"] / thorax.pattern.volumes.ic_ml, 0.3, 0.6, 1.0):
        thorax.set_inspiration(fraction)
        assert descent_mm(side) < 0.0 < descent_mm(healthy), f"f={fraction}"
        assert thorax.readouts()[f"diaphragm_excursion_{side}_mm"] == pytest.approx(descent_mm(side))
    thorax.set_pattern("quiet")


@pytest.mark.parametrize("side", ["left", "right"])
def test_with_one_side_paralysed_the_lungs_hold_more_the_deeper_the_pose(thorax, side):
    # Wound up once the healthy dome was at its limit, the volume feedback drove the paralysed dome the wrong
    # way to its own: with the left side paralysed the lungs held 823 ml above FRC at f = 0.236 and 651 ml
    # at 0.286.
    # Past the tendon's largest tilt the paralysed summit, still rising, dragged the healthy one up with it:
    # from 45.5 mm down at f = 0.143 to 43.6 mm at 0.2, with the left side paralysed.
    thorax.set_pattern("quiet", paralysis=side)
    healthy = "right" if side == "left" else "left"
    volumes, summits = [], []
    for fraction in (-0.314, -0.2, -0.1, 0.0, 0.1, 0.143, 0.2, 0.236, 0.286, 0.4, 0.7, 1.0):
        thorax.set_inspiration(fraction)
        volumes.append(sum(signed_volume(thorax.positions(i), thorax.organs[i].faces) for i in LUNG_IDS))
        readout = thorax.readouts()
        if fraction >= 0.0:
            summits.append((readout[f"diaphragm_excursion_{healthy}_mm"], readout[f"diaphragm_excursion_{side}_mm"]))
    assert np.all(np.diff(volumes) > 1e-6), np.round(1e6 * np.array(volumes))
    healthy_mm, paralysed_mm = np.transpose(summits)
    # (The ribs, lifting the costal margin toward TLC, lift the summits' muscle by half a millimetre.)
    assert np.all(np.diff(healthy_mm) > -1.0), np.round(healthy_mm, 2)
    assert np.all(np.diff(paralysed_mm) < 1.0), np.round(paralysed_mm, 2)
    thorax.set_pattern("quiet")


@pytest.mark.parametrize("side", ["left", "right"])
def test_with_one_side_paralysed_the_tendon_tilts_at_most_40_degrees_and_nothing_under_it_folds(thorax, side):
    # The tendon's small-angle solve once asked for 92 degrees at f = 0.3 and 120 at TLC.
    thorax.set_pattern("quiet", paralysis=side)
    for fraction in (0.15, 0.3, 1.0):
        thorax.set_inspiration(fraction)
        tendon = thorax.diaphragm.tendon
        pose = fit_rigid(thorax.organs["diaphragm"].vertices[tendon], thorax.positions("diaphragm")[tendon])
        roll = np.degrees(abs(rotation_vector(pose.rotation)[1]))
        assert roll <= 40.01, f"{side}, f={fraction}: the tendon rolls {roll:.1f} degrees"
        for organ_id in ("diaphragm", "heart"):
            organ = thorax.organs[organ_id]
            flipped = inverted_faces(organ.vertices, thorax.positions(organ_id), organ.faces)
            assert not len(flipped), f"{side}, f={fraction}: {len(flipped)} {organ_id} triangles inverted"
    thorax.set_pattern("quiet")


def test_bad_arguments_are_clear_errors(thorax):
    with pytest.raises(ValueError, match="out of range"):
        thorax.set_inspiration(1.5)
    with pytest.raises(ValueError, match="unknown organ id 'lung_X'; did you mean"):
        thorax.positions("lung_X")
    with pytest.raises(ValueError, match="dt must be a finite number >= 0"):
        thorax.advance(float("nan"))
    with pytest.raises(ValueError, match="exaggeration must be a number in"):
        thorax.exaggeration = 0.5
    with pytest.raises(ValueError):
        thorax.set_pattern("hiccup")
    with pytest.raises(ValueError, match="pose: 'lung_L' is deformable"):
        thorax.pose("lung_L")
