"""A numerical failure in one soft organ is contained (issue 7): that organ holds its last good state, the
event is logged once per burst, the rest keeps breathing, and the organ recovers.

Failures are injected into the real thorax's couplers for a few frames: NaN from the lungs' bindings, an
exception from the diaphragm's ChainMail, a conflict storm in the cartilages. A small coupler on a chain
checks the guard's bookkeeping on its own."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from anatomy.containment import RECOVERY_FRAMES, STORM_FRAMES, OrganGuard
from anatomy.thorax import Thorax, build_thorax
from chainmail import Body, Material

LOGGER = "anatomy.thorax"
# Long frames, so every organ visibly moves from one frame to the next.
DT = 0.1


@pytest.fixture(scope="module")
def thorax() -> Thorax:
    thorax = build_thorax()
    thorax.set_pattern("deep")
    return thorax


@pytest.fixture
def records(caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)

    def of(level: int) -> list[logging.LogRecord]:
        return [r for r in caplog.records if r.name == LOGGER and r.levelno == level]

    return of


def fail_for(frames: int, real, spoil):
    """``real`` with its result passed through ``spoil`` for its next ``frames`` calls."""
    left = [frames]

    def call(*args, **kwargs):
        result = real(*args, **kwargs)
        if left[0] > 0:
            left[0] -= 1
            return spoil(result)
        return result

    return call


def raise_for(frames: int, real, error: Exception):
    left = [frames]

    def call(*args, **kwargs):
        if left[0] > 0:
            left[0] -= 1
            raise error
        return real(*args, **kwargs)

    return call


def nan_like(array):
    return np.full_like(array, np.nan)


def snapshot(thorax: Thorax, *organ_ids: str) -> dict[str, np.ndarray]:
    return {organ_id: thorax.positions(organ_id) for organ_id in organ_ids}


def moved(before: dict, after: dict) -> dict[str, float]:
    return {organ_id: float(np.abs(after[organ_id] - before[organ_id]).max()) for organ_id in before}


def recover(thorax: Thorax) -> None:
    for _ in range(RECOVERY_FRAMES):
        thorax.advance(DT)


def test_nan_from_the_lungs_bindings_holds_the_lungs_while_the_rest_breathes(thorax, records, monkeypatch):
    thorax.advance(DT)
    held = snapshot(thorax, "lung_L", "lung_R")
    others = snapshot(thorax, "rib_L05", "cartilage_L05", "diaphragm")
    undented = thorax.touch_surfaces(["lung_L"])["lung_L"]
    monkeypatch.setattr(thorax.lungs, "targets", fail_for(5, thorax.lungs.targets, nan_like))
    for _ in range(5):
        thorax.advance(DT)
        assert thorax.readouts()["faults"] == ("lungs",)
        for organ_id, positions in snapshot(thorax, "lung_L", "lung_R").items():
            np.testing.assert_array_equal(positions, held[organ_id])
    # The stylus feels the held lung too, not the NaN carrier the failed frame left behind.
    np.testing.assert_array_equal(thorax.touch_surfaces(["lung_L"])["lung_L"], undented)
    assert min(moved(others, snapshot(thorax, *others)).values()) > 1e-4
    warnings = records(logging.WARNING)
    assert len(warnings) == 1
    assert warnings[0].getMessage().startswith("lungs: ValueError: targets must be finite; row 0 is [nan, nan, nan]")
    assert not records(logging.INFO)

    recover(thorax)
    assert thorax.readouts()["faults"] == ()
    assert min(moved(held, snapshot(thorax, "lung_L", "lung_R")).values()) > 1e-4
    assert [r.getMessage() for r in records(logging.INFO)] == ["lungs: recovered and moving again (5 frames held)"]
    assert len(records(logging.WARNING)) == 1


def test_an_exception_in_the_diaphragm_holds_it_and_each_burst_is_logged_once(thorax, records, monkeypatch):
    body = thorax.diaphragm.body
    for burst in (1, 2):
        thorax.advance(DT)
        held = thorax.positions("diaphragm")
        lungs = thorax.positions("lung_R")
        monkeypatch.setattr(body, "deform", raise_for(4, body.deform, FloatingPointError("overflow")))
        for _ in range(4):
            thorax.advance(DT)
            np.testing.assert_array_equal(thorax.positions("diaphragm"), held)
            assert thorax.faults == ("diaphragm",)
        # The lungs ride on the held diaphragm and on the moving chest wall.
        assert np.abs(thorax.positions("lung_R") - lungs).max() > 1e-4
        assert np.isfinite(thorax.positions("lung_R")).all()
        recover(thorax)
        assert thorax.faults == ()
        assert len(records(logging.WARNING)) == burst
        assert len(records(logging.INFO)) == burst
    assert records(logging.WARNING)[1].getMessage().startswith("diaphragm: FloatingPointError: overflow; holding")


def test_a_conflict_storm_in_the_cartilages_goes_back_to_the_last_calm_frame(thorax, records, monkeypatch):
    body = thorax.cartilages.body

    def storm(result):
        return dataclasses.replace(result, conflicts=body.n_elements)

    thorax.advance(DT)
    calm = thorax.positions("cartilage_L05")
    monkeypatch.setattr(body, "deform", fail_for(STORM_FRAMES + 3, body.deform, storm))
    for _ in range(STORM_FRAMES - 1):
        thorax.advance(DT)
    # Up to the storm's limit the conflict policy is left to work: the cartilages still move.
    assert np.abs(thorax.positions("cartilage_L05") - calm).max() > 1e-4
    assert thorax.faults == ()
    ribs = thorax.positions("rib_L05")
    thorax.advance(DT)
    assert thorax.faults == ("cartilages",)
    np.testing.assert_array_equal(thorax.positions("cartilage_L05"), calm)
    for _ in range(3):
        thorax.advance(DT)
        np.testing.assert_array_equal(thorax.positions("cartilage_L05"), calm)
    assert np.abs(thorax.positions("rib_L05") - ribs).max() > 1e-4
    (warning,) = records(logging.WARNING)
    assert warning.getMessage().startswith(
        f"cartilages: conflict storm ({body.n_elements} of {body.n_elements} elements in conflict, "
        f"{STORM_FRAMES} frames in a row)")
    recover(thorax)
    assert thorax.faults == ()
    assert np.abs(thorax.positions("cartilage_L05") - calm).max() > 1e-4


def test_an_error_that_is_not_numerical_is_a_bug_and_propagates(thorax, monkeypatch):
    body = thorax.lungs.body
    monkeypatch.setattr(body, "deform", raise_for(1, body.deform, TypeError("a bug")))
    with pytest.raises(TypeError, match="a bug"):
        thorax.advance(DT)


# --- the guard on its own ------------------------------------------------------------------------


class ChainCoupler:
    """A chain of five elements whose first one is pulled along x each frame."""

    def __init__(self) -> None:
        vertices = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
        self.body = Body.from_edges(vertices, [[i, i + 1] for i in range(4)], Material(0.7, 1.1, 0.0))
        self.last_result = None
        self.pull = 0.0

    def step(self) -> None:
        self.pull += 0.1
        self.last_result = self.body.deform([0], [[self.pull, 0.0, 0.0]])

    def positions(self) -> np.ndarray:
        return self.body.positions


def test_a_coupler_that_gives_nan_positions_is_held_and_its_body_put_back(monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="test.guard")
    coupler = ChainCoupler()
    guard = OrganGuard("chain", coupler, logging.getLogger("test.guard"), recovery_frames=2)
    assert guard.step()
    good = guard.positions().copy()
    state = coupler.body.positions
    monkeypatch.setattr(coupler, "positions", fail_for(3, coupler.positions, nan_like))
    for _ in range(3):
        assert not guard.step()
        np.testing.assert_array_equal(guard.positions(), good)
        np.testing.assert_array_equal(coupler.body.positions, state)
    assert guard.faulted and guard.bursts == 1
    assert guard.step() and guard.faulted
    assert guard.step() and not guard.faulted
    assert guard.positions()[0, 0] > good[0, 0]
    assert [r.levelname for r in caplog.records] == ["WARNING", "INFO"]
    assert "chain: non-finite positions (NaN or infinity)" in caplog.records[0].getMessage()


def test_an_organ_failing_every_other_frame_is_one_burst(monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="test.guard")
    coupler = ChainCoupler()
    guard = OrganGuard("chain", coupler, logging.getLogger("test.guard"), recovery_frames=3)
    real = coupler.step
    frame = [0]

    def flaky() -> None:
        frame[0] += 1
        if frame[0] % 2:
            raise ZeroDivisionError("every other frame")
        real()

    monkeypatch.setattr(coupler, "step", flaky)
    for _ in range(20):
        guard.step()
    assert guard.faulted and guard.bursts == 1
    monkeypatch.setattr(coupler, "step", real)
    for _ in range(3):
        guard.step()
    assert not guard.faulted
    assert [r.levelname for r in caplog.records] == ["WARNING", "INFO"]
