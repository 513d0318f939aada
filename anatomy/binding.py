"""Surface bindings: points glued to a moving carrier surface by barycentric coordinates.

A lung touches the parietal pleura over its whole costal face, and rests on the diaphragm. Each such
lung vertex is bound, at rest, to the closest triangle of the carrier surface: its barycentric
coordinates and its offset along the triangle's normal. Wherever the carrier surface goes (ribs turning,
intercostal sheets stretching, the diaphragm deforming), the bound point follows at the same place on
it, at the same distance, so contact neither opens a gap nor sinks in.

Carrier vertices are addressed in one concatenated "carrier space" (several organs' vertices stacked),
so one gather serves any mix of rigid and deformable carriers.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba
import numpy as np

from .geometry.spatial import TriangleIndex

__all__ = ["CarrierSpace", "SurfaceBinding"]


@dataclass(frozen=True)
class CarrierSpace:
    """Several organs' vertices stacked: organ ``ids[k]`` owns rows ``offsets[k]:offsets[k + 1]``."""

    ids: tuple[str, ...]
    offsets: np.ndarray
    faces: np.ndarray
    """(F, 3) triangles of all the organs, in carrier-space indices."""

    @staticmethod
    def of(organ_ids: Sequence[str], vertices: Mapping[str, np.ndarray], faces: Mapping[str, np.ndarray],
           face_masks: Mapping[str, np.ndarray] | None = None) -> CarrierSpace:
        offsets = np.zeros(len(organ_ids) + 1, dtype=np.int64)
        stacked_faces = []
        for k, organ_id in enumerate(organ_ids):
            offsets[k + 1] = offsets[k] + len(vertices[organ_id])
            organ_faces = np.asarray(faces[organ_id])
            if face_masks is not None and organ_id in face_masks:
                organ_faces = organ_faces[face_masks[organ_id]]
            stacked_faces.append(organ_faces + offsets[k])
        return CarrierSpace(tuple(organ_ids), offsets, np.vstack(stacked_faces).astype(np.int64))

    def stack(self, positions: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.vstack([positions[organ_id] for organ_id in self.ids])


@dataclass(frozen=True)
class SurfaceBinding:
    """Points bound to the triangles of a carrier space."""

    corners: np.ndarray
    """(P, 3) carrier-space vertex ids of each point's triangle."""
    weights: np.ndarray
    """(P, 3) barycentric coordinates of the closest point on that triangle."""
    offset: np.ndarray
    """(P,) signed distance from the triangle along its unit normal."""
    reach: np.ndarray
    """(P,) distance from each point to its triangle at rest (for reports and tests)."""

    @staticmethod
    def bind(points: np.ndarray, space: CarrierSpace, rest: np.ndarray, max_distance: float) -> SurfaceBinding:
        """Bind ``points`` (P, 3) to the closest triangles of ``space`` at its rest positions ``rest``."""
        index = TriangleIndex(rest, space.faces, cell=max(max_distance, 1e-9))
        return SurfaceBinding.from_closest(points, space, rest, *index.closest(points, max_distance), max_distance)

    @staticmethod
    def from_closest(points: np.ndarray, space: CarrierSpace, rest: np.ndarray, distance: np.ndarray,
                     closest: np.ndarray, face: np.ndarray, max_distance: float) -> SurfaceBinding:
        """:meth:`bind` from a closest-triangle query already made (``TriangleIndex.closest`` or
        ``closest_far`` over ``space.faces`` at ``rest``)."""
        if (face < 0).any():
            missing = int(np.flatnonzero(face < 0)[0])
            raise ValueError(f"point {missing} at {points[missing].tolist()} has no carrier surface within "
                             f"{max_distance} m")
        corners = space.faces[face]
        tri = rest[corners]
        weights = _barycentric(closest, tri)
        normal = _unit_normals(tri)
        offset = np.einsum("ij,ij->i", points - closest, normal)
        return SurfaceBinding(corners, weights, offset, distance)

    def follow(self, carrier_positions: np.ndarray) -> np.ndarray:
        """Where the bound points are when the carrier space's vertices are at ``carrier_positions``."""
        positions = np.ascontiguousarray(carrier_positions, dtype=np.float64)
        if positions.ndim != 2 or positions.shape[1] != 3 or (len(self.corners) and len(positions) <= self.corners.max()):
            raise ValueError(f"carrier_positions: expected (N, 3) with N > {int(self.corners.max(initial=-1))}, "
                             f"got {positions.shape}")
        out = np.empty((len(self.offset), 3))
        _follow(positions, np.ascontiguousarray(self.corners, dtype=np.int64),
                np.ascontiguousarray(self.weights, dtype=np.float64),
                np.ascontiguousarray(self.offset, dtype=np.float64), out)
        return out


def _unit_normals(tri: np.ndarray) -> np.ndarray:
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    return normal / np.where(length > 0, length, 1.0)


def _barycentric(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    denominator = d00 * d11 - d01 * d01
    denominator = np.where(denominator != 0, denominator, 1.0)
    v = (d11 * d20 - d01 * d21) / denominator
    w = (d00 * d21 - d01 * d20) / denominator
    return np.column_stack([1.0 - v - w, v, w])


@numba.njit(cache=True, nogil=True)
def _bound_point(positions, corners, weights, offset):
    """(x, y, z): the barycentric point ``weights`` on triangle ``corners`` plus ``offset`` along its unit
    normal (a degenerate triangle gives no normal, and its point sits on it)."""
    a, b, c = corners[0], corners[1], corners[2]
    e1x, e1y, e1z = positions[b, 0] - positions[a, 0], positions[b, 1] - positions[a, 1], positions[b, 2] - positions[a, 2]
    e2x, e2y, e2z = positions[c, 0] - positions[a, 0], positions[c, 1] - positions[a, 1], positions[c, 2] - positions[a, 2]
    nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    scale = offset / length if length > 0.0 else 0.0
    x = weights[0] * positions[a, 0] + weights[1] * positions[b, 0] + weights[2] * positions[c, 0] + scale * nx
    y = weights[0] * positions[a, 1] + weights[1] * positions[b, 1] + weights[2] * positions[c, 1] + scale * ny
    z = weights[0] * positions[a, 2] + weights[1] * positions[b, 2] + weights[2] * positions[c, 2] + scale * nz
    return x, y, z


@numba.njit(cache=True, nogil=True)
def _follow(positions, corners, weights, offset, out):
    """Each bound point where its triangle now carries it."""
    for p in range(corners.shape[0]):
        out[p, 0], out[p, 1], out[p, 2] = _bound_point(positions, corners[p], weights[p], offset[p])
