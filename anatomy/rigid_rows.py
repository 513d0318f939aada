"""Points carried by rigid bones, posed together in one kernel.

Every frame the lungs read some 5,600 inner chest-wall vertices on the ribs and sternum, and the costal
cartilages' ends ride on 26 bones. Posing each bone's points with its own small product costs a Python
round trip per bone (0.23 ms a frame for the wall alone); one pass over all the wall's points costs
0.03 ms.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba
import numpy as np

from .cage import RigidPose

__all__ = ["RigidRows"]


@dataclass(frozen=True)
class RigidRows:
    """Rest points, each carried by one of ``carriers`` (rigid bodies named by organ id)."""

    carriers: tuple[str, ...]
    group: np.ndarray
    """(P,) index into ``carriers`` of each point's bone."""
    points: np.ndarray
    """(P, 3) rest positions."""

    @staticmethod
    def of(points_by_carrier: Sequence[tuple[str, np.ndarray]]) -> RigidRows:
        """``points_by_carrier``: (organ id, (n, 3) rest points) pairs; the points keep that order."""
        carriers, groups, points = [], [], []
        for carrier, rest in points_by_carrier:
            rest = np.asarray(rest, dtype=np.float64)
            if rest.ndim != 2 or rest.shape[1] != 3:
                raise ValueError(f"points of {carrier!r}: expected shape (n, 3), got {rest.shape}")
            if carrier not in carriers:
                carriers.append(carrier)
            groups.append(np.full(len(rest), carriers.index(carrier), dtype=np.int64))
            points.append(rest)
        return RigidRows(tuple(carriers),
                         np.concatenate(groups) if groups else np.zeros(0, dtype=np.int64),
                         np.ascontiguousarray(np.vstack(points)) if points else np.zeros((0, 3)))

    def pose(self, poses: Mapping[str, RigidPose]) -> np.ndarray:
        """(P, 3) every point where its bone's pose carries it."""
        missing = [carrier for carrier in self.carriers if carrier not in poses]
        if missing:
            raise KeyError(f"poses: no pose for {', '.join(missing)}")
        rotations = np.empty((len(self.carriers), 3, 3))
        translations = np.empty((len(self.carriers), 3))
        for k, carrier in enumerate(self.carriers):
            rotations[k] = poses[carrier].rotation
            translations[k] = poses[carrier].translation
        out = np.empty_like(self.points)
        _pose_rows(rotations, translations, self.group, self.points, out)
        return out


@numba.njit(cache=True, nogil=True)
def _pose_rows(rotations, translations, group, points, out):
    """out[p] = rotations[g] @ points[p] + translations[g], g = group[p]."""
    for p in range(points.shape[0]):
        g = group[p]
        for i in range(3):
            out[p, i] = (rotations[g, i, 0] * points[p, 0] + rotations[g, i, 1] * points[p, 1]
                         + rotations[g, i, 2] * points[p, 2] + translations[g, i])
