"""The force loop: start, stop and clean-up in both hosts, per-slot contacts and forces, statistics.

No timing assertions: the tests check that the loop ticked, computed, and stopped, never how fast
(``ribcage bench haptics`` measures that).
"""

from __future__ import annotations

import time
from multiprocessing import shared_memory

import numpy as np
import pytest
import trimesh

from anatomy.feel import TISSUE_FEEL
from server.haptics import (
    DeviceLimits,
    HapticLoop,
    MouseStylus,
    OpenHapticsDevice,
    ScriptedStylus,
    SurfaceSet,
    TouchableMesh,
)
from server.haptics.loop import MAX_SLOTS
from server.haptics.surfaces import SYNC_ATTACHED
from tests.server_support import eventually

K_BONE = TISSUE_FEEL["bone"].stiffness * DeviceLimits().max_stiffness_n_per_m


def _box(tissue="bone"):
    mesh = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    return TouchableMesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces), tissue)


def _press_path(x=0.0, y=0.0, depth=0.002):
    """Keyframes: 3 mm above the top face, then straight down to ``depth`` below it."""
    return [(0.0, (x, y, 0.023)), (0.2, (x, y, 0.02 - depth))]


@pytest.fixture(params=["thread", "process"])
def mode(request):
    return request.param


def test_the_loop_renders_a_scripted_press_and_stops_cleanly(mode):
    surfaces = SurfaceSet({"box": _box()}, shared=(mode == "process"))
    loop = HapticLoop(surfaces, slots=4, mode=mode)
    try:
        loop.start()
        assert loop.running
        loop.attach(0, ScriptedStylus(_press_path(depth=0.002)))
        # Wait for the press's end, where the script holds: read on the way down (a loaded machine's late
        # read once caught it 0.01 mm short), the force is that of a shallower press.
        assert eventually(lambda: abs(loop.contact(0).depth - 0.002) < 1e-9, 30.0)
        contact = loop.contact(0)
        assert contact.organ_id == "box" and contact.tissue == "bone" and contact.engaged
        np.testing.assert_allclose(contact.force, (0.0, 0.0, K_BONE * 0.002), atol=1e-9)
        np.testing.assert_allclose(contact.proxy, (0.0, 0.0, 0.02), atol=1e-12)
        assert not loop.contact(1).touching and not loop.contact(1).engaged
        engaged, touching = loop.slot_ticks(0)
        assert touching > 0 and engaged >= touching
        name = loop.shared_memory_name
    finally:
        loop.stop()
    assert not loop.running
    assert surfaces.arrays["sync"][SYNC_ATTACHED] == 0
    if mode == "process":
        assert loop.exitcode == 0
        with pytest.raises(FileNotFoundError):
            shared_memory.SharedMemory(name=name)
    else:
        assert name is None and not loop._host.is_alive()
    stats = loop.stats()
    assert stats.ticks > 0 and stats.mode == mode and stats.seconds > 0
    assert np.isfinite([stats.rate_hz, stats.period_median_ms, stats.period_p99_ms, stats.kernel_median_us]).all()
    assert stats.period_median_ms <= stats.period_p99_ms <= stats.period_worst_ms
    assert stats.scheduling in ("realtime", "nice", "normal")
    # Stopped loops stay stopped and answer no more slot questions.
    loop.stop()
    with pytest.raises(RuntimeError, match="stopped"):
        loop.contact(0)
    with pytest.raises(RuntimeError, match="cannot restart"):
        loop.start()
    surfaces.close()


def test_mouse_targets_reach_the_loop_and_lifting_releases_the_probe():
    surfaces = SurfaceSet({"box": _box()})
    with HapticLoop(surfaces, slots=2) as loop:
        mouse = MouseStylus(input_delay_s=0.02)
        loop.attach(1, mouse)
        now = time.monotonic()
        mouse.set_target((0.005, 0.0, 0.023), t=now)
        mouse.set_target((0.005, 0.0, 0.019), t=now + 0.05)
        assert eventually(lambda: abs(loop.contact(1).depth - 0.001) < 1e-9, 30.0)  # at rest, not on the way
        np.testing.assert_allclose(loop.contact(1).force, (0.0, 0.0, K_BONE * 0.001), atol=1e-9)
        np.testing.assert_allclose(loop.force(1), loop.contact(1).force)
        mouse.lift()
        assert eventually(lambda: not loop.contact(1).engaged, 30.0)
        assert not loop.contact(1).touching and not loop.contact(1).force.any()


def test_slots_are_independent_and_a_disabled_slot_is_released():
    surfaces = SurfaceSet({"box": _box()})
    with HapticLoop(surfaces, slots=3) as loop:
        loop.attach(0, ScriptedStylus(_press_path(x=-0.01, depth=0.001)))
        loop.attach(2, ScriptedStylus(_press_path(x=0.01, depth=0.003)))
        assert eventually(lambda: abs(loop.contact(0).depth - 0.001) < 1e-9
                          and abs(loop.contact(2).depth - 0.003) < 1e-9, 30.0)
        assert loop.contact(0).proxy[0] == pytest.approx(-0.01) and loop.contact(2).proxy[0] == pytest.approx(0.01)
        assert np.linalg.norm(loop.contact(2).force) == pytest.approx(3 * np.linalg.norm(loop.contact(0).force))
        loop.detach(2)
        assert eventually(lambda: not loop.contact(2).engaged, 30.0)
        assert loop.contact(0).touching


def test_the_loop_follows_surface_updates_while_it_runs():
    box = _box()
    surfaces = SurfaceSet({"box": box})
    with HapticLoop(surfaces, slots=1) as loop:
        loop.enable(0)
        loop.push(0, (0.0, 0.0, 0.023))
        loop.push(0, (0.0, 0.0, 0.019))
        assert eventually(lambda: loop.contact(0).touching, 30.0)
        for step in range(1, 11):
            # The organ rises 0.1 mm per frame under the still tip: the loop must let go of each
            # snapshot before the next one may be written.
            assert eventually(lambda s=step: surfaces.update({"box": box.vertices + (0.0, 0.0, 0.0001 * s)}), 5.0)
        assert eventually(lambda: loop.contact(0).depth > 0.00199, 30.0)
        np.testing.assert_allclose(loop.contact(0).proxy, (0.0, 0.0, 0.021), atol=1e-9)
        assert surfaces.updates == 10


def test_windowed_stats_count_only_the_window():
    surfaces = SurfaceSet({"box": _box()})
    with HapticLoop(surfaces, slots=1) as loop:
        assert eventually(lambda: loop.stats().ticks > 20, 30.0)
        since = loop.snapshot()
        assert eventually(lambda: loop.stats(since).ticks > 20, 30.0)
        window, total = loop.stats(since), loop.stats()
        assert 0 < window.ticks < total.ticks


def test_the_loop_checks_its_arguments():
    private = SurfaceSet({"box": _box()})
    with pytest.raises(ValueError, match="shared=True"):
        HapticLoop(private, mode="process")
    with pytest.raises(ValueError, match="mode='fiber' is not one of"):
        HapticLoop(private, mode="fiber")
    with pytest.raises(ValueError, match=f"slots=0 must be an integer in 1..{MAX_SLOTS}"):
        HapticLoop(private, slots=0)
    with pytest.raises(ValueError, match="rate_hz"):
        HapticLoop(private, rate_hz=10.0)
    with pytest.raises(TypeError, match="surfaces must be a SurfaceSet"):
        HapticLoop({"box": _box()})
    loop = HapticLoop(private, slots=2)
    with pytest.raises(ValueError, match="slot=2 must be an integer in 0..1"):
        loop.contact(2)
    with pytest.raises(ValueError, match="position must be a finite"):
        loop.push(0, (0.0, 0.0))
    with pytest.raises(TypeError, match="device must be a HapticDevice"):
        loop.attach(0, object())
    loop.stop()  # never started: nothing to join, arrays freed


def test_a_real_device_servo_feeds_its_slot_and_renders_the_slot_force(monkeypatch):
    from tests.test_haptics_devices import _install_fake

    made = []

    class Present:
        def __init__(self, callback, device_name, scheduler_type):
            self.id = 1
            self.callback = callback
            made.append(self)

        def close(self):
            pass

    hd = _install_fake(monkeypatch, Present)
    hd.buttons = 1
    hd.transform[3][:2] = [5.0, 3.0]
    device = OpenHapticsDevice()  # millimetres on the device, metres in the scene
    surfaces = SurfaceSet({"box": _box()})
    with HapticLoop(surfaces, slots=1) as loop:
        loop.attach(0, device)
        servo = made[0].callback
        for z_mm in np.linspace(23.0, 19.0, 9):
            hd.transform[3][2] = z_mm
            servo()  # what OpenHaptics's servo thread does every millisecond
            time.sleep(0.003)
        assert eventually(lambda: loop.contact(0).depth > 0.00099, 30.0)
        servo()
        np.testing.assert_allclose(hd.forces[-1], (0.0, 0.0, K_BONE * 0.001), atol=1e-9)
        loop.detach(0)
        assert device.force_source is None


def test_hidden_organs_cannot_be_touched_by_any_slot():
    surfaces = SurfaceSet({"box": _box(), "other": _box("lung")})
    with HapticLoop(surfaces, slots=1) as loop:
        loop.set_touchable(["other"])
        loop.attach(0, ScriptedStylus(_press_path(depth=0.002)))
        assert eventually(lambda: loop.contact(0).organ_id == "other", 30.0)
        loop.set_touchable(["box", "other"])
        with pytest.raises(ValueError, match="unknown organ 'rib'"):
            loop.set_touchable(["rib"])
