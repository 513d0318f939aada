"""The heart carried by the diaphragm beneath it, and held at the great vessels above.

The fibrous pericardium is fused to the central tendon, and the great vessels tether the heart's top to
the mediastinum. Moved as one rigid body with the tendon, the heart sank 72 mm at TLC and rose 52 mm at
residual volume, the tilting, bending diaphragm passed 26 mm into its underside, and the lungs beside it
were left overlapping it. In life the heart's surface moves about 5 mm over a quiet breath (Shechter et
al. 2004, IEEE Trans Med Imaging 23:1046), far less than the tendon under it.

So each heart vertex takes a share of the motion of the diaphragm point straight below it: all of it at
the underside, none at the top, ``1 - (h / H) ** HEIGHT_EXPONENT`` at height h above the diaphragm (H, the
heart's greatest height above it), smoothed over the heart's surface. The underside rides the diaphragm
wherever it tilts or bends. Unsmoothed, a vertex h above the diaphragm stays at least
``h - (h / H) ** p * d >= h (1 - d / H)`` above it when the point below rises by d < H, so the diaphragm
cannot enter the heart, and the heights up a column keep their order while ``p (h / H) ** (p - 1) d < H``.
At residual volume that last bound fails at a few vertices high over the steep back of the diaphragm
(which rises by up to 0.78 H there); the smoothing keeps those columns in order, and the thorax's tests
check the result (no fold, the diaphragm at most 1 mm inside) at residual volume and TLC.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .geometry.meshing import vertex_neighbours

__all__ = ["HEIGHT_EXPONENT", "ON_DIAPHRAGM_M", "SHARE_SMOOTHING_PASSES", "HeartCarrier"]

#: Above 1 the heart's middle moves more with the diaphragm than a linear share gives, nearer the free
#: blend of the lungs' faces beside it. Lower, the left lung, bound to a heart that moves less, needs its
#: dome to sink further for the same volume, and its base folds at f = 0.3 (measured at 1 and 1.3, which
#: also fold 7 and 4 lung triangles at residual volume against 3 at 1.6).
HEIGHT_EXPONENT = 1.6
#: Passes of neighbour averaging over the share, the vertices within ``ON_DIAPHRAGM_M`` of the diaphragm
#: held at 1. Where the heart's back overhangs the steep slope behind the tendon, the height straight
#: down jumps 7 mm between vertices 3 mm apart; the raw share jumped with it, and at residual volume two
#: triangles there folded. Ten passes smooth the jump out (30 change nothing more).
SHARE_SMOOTHING_PASSES = 10
ON_DIAPHRAGM_M = 0.002


@dataclass(frozen=True)
class HeartCarrier:
    """Each heart vertex's diaphragm point (three diaphragm vertices and weights) and share of its motion."""

    rest: np.ndarray
    """(N, 3) the heart's rest vertices."""
    corners: np.ndarray
    """(N, 3) int64 diaphragm vertices of the triangle straight below each heart vertex."""
    weights: np.ndarray
    """(N, 3) barycentric weights of the point below in that triangle."""
    share: np.ndarray
    """(N,) share of that point's motion the vertex takes: 1 on the diaphragm, near 0 at the heart's top."""

    @staticmethod
    def build(heart_rest: np.ndarray, heart_faces: np.ndarray, diaphragm_rest: np.ndarray,
              upper_faces: np.ndarray) -> HeartCarrier:
        """``upper_faces``: the diaphragm's triangles that face the thorax (its thoracic surface)."""
        heart_rest = _points("heart_rest", heart_rest)
        heart_faces = np.asarray(heart_faces, dtype=np.int64)
        if heart_faces.ndim != 2 or heart_faces.shape[1] != 3 or len(heart_faces) == 0 \
                or heart_faces.min() < 0 or heart_faces.max() >= len(heart_rest):
            raise ValueError(f"heart_faces: expected shape (F, 3) with F > 0 and vertex indices in "
                             f"[0, {len(heart_rest)}), got shape {heart_faces.shape}")
        diaphragm_rest = _points("diaphragm_rest", diaphragm_rest)
        upper_faces = np.asarray(upper_faces, dtype=np.int64)
        if upper_faces.ndim != 2 or upper_faces.shape[1] != 3 or len(upper_faces) == 0:
            raise ValueError(f"upper_faces: expected shape (F, 3) with F > 0, got {upper_faces.shape}")
        if upper_faces.min() < 0 or upper_faces.max() >= len(diaphragm_rest):
            raise ValueError(f"upper_faces: vertex indices must lie in [0, {len(diaphragm_rest)})")
        face, weights, height = _below(heart_rest, diaphragm_rest, upper_faces)
        missing = np.flatnonzero(face < 0)
        if len(missing):
            raise ValueError(f"heart_rest: {len(missing)} vertices have no diaphragm below them "
                             f"(first: vertex {missing[0]} at {heart_rest[missing[0]].round(4).tolist()} m)")
        # A vertex sunk into the diaphragm (an external mesh may touch it loosely) rides it fully.
        height = np.clip(height, 0.0, None)
        if height.max() <= 0.0:
            raise ValueError("heart_rest: no vertex lies above the diaphragm's upper surface")
        on_diaphragm = height < ON_DIAPHRAGM_M
        share = np.where(on_diaphragm, 1.0, 1.0 - (height / height.max()) ** HEIGHT_EXPONENT)
        share = _smoothed(share, heart_faces, on_diaphragm)
        return HeartCarrier(heart_rest, np.ascontiguousarray(upper_faces[face]), weights, share)

    def pose(self, diaphragm_rest: np.ndarray, diaphragm_positions: np.ndarray) -> np.ndarray:
        """(N, 3) the heart's vertices with the diaphragm at ``diaphragm_positions``."""
        n = int(self.corners.max()) + 1
        for name, array in (("diaphragm_rest", diaphragm_rest), ("diaphragm_positions", diaphragm_positions)):
            if not (isinstance(array, np.ndarray) and array.dtype == np.float64 and array.ndim == 2
                    and array.shape[1] == 3 and len(array) >= n):
                raise ValueError(f"{name}: expected a float64 array of shape (V, 3) with V >= {n}, got "
                                 f"{getattr(array, 'dtype', type(array).__name__)} {np.shape(array)}")
        if diaphragm_positions.shape != diaphragm_rest.shape:
            raise ValueError(f"diaphragm_positions: shape {diaphragm_positions.shape} differs from "
                             f"diaphragm_rest's {diaphragm_rest.shape}")
        out = np.empty_like(self.rest)
        _carry(self.rest, self.corners, self.weights, self.share, diaphragm_rest, diaphragm_positions, out)
        return out


def _smoothed(share: np.ndarray, faces: np.ndarray, held: np.ndarray) -> np.ndarray:
    """``share`` averaged over each vertex's mesh neighbours ``SHARE_SMOOTHING_PASSES`` times, ``held``
    vertices kept; averages stay within the range of the values averaged."""
    offsets, neighbour = vertex_neighbours(len(share), faces)
    count = np.diff(offsets)
    owner = np.repeat(np.arange(len(share)), count)
    for _ in range(SHARE_SMOOTHING_PASSES):
        averaged = np.bincount(owner, weights=share[neighbour], minlength=len(share)) / np.maximum(count, 1)
        share = np.where(held, share, averaged)
    return share


def _points(name: str, array) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or not np.isfinite(array).all():
        raise ValueError(f"{name}: expected finite points of shape (N, 3), got shape {array.shape}")
    return array


def _below(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray):
    """For each point, the highest triangle under it in plan view (or, if every triangle there is above it,
    the lowest): its index (-1 if none), the barycentric weights of the point's plan position in it, and
    the height of the point above it (negative when the point is below it)."""
    tri = vertices[faces]
    lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    # Plan-view buckets a few triangles wide, so each point tests only the triangles near it.
    cell = 2.0 * float(np.median((hi - lo).max(axis=1))) + 1e-9
    origin = lo.min(axis=0)
    first = np.floor((lo - origin) / cell).astype(np.int64)
    last = np.floor((hi - origin) / cell).astype(np.int64)
    columns = int(last[:, 1].max()) + 1
    buckets: dict[int, list[int]] = {}
    for k in range(len(faces)):
        for i in range(first[k, 0], last[k, 0] + 1):
            for j in range(first[k, 1], last[k, 1] + 1):
                buckets.setdefault(i * columns + j, []).append(k)
    face = np.full(len(points), -1, dtype=np.int64)
    weights = np.zeros((len(points), 3))
    height = np.full(len(points), np.inf)
    keys = np.floor((points[:, :2] - origin) / cell).astype(np.int64)
    for p, (i, j) in enumerate(keys):
        candidates = np.asarray(buckets.get(int(i) * columns + int(j), []), dtype=np.int64)
        if not len(candidates):
            continue
        a, b, c = tri[candidates, 0], tri[candidates, 1], tri[candidates, 2]
        v0, v1, v2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2], points[p, :2] - a[:, :2]
        det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        ok = np.abs(det) > 1e-14
        safe = np.where(ok, det, 1.0)
        u = (v2[:, 0] * v1[:, 1] - v2[:, 1] * v1[:, 0]) / safe
        v = (v0[:, 0] * v2[:, 1] - v0[:, 1] * v2[:, 0]) / safe
        inside = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1.0 + 1e-9)
        z = (1.0 - u - v) * a[:, 2] + u * b[:, 2] + v * c[:, 2]
        if not inside.any():
            continue
        below = inside & (z <= points[p, 2])
        if below.any():
            best = int(np.flatnonzero(below)[np.argmax(z[below])])
        else:
            best = int(np.flatnonzero(inside)[np.argmin(np.where(inside, z, np.inf)[inside])])
        face[p] = candidates[best]
        weights[p] = (1.0 - u[best] - v[best], u[best], v[best])
        height[p] = points[p, 2] - z[best]
    return face, weights, height


@numba.njit(cache=True)
def _carry(rest, corners, weights, share, diaphragm_rest, diaphragm_positions, out):
    for i in range(rest.shape[0]):
        for axis in range(3):
            motion = 0.0
            for k in range(3):
                v = corners[i, k]
                motion += weights[i, k] * (diaphragm_positions[v, axis] - diaphragm_rest[v, axis])
            out[i, axis] = rest[i, axis] + share[i] * motion
