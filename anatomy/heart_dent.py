"""The heart giving way where the lungs and the chest wall press into it.

Below FRC the diaphragm lifts the heart's front 20-25 mm behind the anterior chest wall while the wall
sinks 10 mm, so the heart slides about 30 mm up behind the lungs' anterior borders, which ride the wall,
and into the free band of lung around the face that rests on it. At residual volume, upright, 250 lung
vertices were inside the heart, up to 16 mm deep. The lungs cannot give way there: pushed off the heart
along its normal, their anterior borders left the chest wall by 11.5 mm. Where no lung lies between them,
the heart rose into the wall itself: 14 mm into the left costal cartilages 2-3, 8 mm into the sternum, 9 mm
into the main bronchi. The heart is the softer neighbour, so it takes the imprint of both.

Each frame, after the lungs have moved, the pressing points (lung vertices, and chest-wall and airway
vertices) that lay near the heart at rest are tested against the heart's surface. Each one inside it, or
nearer than ``CLEARANCE_M``, asks the corners of the heart triangle nearest it to sink by the shortfall.
The depths are spread a few rings over the heart's mesh (each vertex takes the larger of its own depth
and its neighbours' mean), so the imprint has sloping sides, and each heart vertex sinks by its share
(``give``) of its depth along its normal, smoothed over the imprint. The underside, which rides the
diaphragm, never moves, and the imprint fades out toward it.

The nearest triangle is tracked per pressing point: from the last one, a walk over the triangles around
its corners steps to a closer one while there is one (the heart is smooth and closed). A point is walked
only when it may have come within reach: each keeps its last gap as slack, less the most that any tracked
point and any heart vertex have moved since, so most frames walk only the few hundred points that lie
against the heart.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from .fold_guard import grow_rings, incident_faces
from .geometry.meshing import vertex_neighbours
from .geometry.spatial import TriangleIndex, _closest_on_triangle

__all__ = [
    "CLEARANCE_M",
    "MAX_DENT_M",
    "NORMAL_PASSES",
    "SEARCH_CELL_M",
    "SPREAD_PASSES",
    "TURNED_COS",
    "HeartDent",
]

#: How far outside the heart a pressing point is kept. The free band around the lungs' faces on the heart
#: lies 1 mm off it at rest, which this leaves alone.
CLEARANCE_M = 0.0005
#: Deepest imprint, m: the lungs' borders reach 16 mm into the carried heart at residual volume, and a
#: lung vertex tracked to the wrong triangle must not push the heart through itself.
MAX_DENT_M = 0.03
#: Rings over which an imprint's depth is spread. With none, the heart's triangles under a lung's edge
#: were left as steep as the edge; more passes widen the imprint without making it deeper.
SPREAD_PASSES = 4
#: Passes of neighbour averaging over the directions the imprint pushes along. The heart's generated mesh
#: turns its normals by up to 14 degrees over one 2.5 mm edge in places; pushed 10 mm along those, the
#: corners of a triangle at the top of the left ventricle crossed and it turned over at residual volume.
NORMAL_PASSES = 3
#: An imprint turning a triangle past this cosine (22 degrees) from the carried heart lists it for the fold
#: guard (``last_faces``). A fold is a turn against the surface around a triangle, and the imprint turns
#: that surface too: at residual volume, with all of the breath on the diaphragm, it turned one triangle
#: 37 degrees (unlisted past 45) and the surface beside it the other way, 98 degrees apart in all, and the
#: triangle folded. The chest wall's imprint is steeper: at f = -0.15 upright one it turned under 32
#: degrees folded. Testing every triangle an imprint moves cost 0.7-2 ms a frame.
TURNED_COS = 0.93
#: Most steps of the nearest-triangle walk per pressing point and frame (each crosses a triangle, about 3 mm);
#: a pose held after a jump may need many.
WALK_STEPS = 200
#: Grid cell of the searches for the heart triangle nearest a point far from it, m: finer grids visit more
#: cells, coarser ones more triangles (10 mm took 0.5 s for 68,000 points up to 40 mm away; 5 and 15 mm, 0.8
#: and 0.6 s).
SEARCH_CELL_M = 0.01


@dataclass
class HeartDent:
    """Pressing points ``rows`` (lung, chest-wall and airway points) tracked against the heart, and what the
    imprint needs of the heart's mesh."""

    rows: np.ndarray
    """(R,) ids of the pressing points tracked (rows of :meth:`imprint`'s ``pressing``)."""
    faces: np.ndarray
    """(F, 3) the heart's triangles."""
    incident_start: np.ndarray
    incident: np.ndarray
    """CSR lists of the triangles around each heart vertex."""
    neighbour_start: np.ndarray
    neighbours: np.ndarray
    """CSR lists of each heart vertex's neighbours along edges."""
    give: np.ndarray
    """(H,) share of the imprint's depth each heart vertex takes: 0 where it is held, 1 where it is free."""
    movable: np.ndarray
    """(H,) bool: the vertices that give at all."""
    nearest: np.ndarray
    """(R,) per row, the heart triangle nearest it when last walked."""
    slack: np.ndarray
    """(R,) how much nearer the heart each row may come before it is walked again."""
    last_points: np.ndarray
    last_heart: np.ndarray
    """The tracked rows' and the heart's positions at the last :meth:`imprint` (or at rest)."""
    last_pressing: int = 0
    """Rows inside the heart or within ``CLEARANCE_M`` of it at the last :meth:`imprint`."""
    last_depth_m: float = 0.0
    """The deepest imprint at the last :meth:`imprint`."""
    last_faces: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Sorted ids of the heart's triangles the last :meth:`imprint` turned past ``TURNED_COS`` from the
    carried heart: the ones that might have turned over, for a fold guard to test."""
    _depth: np.ndarray = field(repr=False, default=None)
    _slot: np.ndarray = field(repr=False, default=None)
    _heart_rows: np.ndarray = field(repr=False, default=None)
    _rows_used: int = field(repr=False, default=0)

    @staticmethod
    def build(pressing_rest: np.ndarray, rows: np.ndarray, heart_rest: np.ndarray, heart_faces: np.ndarray,
              give: np.ndarray, reach_m: float) -> HeartDent:
        """Tracks those of ``rows`` (ids of points that may press into the heart: lung vertices, chest-wall
        vertices) that lie within ``reach_m`` of the heart at rest."""
        pressing_rest = _points("pressing_rest", pressing_rest)
        heart_rest = _points("heart_rest", heart_rest)
        heart_faces = np.ascontiguousarray(heart_faces, dtype=np.int64)
        if heart_faces.ndim != 2 or heart_faces.shape[1] != 3 or not len(heart_faces) \
                or heart_faces.min() < 0 or heart_faces.max() >= len(heart_rest):
            raise ValueError(f"heart_faces: expected (F > 0, 3) corner ids in 0..{len(heart_rest) - 1}, got "
                             f"shape {heart_faces.shape}")
        rows = np.unique(np.asarray(rows, dtype=np.int64))
        if rows.size and (rows[0] < 0 or rows[-1] >= len(pressing_rest)):
            raise ValueError(f"rows: ids of pressing points must lie in 0..{len(pressing_rest) - 1}")
        give = np.asarray(give, dtype=np.float64)
        if give.shape != (len(heart_rest),) or not ((give >= 0.0) & (give <= 1.0)).all():
            raise ValueError(f"give: expected ({len(heart_rest)},) shares in [0, 1], got shape {give.shape}")
        if not reach_m > 0:
            raise ValueError(f"reach_m: expected a distance > 0, got {reach_m!r}")
        index = TriangleIndex(heart_rest, heart_faces, cell=min(reach_m, SEARCH_CELL_M))
        _, _, nearest = index.closest_far(pressing_rest[rows], reach_m)
        near = nearest >= 0
        incident_start, incident = incident_faces(len(heart_rest), heart_faces)
        neighbour_start, neighbours = vertex_neighbours(len(heart_rest), heart_faces)
        rows = rows[near]
        return HeartDent(rows, heart_faces, incident_start, incident,
                         neighbour_start.astype(np.int64), neighbours.astype(np.int64), give.copy(), give > 0.0,
                         np.ascontiguousarray(nearest[near], dtype=np.int64),
                         np.zeros(len(rows)), np.ascontiguousarray(pressing_rest[rows]), heart_rest.copy(),
                         _depth=np.zeros(len(heart_rest)), _slot=np.full(len(heart_rest), -1, dtype=np.int64),
                         _heart_rows=np.arange(len(heart_rest), dtype=np.int64))

    def imprint(self, pressing: np.ndarray, heart_positions: np.ndarray, below: int | None = None) -> np.ndarray:
        """The heart at ``heart_positions`` (H, 3; not changed) sunk where the tracked rows of ``pressing``
        are inside it or within ``CLEARANCE_M`` of it: a new array, or ``heart_positions`` itself when none
        is.

        ``below``: only the tracked rows with ids below it press this time (default: all). The others are
        neither tested nor tracked, and are walked afresh from their last triangles when next they press:
        a caller leaves out points that cannot reach the heart for a while, and brings them back where they
        left, for each tracked row still walked as the heart slides by costs time."""
        for name, array, rows in (("pressing", pressing, None), ("heart_positions", heart_positions,
                                                                              len(self.movable))):
            if not (isinstance(array, np.ndarray) and array.dtype == np.float64 and array.ndim == 2
                    and array.shape[1] == 3 and array.flags.c_contiguous):
                raise ValueError(f"{name}: expected a C-contiguous float64 array of shape (N, 3), got "
                                 f"{getattr(array, 'dtype', type(array).__name__)} {np.shape(array)}")
            if rows is not None and len(array) != rows:
                raise ValueError(f"{name}: expected {rows} rows, got {len(array)}")
        if len(self.rows) and len(pressing) <= self.rows[-1]:
            raise ValueError(f"pressing: expected more than {self.rows[-1]} rows, got {len(pressing)}")
        if below is not None and not (isinstance(below, (int, np.integer)) and 0 <= below <= len(pressing)):
            raise ValueError(f"below: expected None or a row id in 0..{len(pressing)}, got {below!r}")
        used = len(self.rows) if below is None else int(np.searchsorted(self.rows, below))
        # Rows left out for a while were not tracked meanwhile: their slack says nothing now.
        self.slack[self._rows_used:used] = 0.0
        self._rows_used = used
        depth = self._depth
        depth[:] = 0.0
        self.last_pressing = int(_find(pressing, self.rows[:used], self.last_points[:used], heart_positions,
                                       self._heart_rows, self.last_heart, self.faces, self.incident_start,
                                       self.incident, self.nearest[:used], self.slack[:used], CLEARANCE_M,
                                       WALK_STEPS, depth))
        self.last_depth_m = 0.0
        self.last_faces = np.zeros(0, dtype=np.int64)
        if not self.last_pressing:
            return heart_positions
        np.minimum(depth, MAX_DENT_M, out=depth)
        depth[~self.movable] = 0.0
        sunk = heart_positions.copy()
        turned = np.zeros(len(self.faces), dtype=np.bool_)
        self.last_depth_m = _sink(heart_positions, sunk, self.faces, self.incident_start, self.incident,
                                  self.neighbour_start, self.neighbours, self.give, self.movable, depth, self._slot,
                                  SPREAD_PASSES, NORMAL_PASSES, TURNED_COS, turned)
        self.last_faces = np.flatnonzero(turned)
        return sunk


@numba.njit(cache=True, nogil=True)
def _find(points, rows, last_points, heart, heart_rows, last_heart, faces, incident_start, incident, nearest,
          slack, clearance, steps, depth):
    """Walk the rows that may have come within ``clearance`` of the heart to their nearest triangles and
    raise those triangles' corners' ``depth`` to each such row's shortfall; returns the rows short.

    No surface point moves farther than its triangle's corners, so a row comes nearer the heart by at most
    its own motion plus the largest heart vertex's since the last call: that bounds the slack spent."""
    spent = _farthest_move(points, rows, last_points) + _farthest_move(heart, heart_rows, last_heart)
    count = 0
    # The slot whose walk last measured each triangle: one measured already in that walk was no nearer
    # than the best then, and the best only comes nearer, so it is not measured again. A step measured the
    # triangles on two of its corners twice, and most of the step before's again; skipping them took this
    # from 1.9 to 1.7 ms a frame at the end of a forced expiration, where some 1,900 rows walk.
    measured = np.full(faces.shape[0], -1, dtype=np.int64)
    for slot in range(rows.shape[0]):
        slack[slot] -= spent
        if slack[slot] > 0.0:
            continue
        r = rows[slot]
        px, py, pz = points[r, 0], points[r, 1], points[r, 2]
        best = nearest[slot]
        a, b, c = faces[best, 0], faces[best, 1], faces[best, 2]
        qx, qy, qz = _closest_on_triangle(px, py, pz, heart[a, 0], heart[a, 1], heart[a, 2],
                                          heart[b, 0], heart[b, 1], heart[b, 2], heart[c, 0], heart[c, 1], heart[c, 2])
        best_d2 = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
        # A row whose foot on its triangle is inside it (no nearer than its plane) sits at a local nearest
        # already: most rows each frame, since the surfaces move a fraction of a triangle.
        nx, ny, nz = _normal(heart, faces, best)
        plane = (px - heart[a, 0]) * nx + (py - heart[a, 1]) * ny + (pz - heart[a, 2]) * nz
        length2 = nx * nx + ny * ny + nz * nz
        settled = length2 > 0.0 and best_d2 - plane * plane / length2 <= 1e-12 * max(best_d2, 1e-12)
        measured[best] = slot
        for _ in range(0 if settled else steps):
            improved = False
            here = best
            for k in range(3):
                corner = faces[here, k]
                for m in range(incident_start[corner], incident_start[corner + 1]):
                    f = incident[m]
                    if measured[f] == slot:
                        continue
                    measured[f] = slot
                    a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
                    sx, sy, sz = _closest_on_triangle(px, py, pz, heart[a, 0], heart[a, 1], heart[a, 2],
                                                      heart[b, 0], heart[b, 1], heart[b, 2],
                                                      heart[c, 0], heart[c, 1], heart[c, 2])
                    d2 = (px - sx) ** 2 + (py - sy) ** 2 + (pz - sz) ** 2
                    if d2 < best_d2 - 1e-18:
                        best, best_d2, qx, qy, qz = f, d2, sx, sy, sz
                        improved = True
            if not improved:
                break
        nearest[slot] = best
        nx, ny, nz = _normal(heart, faces, best)
        length = np.sqrt(nx * nx + ny * ny + nz * nz)
        if length == 0.0:
            slack[slot] = 0.0
            continue
        gap = ((px - qx) * nx + (py - qy) * ny + (pz - qz) * nz) / length
        slack[slot] = gap - clearance
        if gap < clearance:
            for k in range(3):
                corner = faces[best, k]
                depth[corner] = max(depth[corner], clearance - gap)
            count += 1
    return count


@numba.njit(cache=True, nogil=True, inline="always")
def _farthest_move(points, rows, last):
    """How far the farthest of ``points[rows]`` moved from ``last`` (one row per entry of ``rows``), which
    becomes them."""
    farthest = 0.0
    for slot in range(rows.shape[0]):
        r = rows[slot]
        step2 = 0.0
        for axis in range(3):
            delta = points[r, axis] - last[slot, axis]
            step2 += delta * delta
            last[slot, axis] = points[r, axis]
        farthest = max(farthest, step2)
    return np.sqrt(farthest)


@numba.njit(cache=True, nogil=True)
def _sink(carried, sunk, faces, incident_start, incident, neighbour_start, neighbours, give, movable, depth, slot,
          passes, normal_passes, turned_cos, turned):
    """Spread ``depth`` (changed in place; positive only on movable vertices) ``passes`` rings over the movable
    vertices, scale it by ``give`` and move each vertex of ``sunk`` (a copy of ``carried``, changed in place)
    that far against its normal in ``carried`` (area-weighted, then averaged with its neighbours' in the
    imprint ``normal_passes`` times), marking in ``turned`` (F,) the triangles on them whose normal it turned
    past ``turned_cos``; returns the deepest. ``slot`` (H,) must be all -1, and is left so."""
    n = carried.shape[0]
    region = np.empty(n, dtype=np.int64)
    size = 0
    for v in range(n):
        if depth[v] > 0.0:
            slot[v] = size
            region[size] = v
            size += 1
    size = grow_rings(region, size, passes, neighbour_start, neighbours, movable, slot)
    raw = np.empty(size)
    spread = np.empty(size)
    for i in range(size):
        raw[i] = depth[region[i]]
    for _ in range(passes):
        for i in range(size):
            v = region[i]
            total = 0.0
            for m in range(neighbour_start[v], neighbour_start[v + 1]):
                total += depth[neighbours[m]]
            count = neighbour_start[v + 1] - neighbour_start[v]
            spread[i] = max(raw[i], total / count if count else 0.0)
        for i in range(size):
            depth[region[i]] = spread[i]
    for i in range(size):
        depth[region[i]] *= give[region[i]]
    normals = np.zeros((size, 3))
    for i in range(size):
        v = region[i]
        for m in range(incident_start[v], incident_start[v + 1]):
            nx, ny, nz = _normal(carried, faces, incident[m])
            normals[i, 0] += nx
            normals[i, 1] += ny
            normals[i, 2] += nz
    _unit_rows(normals)
    smoothed = np.empty((size, 3))
    for _ in range(normal_passes):
        for i in range(size):
            v = region[i]
            for axis in range(3):
                smoothed[i, axis] = normals[i, axis]
            for m in range(neighbour_start[v], neighbour_start[v + 1]):
                j = slot[neighbours[m]]
                if j >= 0:
                    for axis in range(3):
                        smoothed[i, axis] += normals[j, axis]
        normals[:] = smoothed
        _unit_rows(normals)
    for i in range(size):
        v = region[i]
        for axis in range(3):
            sunk[v, axis] = carried[v, axis] - depth[v] * normals[i, axis]
    # Each triangle once, though up to three of its corners sank (1.8 against 1.25 ms for this kernel at
    # the end of a forced expiration, 3,900 vertices sunk).
    tested = np.zeros(faces.shape[0], dtype=np.bool_)
    for i in range(size):
        v = region[i]
        if depth[v] <= 0.0:
            continue
        for m in range(incident_start[v], incident_start[v + 1]):
            f = incident[m]
            if tested[f]:
                continue
            tested[f] = True
            bx, by, bz = _normal(carried, faces, f)
            ax, ay, az = _normal(sunk, faces, f)
            if bx * ax + by * ay + bz * az < turned_cos * np.sqrt((bx * bx + by * by + bz * bz)
                                                                  * (ax * ax + ay * ay + az * az)):
                turned[f] = True
    deepest = 0.0
    for i in range(size):
        v = region[i]
        slot[v] = -1
        deepest = max(deepest, depth[v])
    return deepest


@numba.njit(cache=True, nogil=True)
def _unit_rows(vectors):
    for i in range(vectors.shape[0]):
        length = np.sqrt(vectors[i, 0] ** 2 + vectors[i, 1] ** 2 + vectors[i, 2] ** 2)
        for axis in range(3):
            vectors[i, axis] = vectors[i, axis] / length if length > 0.0 else 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def _normal(points, faces, f):
    """Triangle ``f``'s normal (not normalised: twice its area long)."""
    a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
    e1x, e1y, e1z = points[b, 0] - points[a, 0], points[b, 1] - points[a, 1], points[b, 2] - points[a, 2]
    e2x, e2y, e2z = points[c, 0] - points[a, 0], points[c, 1] - points[a, 1], points[c, 2] - points[a, 2]
    return e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x


def _points(name: str, array) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or not np.isfinite(array).all():
        raise ValueError(f"{name}: expected finite points of shape (N, 3), got shape {array.shape}")
    return array
