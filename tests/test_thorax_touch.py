"""A stylus pressing the thorax's soft organs: the dent, the attachments that must not move, recovery."""

from __future__ import annotations

import numpy as np
import pytest

from anatomy import build_thorax
from anatomy.thorax import DENTABLE_IDS, HELD_STEADY_M, MAX_DENT_M, Thorax

FRAME_S = 1 / 60


@pytest.fixture(scope="module")
def thorax() -> Thorax:
    return build_thorax()


@pytest.fixture(autouse=True)
def untouched(thorax):
    """Every test starts and ends unpressed, held at a fifth of the inspiratory capacity, undented."""
    thorax.exaggeration = 1.0
    thorax.set_inspiration(0.2)
    for _ in range(120):  # let the volume feedback finish settling the held pose (to a micrometre)
        thorax.advance(0.0)
    yield
    for key in thorax.pressing:
        thorax.lift(key)
    thorax.exaggeration = 1.0
    thorax.set_pattern("quiet")
    for _ in range(150):
        thorax.advance(0.0)


def outermost(thorax: Thorax, organ_id: str, direction) -> int:
    """The organ's vertex farthest along ``direction`` from its centre (a point on its outer face)."""
    surface = thorax.touch_surfaces([organ_id])[organ_id]
    direction = np.asarray(direction, dtype=float)
    return int(np.argmax((surface - surface.mean(axis=0)) @ direction))


def dent_mm(thorax: Thorax, organ_id: str) -> np.ndarray:
    """Per-vertex distance of the shown organ from its undented surface, in mm."""
    return 1000.0 * np.linalg.norm(thorax.positions(organ_id) - thorax.touch_surfaces([organ_id])[organ_id], axis=1)


def coupler(thorax: Thorax, organ_id: str):
    return thorax.diaphragm if organ_id == "diaphragm" else thorax.lungs


@pytest.mark.parametrize("organ_id, outward", [("lung_R", (1.0, 0.3, -0.2)), ("lung_L", (-1.0, 0.2, 0.0)),
                                               ("diaphragm", (0.7, 0.0, 0.4))])
def test_a_press_dents_the_organ_to_the_tip_and_no_attachment_moves(thorax, organ_id, outward):
    vertex = outermost(thorax, organ_id, outward)
    point = thorax.touch_surfaces([organ_id])[organ_id][vertex]
    push = -0.008 * np.asarray(outward) / np.linalg.norm(outward)
    thorax.press(organ_id, point, push)
    for _ in range(10):
        thorax.advance(0.0)
    dent = dent_mm(thorax, organ_id)
    assert dent[vertex] == pytest.approx(8.0, abs=1e-6)
    result = coupler(thorax, organ_id).last_result
    assert result.conflicts == 0 and result.sponsor_miss == 0.0
    assert coupler(thorax, organ_id).body.max_violation() <= 1e-9
    # The dent is local: a cone around the tip, not the whole organ.
    assert 0 < np.count_nonzero(dent > 0.5) < 0.1 * len(dent)


def test_the_other_organs_surfaces_do_not_move_for_a_press(thorax):
    before = {organ_id: thorax.positions(organ_id) for organ_id in ("lung_L", "diaphragm")}
    vertex = outermost(thorax, "lung_R", (1.0, 0.0, 0.0))
    thorax.press("lung_R", thorax.touch_surfaces(["lung_R"])["lung_R"][vertex], (-0.01, 0.0, 0.0))
    for _ in range(10):
        thorax.advance(0.0)
    for organ_id, positions in before.items():
        np.testing.assert_allclose(thorax.positions(organ_id), positions, rtol=0, atol=2e-6)


def test_touch_surfaces_leave_the_dent_out(thorax):
    undented = thorax.touch_surfaces(["lung_R"])["lung_R"]
    vertex = outermost(thorax, "lung_R", (1.0, 0.0, 0.0))
    thorax.press("lung_R", undented[vertex], (-0.01, 0.0, 0.0))
    for _ in range(5):
        thorax.advance(0.0)
    np.testing.assert_allclose(thorax.touch_surfaces(["lung_R"])["lung_R"], undented, rtol=0, atol=2e-6)
    assert not np.array_equal(thorax.positions("lung_R"), undented)


def test_a_press_next_to_the_rigid_tendon_yields_instead_of_moving_it(thorax):
    tendon = thorax.organs["diaphragm"].vertex_sets["central_tendon"]
    surface = thorax.touch_surfaces(["diaphragm"])["diaphragm"]
    muscle = np.setdiff1d(np.arange(len(surface)), tendon)
    # The muscle vertex nearest the tendon's centre: pressing there would drag the tendon if it could.
    centre = surface[tendon].mean(axis=0)
    vertex = int(muscle[np.argmin(np.linalg.norm(surface[muscle] - centre, axis=1))])
    thorax.press("diaphragm", surface[vertex], (0.0, 0.0, -0.02))
    for _ in range(20):
        thorax.advance(0.0)
    dent = dent_mm(thorax, "diaphragm")
    assert dent[tendon].max() <= 1e-12
    assert 0.0 < dent[vertex] < 20.0
    assert thorax.diaphragm.last_result.conflicts == 0


def test_the_dent_is_gone_two_seconds_after_release_while_breathing(thorax):
    thorax.set_pattern("quiet")
    for organ_id, outward in (("lung_R", (1.0, 0.3, -0.2)), ("diaphragm", (0.7, 0.0, 0.4))):
        for _ in range(30):  # press and follow the breathing surface, as the stylus loop does
            vertex = outermost(thorax, organ_id, outward)
            point = thorax.touch_surfaces([organ_id])[organ_id][vertex]
            thorax.press(organ_id, point, -0.01 * np.asarray(outward) / np.linalg.norm(outward))
            thorax.advance(FRAME_S)
        assert dent_mm(thorax, organ_id).max() > 5.0
        thorax.lift()
        for _ in range(120):
            thorax.advance(FRAME_S)
        assert dent_mm(thorax, organ_id).max() < 0.5


def test_a_settled_held_pose_is_left_alone_until_a_press_or_a_new_pattern(thorax, monkeypatch):
    posed = []
    pose_frame = Thorax._pose_frame

    def counting(self, *args):
        posed.append(args)
        return pose_frame(self, *args)

    monkeypatch.setattr(Thorax, "_pose_frame", counting)
    held = {organ_id: thorax.positions(organ_id) for organ_id in thorax.deformable_ids}
    readouts = thorax.readouts()
    assert abs(readouts["lung_volume_above_frc_ml"] - readouts["target_volume_above_frc_ml"]) < 0.01
    assert thorax.held_steady
    for _ in range(5):
        thorax.advance(1 / 60)
    assert posed == []
    for organ_id, positions in held.items():
        np.testing.assert_array_equal(thorax.positions(organ_id), positions)
    assert thorax.readouts()["flow_ml_s"] == 0.0
    # A press is made at the next frame; after the lift, frames go on until the dent has relaxed away.
    vertex = outermost(thorax, "lung_R", (1.0, 0.0, 0.0))
    thorax.press("lung_R", thorax.touch_surfaces(["lung_R"])["lung_R"][vertex], (-0.006, 0.0, 0.0))
    assert not thorax.held_steady
    thorax.advance(1 / 60)
    assert len(posed) == 1 and dent_mm(thorax, "lung_R")[vertex] == pytest.approx(6.0, abs=1e-6)
    thorax.lift()
    for _ in range(300):
        before = len(posed)
        thorax.advance(1 / 60)
        if len(posed) == before:
            break
    assert 1 < len(posed) < 300, "the dent relaxed and the pose rested again"
    assert thorax.lungs.body.largest_displacement <= HELD_STEADY_M
    np.testing.assert_allclose(thorax.positions("lung_R"), held["lung_R"], rtol=0, atol=1e-4)
    # Breathing resumes at once.
    posed.clear()
    thorax.set_pattern("quiet")
    thorax.advance(1 / 60)
    assert len(posed) == 1


def test_a_press_is_given_in_the_displayed_space(thorax):
    thorax.set_inspiration(0.5)
    for _ in range(120):
        thorax.advance(0.0)
    thorax.exaggeration = 3.0
    shown = thorax.touch_surfaces(["lung_R"])["lung_R"]
    vertex = outermost(thorax, "lung_R", (1.0, 0.0, 0.0))
    # Shallow enough for the tissue at the recess to take in full (a deeper press yields, tested above).
    thorax.press("lung_R", shown[vertex], (-0.006, 0.0, 0.0))
    for _ in range(10):
        thorax.advance(0.0)
    assert thorax.lungs._deform.shares == {"stylus": 1.0}
    displayed_dent = thorax.display_positions("lung_R")[vertex] - shown[vertex]
    np.testing.assert_allclose(displayed_dent, (-0.006, 0.0, 0.0), atol=2e-5)
    # In the model the dent is a third as deep, as every other motion is.
    model_dent = thorax.positions("lung_R")[vertex] - thorax.lungs.base[thorax.lungs.mesh.slice("lung_R")][vertex]
    np.testing.assert_allclose(model_dent, (-0.002, 0.0, 0.0), atol=1e-5)


def test_a_dent_deeper_than_the_limit_is_cut(thorax):
    vertex = outermost(thorax, "lung_L", (-1.0, 0.0, 0.0))
    point = thorax.touch_surfaces(["lung_L"])["lung_L"][vertex]
    thorax.press("lung_L", point, (0.2, 0.0, 0.0))
    for _ in range(20):
        thorax.advance(0.0)
    assert dent_mm(thorax, "lung_L").max() <= 1000.0 * MAX_DENT_M + 1e-9


def test_presses_are_kept_per_key_and_lifted_one_by_one(thorax):
    surface = thorax.touch_surfaces(["lung_L", "lung_R"])
    thorax.press("lung_L", surface["lung_L"][0], (0.0, 0.0, 0.001), key="presenter")
    thorax.press("lung_R", surface["lung_R"][0], (0.0, 0.0, 0.001), key="lesson")
    assert thorax.pressing == ("presenter", "lesson")
    thorax.lift("presenter")
    thorax.lift("nobody")
    assert thorax.pressing == ("lesson",)


def test_press_errors_name_the_argument(thorax):
    point = thorax.touch_surfaces(["lung_L"])["lung_L"][0]
    with pytest.raises(ValueError, match=r"press: 'rib_L03' does not dent; dentable organs: lung_L, lung_R, diaphragm"):
        thorax.press("rib_L03", point, (0, 0, 0.001))
    with pytest.raises(ValueError, match=r"unknown organ id 'lungL'; did you mean 'lung_L'\?"):
        thorax.press("lungL", point, (0, 0, 0.001))
    with pytest.raises(ValueError, match=r"press: point must be 3 finite numbers \(m\)"):
        thorax.press("lung_L", (0.0, 0.0), (0, 0, 0.001))
    with pytest.raises(ValueError, match=r"press: displacement must be 3 finite numbers \(m\)"):
        thorax.press("lung_L", point, (0, np.nan, 0.001))
    with pytest.raises(ValueError, match=r"press: radius_m must be a number in \(0, 0.05\], got 0"):
        thorax.press("lung_L", point, (0, 0, 0.001), radius_m=0)
    assert thorax.pressing == ()
    assert set(DENTABLE_IDS) == {"lung_L", "lung_R", "diaphragm"}
