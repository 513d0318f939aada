"""Containing a numerical failure in one soft organ: it holds its last good state, the rest breathes on.

A ChainMail body cannot tear (every link stays inside its limits by construction), but a coupler's frame
can still go wrong in two ways:

* a **non-finite value**: a carrier that collapsed to a degenerate triangle gives a NaN binding, which
  ChainMail refuses (``ValueError``), or an overflow in the numerics raises (``ArithmeticError``), or a
  NaN reaches the positions some other way;
* a **conflict storm**: sponsors contradicting each other over a large share of the body, frame after
  frame. ChainMail's conflict policy then moves every element to the mean of two projections each frame,
  so the organ drifts away from its attachments: its carriers, not its tissue, are wrong.

Either way the organ would show garbage and hand it on: the diaphragm rides on the cartilages and the
lungs on both. :class:`OrganGuard` wraps one coupler's step. After a good frame it keeps a copy of the
body's state (``chainmail.Body.state``) and the positions the coupler gave; after a bad one it puts the
body back (``Body.restore``) and serves the kept positions, so the organs downstream keep moving against
a sane surface. It tries again every frame and recovers once ``RECOVERY_FRAMES`` frames in a row are good.

A burst (from the first bad frame to the recovery) is logged twice: a warning naming the organ and what
went wrong when it starts, an info line when it ends; nothing in between, however long it lasts.

Only numerical errors are contained. Any other exception is a bug and propagates (the simulation loop
then pauses and says so), rather than freeze an organ for a whole lecture behind one warning.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from chainmail import BodyState

__all__ = ["CONTAINED_ERRORS", "RECOVERY_FRAMES", "STORM_FRAMES", "STORM_SHARE", "OrganGuard"]

#: Errors a coupler's numerics raise on non-finite input (ChainMail's argument checks raise ValueError,
#: numpy's LinAlgError is one too) or on overflow and division by zero.
CONTAINED_ERRORS = (ArithmeticError, ValueError)
#: A conflict storm: more than this share of a body's elements in conflict ...
#: (The cartilages, the body that conflicts most, reach 12 % at the top of a deep breath and 25 % in a
#: forced vital capacity manoeuvre; the lungs and the diaphragm do not conflict while breathing.)
STORM_SHARE = 0.5
#: ... for this many frames in a row (half a second at 60 Hz: one frame's conflicts are the policy at
#: work, a run of them is a storm).
STORM_FRAMES = 30
#: A burst ends after this many good frames in a row, so an organ that fails every other frame is one
#: burst with one warning, not a warning every other frame.
RECOVERY_FRAMES = 30


class OrganGuard:
    """One coupler's step, with its failures contained (see the module docstring).

    Args:
        organ: the organ group the coupler moves (``"lungs"``), named in the log and the readouts.
        coupler: anything with ``step(...)``, ``positions()`` and a ChainMail ``body``; a ``base``
            attribute (the breathing carrier) and ``last_result`` (the last ``DeformResult``) are used
            when it has them.
        log: where bursts are reported.
    """

    def __init__(self, organ: str, coupler, log: logging.Logger, *, storm_share: float = STORM_SHARE,
                 storm_frames: int = STORM_FRAMES, recovery_frames: int = RECOVERY_FRAMES) -> None:
        self.organ = organ
        self.coupler = coupler
        self.log = log
        self.storm_share = float(storm_share)
        self.storm_frames = int(storm_frames)
        self.recovery_frames = int(recovery_frames)
        self.bursts = 0
        """Bursts so far (each logged once)."""
        self._stormy = 0
        self._good_run = 0
        self._held_frames = 0
        self._in_burst = False
        self.remember()

    @property
    def faulted(self) -> bool:
        """True from a failure until the organ has recovered (``recovery_frames`` good frames in a row)."""
        return self._in_burst

    def remember(self) -> None:
        """Take the coupler's current state as the last good one (at the start, and after a reset)."""
        self._saved = _Saved(self.coupler.body.state(), getattr(self.coupler, "base", None),
                             self.coupler.positions())
        self._shown = self._saved.positions
        self._stormy = 0

    def positions(self):
        """The coupler's ``positions()`` after its last kept frame: what the organs riding on it use."""
        return self._shown

    def step(self, *args, **kwargs) -> bool:
        """Run the coupler's step; False when it failed and the organ holds its last good state."""
        try:
            self.coupler.step(*args, **kwargs)
            positions = self.coupler.positions()
            problem = self._problem(positions)
        except CONTAINED_ERRORS as error:
            positions, problem = None, f"{type(error).__name__}: {error}"
        if problem is not None:
            self._hold(problem)
            return False
        if self._stormy == 0:
            # Only a calm frame is worth going back to: a storm's frames are already drifting.
            self._saved = _Saved(self.coupler.body.state(), getattr(self.coupler, "base", None), positions)
        self._shown = positions
        self._recovering()
        return True

    def _problem(self, positions) -> str | None:
        """Why this frame cannot be kept, or None."""
        arrays = positions.values() if isinstance(positions, Mapping) else (positions,)
        if not all(np.isfinite(array).all() for array in arrays):
            return "non-finite positions (NaN or infinity)"
        base = getattr(self.coupler, "base", None)
        if base is not None and not np.isfinite(base).all():
            return "a non-finite carrier (NaN or infinity)"
        result = getattr(self.coupler, "last_result", None)
        elements = self.coupler.body.n_elements
        if result is None or result.conflicts <= self.storm_share * elements:
            self._stormy = 0
            return None
        self._stormy += 1
        # While an organ recovers, one stormy frame is enough to hold it again: only calm frames count.
        if self._stormy < (1 if self._in_burst else self.storm_frames):
            return None
        return (f"conflict storm ({result.conflicts} of {elements} elements in conflict, "
                f"{self._stormy} frames in a row)")

    def _hold(self, problem: str) -> None:
        saved = self._saved
        self.coupler.body.restore(saved.state)
        if hasattr(self.coupler, "base"):
            self.coupler.base = saved.base
        self._shown = saved.positions
        self._stormy = 0
        self._good_run = 0
        if self._in_burst:
            self._held_frames += 1
            return
        self._in_burst = True
        self._held_frames = 1
        self.bursts += 1
        self.log.warning("%s: %s; holding its last good state while the rest breathes on (logged once "
                         "until it recovers)", self.organ, problem)

    def _recovering(self) -> None:
        if not self._in_burst:
            return
        self._good_run += 1
        if self._good_run >= self.recovery_frames:
            self._in_burst = False
            held = self._held_frames
            self.log.info("%s: recovered and moving again (%d frame%s held)", self.organ, held,
                          "" if held == 1 else "s")


@dataclass(frozen=True)
class _Saved:
    """A coupler's last good frame: its body's state, its carrier and the positions it gave."""

    state: BodyState
    base: np.ndarray | None
    positions: object
