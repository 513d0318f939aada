"""The simulation loop's stylus presses: applied between steps, dented frames, undented surfaces for haptics."""

from __future__ import annotations

import numpy as np
import pytest

from server.sim_loop import TOUCH_SETTLE_STEPS, SimLoop
from tests.thorax_double import build_thorax_double


@pytest.fixture
def paused_loop():
    # Stepped by hand (no thread), so every frame below is exactly one step.
    loop = SimLoop(build_thorax_double(), rate_hz=60.0)
    loop.set_paused(True)
    loop._step()
    return loop


def test_a_press_while_paused_dents_the_next_frame_without_moving_time(paused_loop):
    before = paused_loop.bus.latest()
    point = before.deformed["lung_R"][0].astype(float)
    paused_loop.press("presenter", "lung_R", point, (-0.005, 0.0, 0.0))
    paused_loop._step()
    frame = paused_loop.bus.latest()
    assert frame.seq == before.seq + 1 and frame.sim_time == before.sim_time
    np.testing.assert_allclose(frame.deformed["lung_R"][0], point + (-0.005, 0.0, 0.0), atol=1e-6)
    assert set(frame.undented) == {"lung_R"}
    np.testing.assert_array_equal(frame.undented["lung_R"], before.deformed["lung_R"])


def test_lifting_ends_the_dent_and_the_undented_surfaces(paused_loop):
    before = paused_loop.bus.latest()
    paused_loop.press("presenter", "lung_L", before.deformed["lung_L"][3].astype(float), (0.0, 0.0, -0.004))
    paused_loop._step()
    paused_loop.lift("presenter")
    paused_loop._step()
    frame = paused_loop.bus.latest()
    assert frame.undented == {}
    np.testing.assert_array_equal(frame.deformed["lung_L"], before.deformed["lung_L"])


def test_after_a_lift_the_paused_loop_keeps_stepping_for_the_relaxation_then_stops(paused_loop):
    paused_loop.press("presenter", "diaphragm", paused_loop.bus.latest().deformed["diaphragm"][0], (0, 0, -0.002))
    paused_loop._step()
    paused_loop.lift("presenter")
    for _ in range(TOUCH_SETTLE_STEPS):
        paused_loop._step()
    settled = paused_loop.bus.latest().seq
    paused_loop._step()
    assert paused_loop.bus.latest().seq == settled


def test_a_press_on_an_organ_that_does_not_dent_is_refused_and_remembered_nowhere(paused_loop):
    with pytest.raises(ValueError, match="press: 'rib_L03' does not dent"):
        paused_loop.press("presenter", "rib_L03", (0.0, 0.0, 0.0), (0.0, 0.0, -0.001))
    paused_loop._step()
    assert paused_loop.bus.latest().undented == {}
