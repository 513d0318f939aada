"""The simulation in its own process (how ``ribcage serve`` runs it): frames arrive, commands and
errors cross the boundary, and stopping leaves no process behind."""

from __future__ import annotations

import pytest

from server.app import RibcageApp
from server.sim_process import SimProcess
from server.wire import WireClient
from tests.server_support import eventually
from tests.thorax_double import build_thorax_double

LUNG_LOBE = "/thorax/lungs/left/upper"


def test_a_simulation_process_drives_the_viewer():
    messages = []
    simulation = SimProcess(build_thorax_double, {}, progress=lambda text, fraction: messages.append(text))
    simulation.prepare()
    assert messages and len(simulation.organs) == 102 and simulation.organs["lung_L"].face_region_names
    app = RibcageApp(simulation=simulation, host="127.0.0.1", port=0, pattern="deep").start()
    client = WireClient(f"ws://127.0.0.1:{app.port}")
    try:
        client.start()
        assert simulation.pattern.name == "deep"
        assert client.wait_until(lambda: client.node_updates[LUNG_LOBE]["vertices"] > 10, 30.0)
        assert eventually(lambda: simulation.stats().steps > 30)  # it runs; its speed is the benchmark's business
        client.set_value(client.wait_gui("Motion exaggeration (×)").uuid, 3.0)
        assert eventually(lambda: simulation.exaggeration == 3.0)
        assert eventually(lambda: app.sim.bus.latest().exaggeration == 3.0)
        client.click(client.find_gui("Pause").uuid)
        assert eventually(lambda: simulation.paused)
        with pytest.raises(ValueError, match="rate_bpm"):
            simulation.command("set_pattern", "quiet", rate_bpm=99.0)
        assert simulation.pattern.name == "deep"  # the refused change left the pattern alone
        client.set_value(client.find_gui("Hold at lung volume (L)").uuid, 4.0)
        assert eventually(lambda: simulation.holding)
    finally:
        client.close()
        app.stop()
    assert simulation._process is None


def test_a_failing_build_is_reported():
    simulation = SimProcess(build_thorax_double, {"sex": "unknown"})
    with pytest.raises(RuntimeError, match="sex"):
        simulation.prepare()


def test_a_press_crosses_into_the_simulation_process_and_comes_back_undented():
    simulation = SimProcess(build_thorax_double, {})
    simulation.prepare()
    try:
        simulation.start()
        simulation.set_paused(True)
        assert eventually(lambda: simulation.bus.latest() is not None and simulation.bus.latest().paused)
        point = simulation.bus.latest().deformed["lung_R"][0].astype(float)
        simulation.press("stylus-1", "lung_R", point, (-0.004, 0.0, 0.0))
        assert eventually(lambda: "lung_R" in simulation.bus.latest().undented)
        frame = simulation.bus.latest()
        assert abs(float(frame.deformed["lung_R"][0][0]) - (point[0] - 0.004)) < 1e-6
        with pytest.raises(ValueError, match="does not dent"):
            simulation.press("stylus-1", "heart", point, (0.0, 0.0, -0.001))
        simulation.lift("stylus-1")
        assert eventually(lambda: simulation.bus.latest().undented == {})
    finally:
        simulation.stop()
