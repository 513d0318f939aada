"""The viewer's stylus: camera rays, picking, strokes felt by the 1 kHz loop, dents only from presenters."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from anatomy.feel import TISSUE_FEEL
from server.sim_loop import SimLoop
from server.stylus import PRESS_RAMP_S, StylusDesk, camera_ray, force_colour
from tests.server_support import eventually
from tests.thorax_double import build_thorax_double


def test_a_camera_ray_goes_through_the_pointer():
    origin, direction = camera_ray((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), math.radians(90.0), 1.0, (0.5, 0.5))
    np.testing.assert_allclose(origin, (1.0, 2.0, 3.0))
    np.testing.assert_allclose(direction, (0.0, 0.0, 1.0), atol=1e-12)
    # The right edge of a 90-degree, square view is 45 degrees off the axis; the bottom edge is +Y (OpenCV).
    _, right = camera_ray((0, 0, 0), (1.0, 0.0, 0.0, 0.0), math.radians(90.0), 1.0, (1.0, 0.5))
    np.testing.assert_allclose(right, np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0), atol=1e-12)
    _, down = camera_ray((0, 0, 0), (1.0, 0.0, 0.0, 0.0), math.radians(90.0), 2.0, (0.5, 1.0))
    np.testing.assert_allclose(down, np.array([0.0, 1.0, 1.0]) / math.sqrt(2.0), atol=1e-12)


def test_the_force_colour_runs_from_green_through_yellow_to_vermillion():
    assert force_colour(0.0, 3.3) == (0, 158, 115)
    assert force_colour(1.65, 3.3) == (240, 228, 66)
    assert force_colour(3.3, 3.3) == (213, 94, 0)
    assert force_colour(9.0, 3.3) == (213, 94, 0)


@pytest.fixture
def desk():
    loop = SimLoop(build_thorax_double(), rate_hz=60.0)
    loop.set_paused(True)
    loop._step()
    desk = StylusDesk(loop.organs, loop.rigid_ids, loop).start()
    desk.feed(loop.bus.latest())
    yield desk
    desk.stop()


def show_only(desk: StylusDesk, *organ_ids: str) -> None:
    desk.set_hidden([organ_id for organ_id in desk.touchable_ids if organ_id not in organ_ids])


def lateral_hit(desk: StylusDesk, organ_id: str = "lung_R"):
    """Pick the organ from 30 cm out on the subject's side, aiming at its centre."""
    centre = desk.surfaces.positions(organ_id).mean(axis=0)
    side = 1.0 if organ_id.endswith("_R") else -1.0
    origin = centre + np.array([side * 0.3, 0.0, 0.0])
    return desk.pick(origin, np.array([-side, 0.0, 0.0]))


def stroke_for(desk: StylusDesk, session_id: int, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        desk.tick()
        time.sleep(1 / 60)


def test_a_pick_finds_the_first_shown_organ_under_the_ray(desk):
    assert lateral_hit(desk).organ_id.startswith("intercostal_R")  # the chest wall is in the way
    show_only(desk, "lung_R", "lung_L", "heart")
    hit = lateral_hit(desk)
    assert hit is not None and hit.organ_id == "lung_R"
    assert hit.normal[0] > 0.5  # the lateral face looks out to the subject's right (+X)
    arrays = desk.surfaces.arrays
    corners = arrays["vertices"][desk.surfaces.active_buffer][arrays["faces"][hit.face]]
    np.testing.assert_allclose(hit.weights @ corners, hit.point, atol=1e-12)  # the point, by its weights
    assert (hit.weights >= -1e-9).all() and hit.weights.sum() == pytest.approx(1.0)
    show_only(desk, "lung_L", "heart")
    hidden_hit = lateral_hit(desk)
    assert hidden_hit is not None and hidden_hit.organ_id in ("heart", "lung_L")


def test_a_presenters_stroke_is_felt_along_the_normal_and_dents_the_lung(desk):
    show_only(desk, "lung_R")
    hit = lateral_hit(desk)
    assert desk.begin(7, hit, depth_mm=8.0, dents=True)
    stroke_for(desk, 7, 0.8)
    contact = desk.contact(7)
    assert contact.touching and contact.organ_id == "lung_R"
    magnitude = float(np.linalg.norm(contact.force))
    assert 0.0 < magnitude <= desk.limits.max_force_n + 1e-9
    assert contact.force @ hit.normal / magnitude > 0.9
    expected = TISSUE_FEEL["lung"].stiffness * desk.limits.max_stiffness_n_per_m * contact.depth
    assert magnitude == pytest.approx(expected, rel=0.2)
    sim = desk.sim
    assert eventually(lambda: (sim._step(), "lung_R" in sim.bus.latest().undented)[1], 10.0)
    desk.end(7)
    assert eventually(lambda: (sim._step(), sim.bus.latest().undented == {})[1], 10.0)


def test_a_lift_queued_while_its_press_is_still_being_sent_is_not_dropped(desk, monkeypatch):
    # On a busy machine the browser let go while the dent sender was still handing the press to the
    # simulation; the lift was taken for one of nothing pressed, and the lung stayed dented.
    sim = desk.sim
    sending, release = threading.Event(), threading.Event()
    press, lift, lifted = sim.press, sim.lift, []

    def slow_press(*args) -> None:
        sending.set()
        release.wait(10.0)
        press(*args)

    def recording_lift(key) -> None:
        lifted.append(key)
        lift(key)

    monkeypatch.setattr(sim, "press", slow_press)
    monkeypatch.setattr(sim, "lift", recording_lift)
    show_only(desk, "lung_R")
    hit = lateral_hit(desk)
    desk._queue_dent("stylus-7", ("lung_R", hit.point, -0.004 * hit.normal))
    assert sending.wait(10.0), "the press was never sent"
    desk._queue_dent("stylus-7", None)
    release.set()
    assert eventually(lambda: lifted == ["stylus-7"], 10.0)
    assert eventually(lambda: (sim._step(), sim.bus.latest().undented == {})[1], 10.0)


def test_a_stroke_ended_while_a_tick_reads_its_contact_leaves_no_dent(desk, monkeypatch):
    # Under load the browser's release came between a tick's look at the stroke and its dent: the lift
    # was queued first, the tick's dent replaced it, and the lung stayed dented for good.
    show_only(desk, "lung_R")
    hit = lateral_hit(desk)
    assert desk.begin(7, hit, depth_mm=8.0, dents=True)
    stroke_for(desk, 7, 0.8)
    sim = desk.sim
    assert eventually(lambda: (sim._step(), "lung_R" in sim.bus.latest().undented)[1], 10.0)
    contact = desk.loop.contact

    def released_meanwhile(slot):
        desk.end(7)
        return contact(slot)

    monkeypatch.setattr(desk.loop, "contact", released_meanwhile)
    desk.tick()
    monkeypatch.setattr(desk.loop, "contact", contact)
    assert not desk.stroking(7)
    assert eventually(lambda: (sim._step(), sim.bus.latest().undented == {})[1], 10.0)
    time.sleep(0.3)  # the sender's next batches: nothing presses the lung again
    sim._step()
    assert sim.bus.latest().undented == {}


def test_a_stroke_whose_first_tick_comes_late_still_meets_the_surface(desk):
    # A busy machine: the first tick after begin() comes after the whole press ramp. The tip must still
    # come in from above the surface, or the loop's proxy starts inside the lung and never touches it.
    show_only(desk, "lung_R")
    assert desk.begin(9, lateral_hit(desk), depth_mm=8.0, dents=False)
    time.sleep(3 * PRESS_RAMP_S)
    stroke_for(desk, 9, 0.8)
    contact = desk.contact(9)
    assert contact.touching and contact.organ_id == "lung_R"
    desk.end(9)


def test_a_students_stroke_is_felt_but_changes_nothing_others_see(desk):
    show_only(desk, "lung_R")
    assert desk.begin(8, lateral_hit(desk), depth_mm=8.0, dents=False)
    stroke_for(desk, 8, 0.6)
    assert desk.contact(8).touching
    desk.sim._step()
    assert desk.sim.bus.latest().undented == {}
    assert desk.sim.thorax.pressing == ()


def test_a_bone_is_felt_harder_than_a_lung_at_the_same_depth(desk):
    forces = {}
    show_only(desk, "lung_R", "rib_R05")
    for session_id, organ_id in ((1, "lung_R"), (2, "rib_R05")):
        vertices = desk.surfaces.positions(organ_id)
        front = vertices[np.argmax(vertices[:, 1])]
        # Aim at each organ's most anterior point from in front.
        hit = desk.pick(front + np.array([0.0, 0.4, 0.001]), np.array([0.0, -1.0, 0.0]), only=organ_id)
        assert hit is not None, organ_id
        assert desk.begin(session_id, hit, depth_mm=2.0, dents=False)
    stroke_for(desk, 1, 0.6)
    for session_id in (1, 2):
        contact = desk.contact(session_id)
        assert contact.touching
        forces[contact.tissue] = float(np.linalg.norm(contact.force)) / max(contact.depth, 1e-9)
    assert forces["bone"] > 2.0 * forces["lung"]


def test_every_slot_but_the_lessons_can_be_taken_then_a_new_stroke_is_refused(desk):
    show_only(desk, "lung_R")
    hit = lateral_hit(desk)
    taken = [session_id for session_id in range(100) if desk.begin(session_id, hit, 1.0, dents=False)]
    assert len(taken) == desk.loop.slots - 1
    desk.forget(taken[0])
    assert desk.begin(1000, hit, 1.0, dents=False)
