"""The lungs' costal faces gliding up the pleura as the dome rises.

Below FRC the tendon rises by up to 45 mm (residual volume) while the chest wall beside it sinks a few
millimetres. A lung bound point for point to both would be crushed where they meet, in the costophrenic
recess, and its triangles would fold over. In life the lung's base slides up the parietal pleura, out of
the recess. So each costal vertex in a band above the diaphragmatic face slides, away from that face, by
the dome's rise relative to the wall under it, tapering from the full rise at the face to none at the
band's top.

The slide runs along a path laid once on the lung's own rest surface, which is smooth where the ribbed
wall is not (sliding on the wall itself collapses points onto the ribs' lower edges). The path follows the
gradient of a harmonic field (0 on the diaphragmatic face, 1 at the apex), whose flow lines neither cross
nor bunch. Every sample point on a path is bound to the wall like the costal face itself, so wherever the
vertex slides it stays against the wall.

In a deep breath the opposite happens: past the cone's stretch the dome proper sinks as a piston and the
lung's base goes down into the recess with it, so the band slides down the wall by its source's piston
drop, tapered the same way, along a second path straight down from each vertex.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from .binding import CarrierSpace, SurfaceBinding, _barycentric, _bound_point
from .geometry.meshing import edges_of, vertex_normals
from .geometry.spatial import TriangleIndex
from .harmonic import harmonic_solve

__all__ = ["PleuralSlide", "WallPaths"]

#: Path samples are first looked for this near the wall, and only those not found within the whole reach.
NEAR_M = 0.004
#: A path down the wall ends before a bound sample this many steps from the one before it.
DOWN_LEAP = 2.0
#: How much longer a path down may be than a neighbour's, per unit of distance between them.
DOWN_GROWTH = 0.5


@dataclass(frozen=True)
class WallPaths:
    """One path per sliding vertex, sampled ``step_m`` apart, every sample bound to the wall."""

    points: np.ndarray
    """(B, K, 3) rest-space samples; the first is the vertex's rest position."""
    longest: np.ndarray
    """(B,) the farthest a vertex may slide, in steps (where its path leaves the wall, or is cut)."""
    corners: np.ndarray
    """(B, K, 3) each sample's wall triangle; ``weights`` and ``offset`` complete the binding."""
    weights: np.ndarray
    offset: np.ndarray

    @staticmethod
    def bind(points: np.ndarray, wall: CarrierSpace, wall_rest: np.ndarray, reach_m: float,
             offset_range: tuple[float, float], leap_m: float | None = None,
             shorten: Callable[[np.ndarray], np.ndarray] | None = None) -> WallPaths:
        """Bind (B, K, 3) path samples to the wall, each path cut at its last sample within ``reach_m`` of
        the wall (the later samples repeat it), given ``leap_m`` before the first bound sample farther
        than that from the one before it, and then to what ``shorten`` makes of the (B,) lengths in
        steps; every offset is clipped to ``offset_range``."""
        count, samples = points.shape[:2]
        flat = points.reshape(-1, 3)
        # Nearly every sample lies within a few millimetres of the wall: searching the whole reach for all
        # of the lungs' 44,000 samples, twice, took 5 s.
        index = TriangleIndex(wall_rest, wall.faces, cell=reach_m)
        found = index.closest(flat, min(reach_m, NEAR_M))
        far = np.flatnonzero(found[2] < 0)
        for part, further in zip(found, index.closest(flat[far], reach_m)):
            part[far] = further
        within = (found[2] >= 0).reshape(count, samples)
        if not within[:, 0].all():
            raise ValueError("a band vertex has no wall within reach at rest")
        longest = np.where(within.all(axis=1), samples - 1, np.argmin(within, axis=1) - 1).astype(np.int64)
        if leap_m is not None:
            reached = np.where(within.reshape(-1, 1), found[1], flat).reshape(count, samples, 3)
            close = np.linalg.norm(np.diff(reached, axis=1), axis=2) <= leap_m
            longest = np.minimum(longest, np.where(close.all(axis=1), samples - 1, np.argmin(close, axis=1)))
        if shorten is not None:
            longest = np.minimum(longest, shorten(longest))
        clipped = np.minimum(np.arange(samples)[None, :], longest[:, None])
        kept = (np.arange(count)[:, None] * samples + clipped).ravel()
        points = np.ascontiguousarray(np.take_along_axis(points, clipped[:, :, None], axis=1))
        binding = SurfaceBinding.from_closest(points.reshape(-1, 3), wall, wall_rest,
                                              *(part[kept] for part in found), reach_m)
        return WallPaths(points, longest, binding.corners.reshape(count, samples, 3),
                         binding.weights.reshape(count, samples, 3),
                         np.ascontiguousarray(np.clip(binding.offset.reshape(count, samples), *offset_range)))


@dataclass(frozen=True)
class PleuralSlide:
    """Band vertices of a mesh, each with a path up and a path down the wall."""

    rows: np.ndarray
    """(B,) mesh rows of the sliding vertices."""
    source: np.ndarray
    """(B,) the diaphragmatic vertex nearest each (along the surface), whose rise or drop drives it."""
    taper: np.ndarray
    """(B,) share of that motion each slides: 1 at the diaphragmatic face, 0 at the band's top."""
    step_m: float
    up: WallPaths
    """Up the lung's own rest surface, out of the recess, as the dome rises."""
    down: WallPaths
    """Straight down from each vertex, into the recess, as the dome sinks as a piston."""

    @staticmethod
    def build(rest: np.ndarray, faces: np.ndarray, band: np.ndarray, floor: np.ndarray, apex: np.ndarray,
              wall: CarrierSpace, wall_rest: np.ndarray, reach_m: float, band_m: float, step_m: float,
              longest_m: float, offset_range: tuple[float, float]) -> PleuralSlide:
        """``band``: candidate rows, wall-borne (those within ``band_m`` of ``floor`` along the surface
        slide); ``floor``: the diaphragmatic rows; ``apex``: rows at the top of each closed part. Path
        samples keep within ``offset_range`` of their wall triangle (the costal face's own range at rest),
        so a path over a groove between ribs neither sinks into the rib beside it nor leaves a gap."""
        rest = np.asarray(rest, dtype=float)
        faces = np.asarray(faces, dtype=np.int64)
        band, floor, apex = (np.asarray(a, dtype=np.int64) for a in (band, floor, apex))
        if np.intersect1d(band, floor).size:
            raise ValueError("band and floor rows overlap: the diaphragmatic face does not slide")
        edges = np.unique(np.sort(edges_of(faces), axis=1), axis=0)
        distance, source = _surface_distance(rest, edges, floor)
        band = band[distance[band] < band_m]
        direction = _uphill(rest, faces, edges, floor, np.setdiff1d(apex, floor))
        samples = int(np.ceil(longest_m / step_m)) + 1
        up = _paths(rest, faces, direction, rest[band], step_m, samples)
        # Below the lung there is no surface of its own to follow. Straight down, bound to the wall, a
        # path keeps to it where the wall is near vertical; where the lower cage steps in under a rib its
        # bound samples leap across the rib's upper face, and the path ends there.
        down = rest[band][:, None, :] - step_m * np.arange(samples)[None, :, None] * np.array([0.0, 0.0, 1.0])
        # Neighbours whose paths end far apart would slide apart once both reach their ends (a triangle
        # beside the spine turned over so, its paths ending 8 and 12 mm down): each path is held within
        # DOWN_GROWTH of its neighbours' length per unit of distance between them.
        down = WallPaths.bind(down, wall, wall_rest, reach_m, offset_range, DOWN_LEAP * step_m,
                              lambda longest: _graded(longest, band, edges, rest, DOWN_GROWTH / step_m))
        return PleuralSlide(band, source[band].astype(np.int64), 1.0 - distance[band] / band_m, float(step_m),
                            WallPaths.bind(up, wall, wall_rest, reach_m, offset_range), down)

    @property
    def wall_rows(self) -> np.ndarray:
        """The wall carrier rows :meth:`place` reads."""
        return np.union1d(self.up.corners.ravel(), self.down.corners.ravel())

    def place(self, base: np.ndarray, rest: np.ndarray, wall_positions: np.ndarray,
              drop: np.ndarray | None = None) -> np.ndarray:
        """Move the band's rows of ``base`` (the carrier pose, every row already at its bound place) along
        their paths; returns the (B,) slides in metres, positive up. A vertex slides up by the rise of its
        diaphragmatic source relative to it (as the dome falls the recess opens and the bound pose already
        fits), or down by ``drop`` (B,), its source's piston descent (the dome proper sinking past the
        lung's bound costal face, which would otherwise be sheared against the base), whichever is more,
        each tapered."""
        if base.shape != rest.shape or base.ndim != 2 or base.shape[1] != 3:
            raise ValueError(f"base: expected shape {rest.shape} like rest, got {base.shape}")
        if not base.flags.c_contiguous or base.dtype != np.float64:
            raise ValueError("base: expected a C-contiguous float64 array (it is written in place)")
        wall = np.ascontiguousarray(wall_positions, dtype=np.float64)
        highest = max(int(self.up.corners.max(initial=-1)), int(self.down.corners.max(initial=-1)))
        if wall.ndim != 2 or wall.shape[1] != 3 or len(wall) <= highest:
            raise ValueError(f"wall_positions: expected (N, 3) with N > {highest}, got {np.shape(wall_positions)}")
        if drop is None:
            drop = np.zeros(len(self.rows))
        drop = np.ascontiguousarray(drop, dtype=np.float64)
        if drop.shape != self.rows.shape or not np.isfinite(drop).all():
            raise ValueError(f"drop: expected {len(self.rows)} finite values (one per band row), got shape "
                             f"{drop.shape}")
        slide = np.empty(len(self.rows))
        up, down = self.up, self.down
        _glide(base, np.ascontiguousarray(rest, dtype=np.float64), self.rows, self.source, self.taper, drop,
               self.step_m, up.longest, up.corners, up.weights, up.offset, down.longest, down.corners,
               down.weights, down.offset, wall, slide)
        return slide


@numba.njit(cache=True, nogil=True)
def _glide(base, rest, rows, source, taper, drop, step, up_longest, up_corners, up_weights, up_offset,
           down_longest, down_corners, down_weights, down_offset, wall, slide_out):
    """Each band row: its slide (up by the tapered rise of its source relative to it or down by the
    tapered drop, whichever is more, within its path) and its place between the two path samples around
    that slide, where the wall now carries them. Rows and sources are disjoint, so each row reads only its
    own and its source's pose."""
    last = up_corners.shape[1] - 2
    here = np.empty((2, 3))
    for i in range(rows.shape[0]):
        r, src = rows[i], source[i]
        rise = (base[src, 2] - rest[src, 2]) - (base[r, 2] - rest[r, 2])
        up = min(max(taper[i] * rise, 0.0), up_longest[i] * step)
        down = min(max(taper[i] * drop[i], 0.0), down_longest[i] * step)
        # The dome rises only below FRC and sinks as a piston only well above it; the carriers' rounding
        # alone must not pick the path.
        if up >= down:
            slide, corners, weights, offset = up, up_corners, up_weights, up_offset
            slide_out[i] = up
        else:
            slide, corners, weights, offset = down, down_corners, down_weights, down_offset
            slide_out[i] = -down
        steps = slide / step
        k = min(int(steps), last)
        along = steps - k
        for j in range(2):
            here[j, 0], here[j, 1], here[j, 2] = _bound_point(wall, corners[i, k + j], weights[i, k + j],
                                                              offset[i, k + j])
        for axis in range(3):
            base[r, axis] = here[0, axis] + along * (here[1, axis] - here[0, axis])


def _graded(longest: np.ndarray, rows: np.ndarray, edges: np.ndarray, rest: np.ndarray,
            steps_per_m: float) -> np.ndarray:
    """``longest`` (per row of ``rows``, in steps) lowered until no row's exceeds a neighbour's by more
    than ``steps_per_m`` times the edge between them."""
    local = np.full(len(rest), -1, dtype=np.int64)
    local[rows] = np.arange(len(rows))
    a, b = local[edges[:, 0]], local[edges[:, 1]]
    both = (a >= 0) & (b >= 0)
    a, b = a[both], b[both]
    allowance = steps_per_m * np.linalg.norm(rest[edges[both, 0]] - rest[edges[both, 1]], axis=1)
    graded = longest.astype(float)
    for _ in range(len(rows)):
        lowered = graded.copy()
        np.minimum.at(lowered, a, graded[b] + allowance)
        np.minimum.at(lowered, b, graded[a] + allowance)
        if np.array_equal(lowered, graded):
            break
        graded = lowered
    return np.floor(graded + 1e-9).astype(np.int64)


def _surface_distance(rest: np.ndarray, edges: np.ndarray, sources: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Along-the-edges distance from the nearest of ``sources``, and which source that is."""
    length = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    graph = coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(len(rest), len(rest))).tocsr()
    distance, _, source = dijkstra(graph, directed=False, indices=sources, min_only=True, return_predecessors=True)
    return distance, source


def _uphill(rest: np.ndarray, faces: np.ndarray, edges: np.ndarray, floor: np.ndarray, apex: np.ndarray) -> np.ndarray:
    """Unit tangent per vertex up the harmonic field that is 0 on ``floor`` and 1 on ``apex``."""
    fixed = np.concatenate([floor, apex])
    free = np.setdiff1d(np.arange(len(rest)), fixed)
    field = np.zeros(len(rest))
    field[apex] = 1.0
    field[free] = harmonic_solve(rest, faces, free, fixed, field[fixed][:, None])[:, 0]
    a, b = edges[:, 0], edges[:, 1]
    span = rest[b] - rest[a]
    slope = ((field[b] - field[a]) / np.einsum("ij,ij->i", span, span))[:, None] * span
    gradient = np.zeros_like(rest)
    np.add.at(gradient, a, slope)
    np.add.at(gradient, b, slope)
    normal = vertex_normals(rest, faces)
    gradient -= np.einsum("ij,ij->i", gradient, normal)[:, None] * normal
    return gradient / np.maximum(np.linalg.norm(gradient, axis=1, keepdims=True), 1e-12)


def _paths(rest: np.ndarray, faces: np.ndarray, direction: np.ndarray, start: np.ndarray, step_m: float,
           samples: int) -> np.ndarray:
    """(P, samples, 3) points walked ``step_m`` at a time along ``direction`` (interpolated over the
    triangle under each point) and put back on the surface each step."""
    index = TriangleIndex(rest, faces, cell=max(4 * step_m, 1e-3))
    points = np.empty((len(start), samples, 3))
    points[:, 0] = at = start
    for k in range(1, samples):
        _, under, face = index.closest(at, 4 * step_m)
        heading = np.einsum("pk,pkj->pj", _barycentric(under, index.triangles[face]), direction[faces[face]])
        heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-12)
        _, at, face = index.closest(at + step_m * heading, 4 * step_m)
        if (face < 0).any():
            raise ValueError("a sliding path left the lung's surface")
        points[:, k] = at
    return points
