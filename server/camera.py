"""Camera presets and smooth, server-side camera moves.

viser applies a camera set from the server at once (no animation in the 1.1.1 client), so a
preset change is interpolated here and sent as a short stream of poses (about 300 bytes per step).
The offset from the look-at point is interpolated on the sphere and in length separately, so the
camera swings around the thorax instead of cutting through it.

Frame: RAS metres, +X the subject's right, +Y anterior, +Z superior; viser's up is +Z.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["PRESETS", "TRANSITION_S", "CameraPose", "CameraTween", "preset_pose", "scene_bounds"]

TRANSITION_S = 0.6
# Viewing directions from the look-at point to the camera.
PRESETS: dict[str, tuple[float, float, float]] = {
    "anterior": (0.0, 1.0, 0.0),
    "posterior": (0.0, -1.0, 0.0),
    "left": (-1.0, 0.0, 0.0),  # the subject's left is -X
    "right": (1.0, 0.0, 0.0),
    # Straight down would make +Z up degenerate; a slight forward tilt keeps the orbit stable.
    "superior": (0.0, 0.12, 1.0),
    "oblique": (-0.55, 0.75, 0.38),
}
# Distance from the thorax centre, in bounding radii, so the whole model fits a 75° view.
_DISTANCE_RADII = 1.9


@dataclass(frozen=True)
class CameraPose:
    position: np.ndarray
    look_at: np.ndarray

    def equals(self, other: CameraPose | None, tolerance: float = 1e-6) -> bool:
        return (
            other is not None
            and np.allclose(self.position, other.position, atol=tolerance)
            and np.allclose(self.look_at, other.look_at, atol=tolerance)
        )


def scene_bounds(organs) -> tuple[np.ndarray, float]:
    """(centre, radius) of every organ's rest vertices."""
    points = np.vstack([organ.vertices for organ in organs.values()])
    low, high = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (low + high)
    return centre, float(0.5 * np.linalg.norm(high - low))


def preset_pose(name: str, centre: np.ndarray, radius: float) -> CameraPose:
    if name not in PRESETS:
        raise ValueError(f"unknown camera preset {name!r}; known: {', '.join(PRESETS)}")
    direction = np.asarray(PRESETS[name], dtype=float)
    direction /= np.linalg.norm(direction)
    return CameraPose(
        np.asarray(centre) + _DISTANCE_RADII * radius * direction, np.asarray(centre, dtype=float)
    )


def _slerp(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    dot = float(np.clip(a @ b, -1.0, 1.0))
    angle = math.acos(dot)
    if angle < 1e-6:
        return a
    if math.pi - angle < 1e-3:
        # Opposite directions: any great circle will do; go over the top (+Z).
        helper = np.cross(a, np.array([0.0, 0.0, 1.0]))
        if np.linalg.norm(helper) < 1e-6:
            helper = np.cross(a, np.array([1.0, 0.0, 0.0]))
        mid = np.cross(helper / np.linalg.norm(helper), a)
        return _slerp(a, mid, 2 * s) if s < 0.5 else _slerp(mid, b, 2 * s - 1)
    return (math.sin((1 - s) * angle) * a + math.sin(s * angle) * b) / math.sin(angle)


def _ease(s: float) -> float:
    """Smoothstep: starts and ends at rest."""
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


class CameraTween:
    """Interpolates between two camera poses over ``duration_s`` of wall time.

    ``easing`` maps the elapsed fraction to the fraction of the way (a lesson may name its curve,
    ``server.lessons.EASINGS``); the default is the smoothstep the preset buttons use.
    """

    def __init__(
        self,
        start: CameraPose,
        end: CameraPose,
        duration_s: float = TRANSITION_S,
        now: float | None = None,
        easing: Callable[[float], float] | None = None,
    ) -> None:
        self.start, self.end = start, end
        self._easing = easing or _ease
        self.duration_s = max(float(duration_s), 1e-3)
        self.started = time.monotonic() if now is None else now
        a = start.position - start.look_at
        b = end.position - end.look_at
        self._length = (float(np.linalg.norm(a)), float(np.linalg.norm(b)))
        self._direction = (a / max(self._length[0], 1e-9), b / max(self._length[1], 1e-9))

    def pose_at(self, now: float) -> CameraPose:
        s = self._easing(min(max((now - self.started) / self.duration_s, 0.0), 1.0))
        look_at = self.start.look_at + s * (self.end.look_at - self.start.look_at)
        direction = _slerp(self._direction[0], self._direction[1], s)
        length = self._length[0] + s * (self._length[1] - self._length[0])
        return CameraPose(look_at + length * direction, look_at)

    def done(self, now: float) -> bool:
        return now - self.started >= self.duration_s
