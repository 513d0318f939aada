"""Camera transition curves a lesson may name: s in [0, 1] of the elapsed time -> [0, 1] of the way.

"ease-in-out" is the smoothstep that server/camera.py's tweens already use, so a lesson that names
no easing moves exactly like a preset button.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["EASINGS", "ease"]


def _clamped(curve: Callable[[float], float]) -> Callable[[float], float]:
    def clamped(s: float) -> float:
        return curve(min(max(float(s), 0.0), 1.0))

    clamped.__doc__ = curve.__doc__
    return clamped


def _linear(s: float) -> float:
    """Constant speed."""
    return s


def _ease_in(s: float) -> float:
    """Starts at rest, arrives at full speed (quadratic)."""
    return s * s


def _ease_out(s: float) -> float:
    """Leaves at full speed, arrives at rest (quadratic)."""
    return s * (2.0 - s)


def _ease_in_out(s: float) -> float:
    """Starts and ends at rest (smoothstep)."""
    return s * s * (3.0 - 2.0 * s)


EASINGS: dict[str, Callable[[float], float]] = {
    "linear": _clamped(_linear),
    "ease-in": _clamped(_ease_in),
    "ease-out": _clamped(_ease_out),
    "ease-in-out": _clamped(_ease_in_out),
}


def ease(name: str, s: float) -> float:
    """Progress along transition ``name`` at elapsed fraction ``s`` (clamped to [0, 1])."""
    return EASINGS[name](s)
