"""Haptic devices: the scripted stylus, the mouse stylus's interpolation, and OpenHaptics's error paths."""

from __future__ import annotations

import sys
import threading
import types

import numpy as np
import pytest

from server.haptics import devices
from server.haptics.devices import (
    BUTTON_ENGAGED,
    DeviceLimits,
    DeviceUnavailable,
    MouseStylus,
    OpenHapticsDevice,
    ScriptedStylus,
)
from server.haptics.samples import SampleRing


class FakeClock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


# --- scripted ---------------------------------------------------------------------------------------


def test_a_keyframed_stylus_interpolates_linearly_and_holds_at_the_ends():
    clock = FakeClock(10.0)
    stylus = ScriptedStylus([(0.0, (0.0, 0.0, 0.0)), (1.0, (0.01, 0.0, 0.0)), (3.0, (0.01, 0.02, 0.0))], clock=clock)
    assert stylus.duration == 3.0
    for elapsed, expected in [(-1.0, (0, 0, 0)), (0.25, (0.0025, 0, 0)), (2.0, (0.01, 0.01, 0)), (9.0, (0.01, 0.02, 0))]:
        clock.t = 10.0 + elapsed
        state = stylus.read()
        np.testing.assert_allclose(state.position, expected, atol=1e-15)
        assert state.timestamp == clock.t and state.engaged and state.buttons == BUTTON_ENGAGED


def test_a_path_function_is_followed_and_readings_repeat_for_the_same_clock():
    clock = FakeClock(0.0)
    stylus = ScriptedStylus(lambda t: (t, 2 * t, 0.0), clock=clock, start=0.0)
    clock.t = 0.5
    first = stylus.read()
    second = stylus.read()
    np.testing.assert_array_equal(first.position, (0.5, 1.0, 0.0))
    np.testing.assert_array_equal(first.position, second.position)
    assert stylus.duration == np.inf


def test_scripted_samples_include_every_keyframe_so_the_loop_reproduces_the_path():
    stylus = ScriptedStylus([(0.0, (0, 0, 0)), (0.013, (1, 0, 0)), (0.02, (1, 1, 0))], clock=lambda: 5.0)
    rows = stylus.samples(5.0, 5.02, 0.005)
    assert 5.013 in rows[:, 0].round(12)
    np.testing.assert_allclose(rows[rows[:, 0].round(12) == 5.013][0, 1:4], (1, 0, 0))
    assert (np.diff(rows[:, 0]) > 0).all() and (rows[:, 4] == 1).all()


@pytest.mark.parametrize(
    ("path", "message"),
    [
        ([], "no keyframes"),
        ([(0.0, (0, 0, 0)), (0.0, (1, 0, 0))], "strictly increasing"),
        ([(0.0, (0, 0))], r"keyframe 0 position must have shape \(3,\)"),
        (lambda t: (0.0, np.nan, 0.0), r"path\(0\) must be finite"),
        (42, "a callable t -> \\(3,\\) or a sequence"),
    ],
)
def test_a_bad_path_is_refused(path, message):
    with pytest.raises(ValueError, match=message):
        ScriptedStylus(path)


def test_a_closed_scripted_stylus_cannot_be_read():
    stylus = ScriptedStylus([(0.0, (0, 0, 0))])
    stylus.close()
    with pytest.raises(RuntimeError, match="closed"):
        stylus.read()


def test_forces_are_checked_and_clamped_to_the_device():
    stylus = ScriptedStylus([(0.0, (0, 0, 0))], limits=DeviceLimits(max_force_n=2.0))
    stylus.send_force((0.0, 3.0, 4.0))
    np.testing.assert_allclose(stylus.last_force, (0.0, 1.2, 1.6))
    with pytest.raises(ValueError, match=r"force must have shape \(3,\)"):
        stylus.send_force((1.0, 2.0))


@pytest.mark.parametrize("field", ["max_force_n", "max_stiffness_n_per_m", "max_damping_n_s_per_m"])
def test_device_limits_are_checked(field):
    with pytest.raises(ValueError, match=field):
        DeviceLimits(**{field: -1.0})


# --- mouse --------------------------------------------------------------------------------------------


def test_the_mouse_stylus_renders_its_targets_one_input_period_late_and_interpolated():
    clock = FakeClock(0.0)
    mouse = MouseStylus(input_delay_s=0.05, clock=clock)
    assert not mouse.read(0.0).engaged  # nothing yet
    mouse.set_target((0.0, 0.0, 0.0), t=1.00)
    mouse.set_target((0.010, 0.0, 0.0), t=1.05)
    mouse.set_target((0.010, 0.004, 0.0), t=1.10)
    np.testing.assert_allclose(mouse.read(1.075).position, (0.005, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(mouse.read(1.13).position, (0.010, 0.0024, 0.0), atol=1e-15)
    np.testing.assert_allclose(mouse.read(5.0).position, (0.010, 0.004, 0.0))
    assert mouse.read(1.13).engaged
    mouse.lift(t=1.20)
    assert mouse.read(1.24).engaged and not mouse.read(1.26).engaged
    # Just before the lift the tip holds the last target instead of sliding toward the lift point.
    np.testing.assert_allclose(mouse.read(1.23).position, (0.010, 0.004, 0.0))


def test_mouse_targets_default_to_the_clock_and_stay_ordered():
    clock = FakeClock(2.0)
    mouse = MouseStylus(clock=clock)
    mouse.set_target((0.0, 0.0, 0.0))
    mouse.set_target((1.0, 0.0, 0.0), t=1.0)  # late and out of order: moved just after the last
    state = mouse.read(2.0 + 1e-6 + mouse.input_delay_s)
    np.testing.assert_allclose(state.position, (1.0, 0.0, 0.0))


def test_mouse_targets_from_several_threads_are_all_kept_in_order():
    mouse = MouseStylus()
    ring = SampleRing()
    mouse.connect(ring)

    def feed(offset):
        for i in range(200):
            mouse.set_target((offset, i * 1e-4, 0.0))

    threads = [threading.Thread(target=feed, args=(k,)) for k in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert ring.count[0] == 600
    times = ring.ring[:, 0]
    newest = (int(ring.count[0]) - 1) % ring.ring.shape[0]
    ordered = np.roll(times, -(newest + 1))
    assert (np.diff(ordered) > 0).all()


def test_mouse_targets_are_checked():
    mouse = MouseStylus()
    with pytest.raises(ValueError, match=r"position must have shape \(3,\); shape is \(2,\)"):
        mouse.set_target((0.0, 0.0))
    with pytest.raises(ValueError, match="position must be finite"):
        mouse.set_target((0.0, np.inf, 0.0))
    with pytest.raises(ValueError, match="input_delay_s"):
        MouseStylus(input_delay_s=-1.0)


def test_a_disconnected_ring_hears_nothing_more():
    mouse = MouseStylus()
    ring = SampleRing()
    mouse.connect(ring)
    mouse.set_target((0.0, 0.0, 0.0))
    mouse.disconnect(ring)
    mouse.set_target((1.0, 0.0, 0.0))
    assert ring.count[0] == 1


# --- OpenHaptics --------------------------------------------------------------------------------------


def test_without_pyopenhaptics_the_device_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyOpenHaptics", None)  # makes the import fail
    with pytest.raises(DeviceUnavailable, match=r"pip install -e '\.\[haptics\]'"):
        OpenHapticsDevice()


def test_without_the_openhaptics_runtime_the_device_says_so(monkeypatch):
    def fail(name):
        raise OSError("libHD.so: cannot open shared object file")

    monkeypatch.setattr(devices.importlib, "import_module", fail)
    with pytest.raises(DeviceUnavailable, match="OpenHaptics runtime library could not be loaded.*libHD.so"):
        OpenHapticsDevice()


class _FakeHd(types.ModuleType):
    HD_BAD_HANDLE = 0

    def __init__(self):
        super().__init__("pyOpenHaptics.hd")
        self.transform = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [10.0, 20.0, -30.0, 1]]
        self.buttons = 0
        self.forces = []

    def get_transform(self):
        return self.transform

    def get_buttons(self):
        return self.buttons

    def set_force(self, force):
        self.forces.append(list(force))


def _install_fake(monkeypatch, device_class):
    hd = _FakeHd()
    package = types.ModuleType("pyOpenHaptics")
    hd_device = types.ModuleType("pyOpenHaptics.hd_device")
    hd_device.HapticDevice = device_class
    hd_callback = types.ModuleType("pyOpenHaptics.hd_callback")
    hd_callback.hd_callback = lambda function: function
    for name, module in (("pyOpenHaptics", package), ("pyOpenHaptics.hd", hd),
                         ("pyOpenHaptics.hd_device", hd_device), ("pyOpenHaptics.hd_callback", hd_callback)):
        monkeypatch.setitem(sys.modules, name, module)
    return hd


def test_a_device_that_fails_to_initialise_is_reported_as_unavailable(monkeypatch):
    class Broken:
        def __init__(self, callback, device_name, scheduler_type):
            raise RuntimeError("HD_DEVICE_FAULT")

    _install_fake(monkeypatch, Broken)
    with pytest.raises(DeviceUnavailable, match="no OpenHaptics device 'Default Device' could be opened: HD_DEVICE_FAULT"):
        OpenHapticsDevice()


def test_no_device_found_is_reported_as_unavailable(monkeypatch):
    class Absent:
        # pyOpenHaptics prints and leaves a bad handle instead of raising.
        def __init__(self, callback, device_name, scheduler_type):
            self.id = None

    _install_fake(monkeypatch, Absent)
    with pytest.raises(DeviceUnavailable, match="no OpenHaptics device 'Arm' was found"):
        OpenHapticsDevice("Arm")


def test_a_device_servo_callback_feeds_its_slot_and_renders_the_loop_force(monkeypatch):
    made = []

    class Present:
        def __init__(self, callback, device_name, scheduler_type):
            self.id = 1
            self.callback = callback
            self.closed = False
            made.append(self)

        def close(self):
            self.closed = True

    hd = _install_fake(monkeypatch, Present)
    rotation = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    device = OpenHapticsDevice(origin=(0.1, 0.0, 0.0), rotation=rotation, clock=lambda: 7.0)
    ring = SampleRing()
    device.connect(ring)
    device.send_force((0.0, 1.0, 0.0))
    hd.buttons = 1
    made[0].callback()  # what OpenHaptics's servo thread does every millisecond
    state = device.read()
    # 10, 20, -30 mm on the device, rotated a quarter turn about z and shifted 10 cm.
    np.testing.assert_allclose(state.position, (0.1 - 0.02, 0.01, -0.03))
    assert state.engaged and state.timestamp == 7.0
    np.testing.assert_allclose(ring.ring[0, :5], (7.0, 0.08, 0.01, -0.03, 1.0))
    np.testing.assert_allclose(hd.forces[-1], rotation.T @ (0.0, 1.0, 0.0), atol=1e-15)
    device.close()
    assert made[0].closed
