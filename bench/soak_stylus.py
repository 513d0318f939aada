"""A presenter's stylus, scripted for the soak: press on the right lung, slide in circles, lift, again.

It drives the app's :class:`~server.stylus.StylusDesk` the way a presenter's Shift+drag does
(``StylusService._on_drag``): a ray picks the lung's surface, ``begin`` starts a denting stroke, each drag
update ``slide``s it to a newly picked point (viser sends about 20 a second), ``end`` lifts it. The desk's
UI-thread tick then feeds the 1 kHz loop and sends the dents to the simulation, as for a browser.
"""

from __future__ import annotations

import math
import threading

import numpy as np

__all__ = ["SOAK_SESSION", "ScriptedPresenterStylus"]

#: The stroke's session id: no browser has it (ids count up from 0; the lesson's touch is -1).
SOAK_SESSION = -2
ORGAN = "lung_R"
DEPTH_MM = 8.0
PRESS_S = 3.0
LIFTED_S = 1.0
DRAG_RATE_HZ = 20.0
SLIDE_RADIUS_M = 0.006
SLIDE_PERIOD_S = 2.0
#: The ray starts this far out along the surface normal, so it meets the breathing surface wherever it is.
RAY_START_M = 0.2


class ScriptedPresenterStylus:
    """Press-slide-lift cycles on ``ORGAN`` through ``desk`` on a thread of its own (module docstring)."""

    def __init__(self, desk) -> None:
        from .haptics_bench import _touch_point

        self.desk = desk
        # A flat spot with room outside it, so the tip reaches the lung before any other organ.
        self.point, self.normal = _touch_point(desk.surfaces, ORGAN)
        helper = np.array([0.0, 0.0, 1.0]) if abs(self.normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        self._u = np.cross(self.normal, helper)
        self._u /= np.linalg.norm(self._u)
        self._w = np.cross(self.normal, self._u)
        self.strokes = 0
        self.slides = 0
        self.missed = 0
        """Drag updates whose ray met no lung (a stroke then stays where it was, as for a browser)."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-stylus", daemon=True)

    def start(self) -> ScriptedPresenterStylus:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)
        self.desk.end(SOAK_SESSION)

    def _pick(self, angle: float):
        slide = SLIDE_RADIUS_M * ((math.cos(angle) - 1.0) * self._u + math.sin(angle) * self._w)
        origin = self.point + slide + RAY_START_M * self.normal
        return self.desk.pick(origin, -self.normal, only=ORGAN)

    def _run(self) -> None:
        period = 1.0 / DRAG_RATE_HZ
        updates = round(PRESS_S * DRAG_RATE_HZ)
        while not self._stop.is_set():
            hit = self._pick(0.0)
            if hit is None or not self.desk.begin(SOAK_SESSION, hit, DEPTH_MM, dents=True):
                self.missed += 1
                self._stop.wait(LIFTED_S)
                continue
            self.strokes += 1
            for k in range(1, updates + 1):
                if self._stop.wait(period):
                    return
                hit = self._pick(2.0 * math.pi * k * period / SLIDE_PERIOD_S)
                self.missed += hit is None
                self.desk.slide(SOAK_SESSION, hit)
                self.slides += 1
            self.desk.end(SOAK_SESSION)
            self._stop.wait(LIFTED_S)

    def contact(self) -> tuple[int, int]:
        """(ticks engaged, ticks touching) of the stroke's loop slot so far."""
        slot = self.desk.slot_of(SOAK_SESSION)
        return self.desk.loop.slot_ticks(slot) if slot is not None else (0, 0)
