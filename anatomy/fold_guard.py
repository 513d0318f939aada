"""Catching a soft surface's folds as they happen and smoothing them out.

The fitted triangulation (:mod:`anatomy.triangulation_fit`) leaves the lungs unfolded in the breathing styles
used every day, but a few triangles still turn over when one hemidiaphragm is paralysed or when a breath is
made by the diaphragm or the rib cage alone: corners in the blend near the heart that the heart lifts past
their neighbours, and the last row of the base dragged past the costal rows beside it by a descending dome.
The faces that can turn are found once, from the poses the fit probes (every face that came within
``WATCH_COS`` of turning, and the faces around them); each frame the guard tests only those, with the same
test as :func:`anatomy.triangulation_fit.turned_over`, and where one is turned over it moves the corners around
it toward their neighbours' mean, a few times, until none is. Corners held to a surface move only a few
millimetres (``cap_m``, per corner), so a lung stays on its chest wall; free corners move as far as the
smoothing takes them. A pose that smoothing cannot mend is smoothed once more from the start, over a wider
neighbourhood and with the caps doubled, which costs only the rare frames that need it. The diaphragm and
the heart have guards of their own, found the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .geometry.meshing import face_normals, vertex_neighbours
from .triangulation_fit import facing

__all__ = ["FoldGuard", "grow_rings", "incident_faces", "watched_faces"]

#: Faces whose normal came within this cosine of turning over in a probed pose are watched.
WATCH_COS = 0.5
#: Rings of faces around those that are watched too: the probes hold the breath only every 0.05 of the
#: inspiratory capacity, and a neighbour can come nearer turning over between them. (Faces beside the
#: corners a mend moves are tested as it goes, watched or not.)
WATCH_RINGS = 1
#: A watched face is mended when its normal is this close to turning over (a margin for the incremental
#: rotation the kernel tracks, which can lag the exact one by a little after a jump in pose).
MEND_COS = 0.02
#: Smoothing rounds at most per frame, and how far each moves a corner toward its neighbours' mean.
MEND_ROUNDS = 20
MEND_STEP = 0.5
#: Rings of corners around a turned-over face that one smoothing round moves.
MEND_RINGS = 1
#: Where that leaves a face turned over, the pose is smoothed again from the start with more rounds, more
#: rings and caps this many times larger. With all of a breath on the diaphragm, at f = -0.274, the dome
#: lifts the right lung's base 13 mm past the free row 11 mm above it, beside the heart; a 3 mm cap on its
#: dome-bound corner could not turn its face back, 6 mm with two rings and 40 rounds did. Since the heart
#: was kept off the sternum and the carina the lungs shaped beside it need three rings there; the mend
#: moves no bound corner more than the doubled cap off its surface. A wider first smoothing would cost
#: every mended frame.
ESCALATED_ROUNDS = 40
ESCALATED_RINGS = 3
ESCALATED_CAP_FACTOR = 2.0
#: Most iterations of the rotation tracker per face and frame; it starts from the last frame's rotation and
#: stops once a step turns it by less than ``ROTATION_TOLERANCE`` radians, which moves a face's cosine by
#: far less than ``MEND_COS`` (tracking to a nanoradian took 2 ms a frame while breathing).
ROTATION_ITERATIONS = 100
ROTATION_TOLERANCE = 1e-3
#: The tolerance while a held pose is settled (``FoldGuard.rotation_tolerance``), once per pose: after a
#: jump the tracker's steps shrink below ``ROTATION_TOLERANCE`` before it has caught up. Settled at
#: f = -0.114 with the left side paralysed, 0.08 of the inspiratory capacity from the heart guard's last
#: pose, a heart triangle that had turned over was passed as sound at 1e-3 and mended at 1e-4. Every
#: breathing frame at 1e-4 cost up to 0.26 ms more (the quiet pattern's median, 4.92 to 5.18 ms).
SETTLING_ROTATION_TOLERANCE = 1e-4


def watched_faces(rest: np.ndarray, faces: np.ndarray, poses: np.ndarray, min_cos: float = WATCH_COS,
                  rings: int = WATCH_RINGS) -> np.ndarray:
    """Sorted ids of the faces that came within ``min_cos`` of turning over in any of ``poses`` (K, N, 3),
    with ``rings`` rings of faces around them."""
    faces = np.asarray(faces, dtype=np.int64)
    close = np.flatnonzero((facing(rest, poses, faces) < min_cos).any(axis=0))
    return _grown(faces, close, rings, len(rest))


def _grown(faces: np.ndarray, chosen: np.ndarray, rings: int, vertex_count: int) -> np.ndarray:
    taken = np.zeros(len(faces), dtype=bool)
    taken[chosen] = True
    for _ in range(rings):
        corners = np.zeros(vertex_count, dtype=bool)
        corners[faces[taken].ravel()] = True
        taken |= corners[faces].any(axis=1)
    return np.flatnonzero(taken)


@dataclass
class FoldGuard:
    """Watches ``watch`` faces of one surface and mends those that turn over (see the module's notes)."""

    faces: np.ndarray
    watch: np.ndarray
    movable: np.ndarray
    """(N,) bool: corners the mending may move (the anchored ones stay put)."""
    cap_m: np.ndarray
    """(N,) how far mending may move each corner (infinite for a free one)."""
    neighbour_start: np.ndarray
    neighbours: np.ndarray
    rest_edges: np.ndarray
    rest_normals: np.ndarray
    rotations: np.ndarray
    """(F, 4) per face, the quaternion of the last rotation found (the tracker's warm start)."""
    incident_start: np.ndarray
    incident: np.ndarray
    _watch_corners: np.ndarray
    _watch_local: np.ndarray
    last_mended: int = 0
    """Faces found turned over in the last :meth:`mend` (before mending)."""
    last_unmended: int = 0
    """Faces still turned over in the pose the last :meth:`mend` kept (0 unless its rounds ran out)."""
    rotation_tolerance: float = ROTATION_TOLERANCE
    """The tracker's stopping step, radians (``SETTLING_ROTATION_TOLERANCE`` while a pose is settled)."""

    @staticmethod
    def build(rest: np.ndarray, faces: np.ndarray, watch: np.ndarray, movable: np.ndarray,
              cap_m: np.ndarray) -> FoldGuard:
        """``movable``: (N,) bool, the corners mending may move; ``cap_m``: (N,) how far each may move
        (``np.inf`` for a free corner; a corner held to a surface should stay near it)."""
        rest = np.asarray(rest, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        watch = np.unique(np.asarray(watch, dtype=np.int64))
        movable = np.asarray(movable, dtype=bool)
        cap_m = np.asarray(cap_m, dtype=np.float64)
        if rest.ndim != 2 or rest.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"rest and faces: expected (N, 3) and (F, 3), got {rest.shape} and {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(rest)):
            raise ValueError(f"faces: corner ids must lie in 0..{len(rest) - 1}")
        if watch.size and (watch[0] < 0 or watch[-1] >= len(faces)):
            raise ValueError(f"watch: face ids must lie in 0..{len(faces) - 1}")
        if movable.shape != (len(rest),):
            raise ValueError(f"movable: expected ({len(rest)},) booleans, got shape {movable.shape}")
        if cap_m.shape != (len(rest),) or np.isnan(cap_m).any() or (cap_m < 0.0).any():
            raise ValueError(f"cap_m: expected ({len(rest)},) distances >= 0 (inf for no cap), got shape "
                             f"{cap_m.shape} with smallest {np.nanmin(cap_m, initial=np.inf)}")
        neighbour_start, neighbours = vertex_neighbours(len(rest), faces)
        owners = np.repeat(np.arange(len(rest)), np.diff(neighbour_start))
        rest_edges = np.ascontiguousarray(rest[neighbours] - rest[owners])
        normals = face_normals(rest, faces)
        rotations = np.zeros((len(faces), 4))
        rotations[:, 0] = 1.0
        return FoldGuard(faces, watch, movable, cap_m, neighbour_start, neighbours, rest_edges,
                         np.ascontiguousarray(normals), rotations, *incident_faces(len(rest), faces),
                         *_corners_of(faces, watch, len(rest)))

    def turned(self, positions: np.ndarray, which: np.ndarray | None = None,
               min_cos: float = 0.0) -> np.ndarray:
        """Ids among ``which`` (default: the watched faces) whose normal is within ``min_cos`` of turning
        over relative to the surface around them (``min_cos`` 0: turned over, as ``turned_over``)."""
        positions = self._checked(positions)
        if which is None:
            which, corners, local = self.watch, self._watch_corners, self._watch_local
        else:
            which = np.ascontiguousarray(which, dtype=np.int64)
            corners, local = _corners_of(self.faces, which, len(self.movable))
        found = np.empty(len(which), dtype=np.int64)
        count = _turned_kernel(positions, self.rest_edges, self.neighbour_start, self.neighbours, self.faces,
                               which, corners, local, self.rest_normals, self.rotations, float(min_cos),
                               ROTATION_ITERATIONS, self.rotation_tolerance, found)
        return found[:count]

    def mend(self, positions: np.ndarray, also: np.ndarray | None = None) -> None:
        """Smooth ``positions`` (N, 3) in place until no watched face (nor any of ``also``, sorted face ids
        watched this once) is turned over, or the rounds run out; then the round with the fewest turned-over
        faces is kept (so mending never makes a pose worse). A pose the first smoothing cannot mend is
        smoothed again from the start, wider (``ESCALATED_*``)."""
        positions = self._checked(positions)
        if also is not None:
            also = np.asarray(also, dtype=np.int64)
            if also.size and (also.min() < 0 or also.max() >= len(self.faces)):
                raise ValueError(f"also: face ids must lie in 0..{len(self.faces) - 1}")
        watch = self.watch if also is None else _distinct(np.concatenate([self.watch, also]), len(self.faces))
        bad = self.turned(positions, None if also is None else watch, MEND_COS)
        self.last_mended = len(bad)
        self.last_unmended = len(bad)
        if not len(bad):
            return
        start = positions.copy()
        best, left = self._smoothed(positions, start, bad, MEND_ROUNDS, MEND_RINGS, self.cap_m, watch)
        if left:
            positions[:] = start
            wider, wider_left = self._smoothed(positions, start, bad, ESCALATED_ROUNDS, ESCALATED_RINGS,
                                               ESCALATED_CAP_FACTOR * self.cap_m, watch)
            if wider_left < left:
                best, left = wider, wider_left
        self.last_unmended = left
        positions[:] = best

    def _smoothed(self, positions: np.ndarray, start: np.ndarray, bad: np.ndarray, rounds: int, rings: int,
                  cap_m: np.ndarray, watch: np.ndarray) -> tuple[np.ndarray, int]:
        """Up to ``rounds`` rounds smoothing ``positions`` (changed) from ``start``, where the ``bad`` faces
        are turned over, moving their corners and ``rings`` rings around them, each at most ``cap_m`` from
        ``start``, and testing ``watch`` and the faces beside the moved corners after each. Returns the round
        with the fewest turned-over faces (``start`` if none has fewer than ``bad``) and that count."""
        best, fewest = start, len(bad)
        capped = np.isfinite(cap_m)
        counts = np.diff(self.neighbour_start).astype(np.float64)
        for _ in range(rounds):
            corners = _ringed(self.faces[bad].ravel(), self.neighbour_start, self.neighbours, rings, len(positions))
            moving = np.flatnonzero(corners & self.movable)
            if not len(moving):
                break
            mean = _neighbour_sums(positions, self.neighbour_start, self.neighbours, moving) / counts[moving, None]
            positions[moving] += MEND_STEP * (mean - positions[moving])
            held = moving[capped[moving]]
            offset = positions[held] - start[held]
            distance = np.linalg.norm(offset, axis=1)
            over = distance > cap_m[held]
            held, offset, distance = held[over], offset[over], distance[over]
            positions[held] = start[held] + offset * (cap_m[held] / distance)[:, None]
            bad = self._retested(positions, watch, moving, bad)
            if len(bad) < fewest:
                best, fewest = positions.copy(), len(bad)
            if not len(bad):
                break
        return best, fewest

    def _retested(self, positions: np.ndarray, watch: np.ndarray, moved: np.ndarray,
                  bad: np.ndarray) -> np.ndarray:
        """The faces turned over now that the corners ``moved`` have moved, among ``watch`` and the faces on
        the moved corners (beyond the watch list, those may turn as their corners move); ``bad`` lists those
        turned over before.

        A face's test reads only its corners and their neighbours, so a face none of whose corners is a moved
        one or a neighbour of one keeps its verdict from ``bad``. An imprint at residual volume lists some
        3,700 faces for a round that moves a few dozen corners, and testing them all again took about 0.45 ms
        a round, each frame of a forced expiration's end."""
        touched = np.zeros(len(positions), dtype=np.bool_)
        touched[moved] = True
        touched[self.neighbours[_rows_of(self.neighbour_start, moved)]] = True
        reached = np.zeros(len(self.faces), dtype=np.bool_)
        reached[self.incident[_rows_of(self.incident_start, np.flatnonzero(touched))]] = True
        listed = np.zeros(len(self.faces), dtype=np.bool_)
        listed[watch] = True
        listed[self.incident[_rows_of(self.incident_start, moved)]] = True
        still = bad[listed[bad] & ~reached[bad]]
        retest = np.flatnonzero(reached & listed)
        return _distinct(np.concatenate([still, self.turned(positions, retest, MEND_COS)]), len(self.faces))

    def _checked(self, positions: np.ndarray) -> np.ndarray:
        if not (isinstance(positions, np.ndarray) and positions.dtype == np.float64
                and positions.shape == (len(self.movable), 3) and positions.flags.c_contiguous):
            raise ValueError(f"positions: expected a C-contiguous float64 array of shape ({len(self.movable)}, 3), "
                             f"got {getattr(positions, 'shape', type(positions).__name__)}")
        return positions


def incident_faces(n_vertices: int, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists (starts (N+1,), face ids) of the faces on each vertex, in face order, as int64."""
    faces = np.asarray(faces, dtype=np.int64)
    by_corner = np.argsort(faces.ravel(), kind="stable")
    start = np.searchsorted(faces.ravel()[by_corner], np.arange(n_vertices + 1)).astype(np.int64)
    return start, (by_corner // 3).astype(np.int64)


def _corners_of(faces: np.ndarray, which: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The distinct corners of faces ``which`` (sorted), and each face's corners as rows into them."""
    chosen = faces[which]
    corners = _distinct(chosen.ravel(), n_vertices)
    row = np.empty(n_vertices, dtype=np.int64)
    row[corners] = np.arange(len(corners))
    return corners, np.ascontiguousarray(row[chosen])


def _distinct(ids: np.ndarray, size: int) -> np.ndarray:
    """The sorted distinct values of ``ids`` (all in 0..size-1), as ``np.unique`` gives them: marked off in a
    boolean array, some twenty times faster than its sort for the 4,000 faces an imprint at residual volume
    lists besides the guard's own (0.03 against 0.5-0.7 ms, each frame of a forced expiration's end)."""
    seen = np.zeros(size, dtype=np.bool_)
    seen[ids] = True
    return np.flatnonzero(seen)


def _rows_of(start: np.ndarray, items: np.ndarray) -> np.ndarray:
    """The concatenated CSR rows ``start[i]:start[i + 1]`` of ``items``."""
    lengths = start[items + 1] - start[items]
    offsets = np.repeat(start[items] - np.cumsum(lengths) + lengths, lengths)
    return offsets + np.arange(int(lengths.sum()))


@numba.njit(cache=True, nogil=True)
def _ringed(seeds, start, neighbours, rings, count):
    """(count,) bool: ``seeds`` and the vertices up to ``rings`` edges from them. Grown from the last ring
    alone, not by testing every edge of the surface each ring: on the lungs' 38,700 edges that cost a
    mending round about 0.2 ms, some 40 rounds a frame where a pose needs the wider smoothing."""
    slot = np.full(count, -1, dtype=np.int64)
    order = np.empty(count, dtype=np.int64)
    size = 0
    for v in seeds:
        if slot[v] < 0:
            slot[v] = size
            order[size] = v
            size += 1
    grow_rings(order, size, rings, start, neighbours, np.ones(count, dtype=np.bool_), slot)
    return slot >= 0


@numba.njit(cache=True, nogil=True)
def grow_rings(order, size, rings, start, neighbours, allowed, slot):
    """Adds to the vertices ``order[:size]`` those up to ``rings`` edges (CSR ``start``, ``neighbours``) from
    them through ``allowed`` ones, ring by ring, each numbered in ``slot`` (-1 for a vertex not yet taken) by
    its place in ``order``; returns the new size."""
    begin = 0
    for _ in range(rings):
        end = size
        for i in range(begin, end):
            v = order[i]
            for k in range(start[v], start[v + 1]):
                u = neighbours[k]
                if allowed[u] and slot[u] < 0:
                    slot[u] = size
                    order[size] = u
                    size += 1
        begin = end
    return size


@numba.njit(cache=True, nogil=True)
def _neighbour_sums(positions, start, neighbours, items):
    sums = np.zeros((len(items), 3))
    for row in range(len(items)):
        v = items[row]
        for k in range(start[v], start[v + 1]):
            for axis in range(3):
                sums[row, axis] += positions[neighbours[k], axis]
    return sums


@numba.njit(cache=True, nogil=True)
def _turned_kernel(positions, rest_edges, start, neighbours, faces, which, corners, local, rest_normals,
                   rotations, min_cos, iterations, tolerance, found):
    """For each face in ``which`` (its corners: rows ``local`` into ``corners``): the rotation that best
    carries the rest edges around its corners onto their present ones (tracked from ``rotations``, the last
    frame's, by the iteration of Mueller et al., "A robust method to extract the rotational part of
    deformations", 2016), then whether the face's present normal lies within ``min_cos`` of turning against
    its carried rest normal. Writes those faces to ``found`` and returns how many."""
    # Each corner's sum over its edges of (present edge) (rest edge)^T, shared by the faces on it.
    per_corner = np.zeros((len(corners), 3, 3))
    for row in range(len(corners)):
        v = corners[row]
        for k in range(start[v], start[v + 1]):
            u = neighbours[k]
            for i in range(3):
                now = positions[u, i] - positions[v, i]
                for j in range(3):
                    per_corner[row, i, j] += now * rest_edges[k, j]
    count = 0
    a = np.empty((3, 3))
    for slot in range(len(which)):
        face = which[slot]
        for i in range(3):
            for j in range(3):
                a[i, j] = per_corner[local[slot, 0], i, j] + per_corner[local[slot, 1], i, j] \
                    + per_corner[local[slot, 2], i, j]
        i0, i1, i2 = faces[face, 0], faces[face, 1], faces[face, 2]
        e1x = positions[i1, 0] - positions[i0, 0]
        e1y = positions[i1, 1] - positions[i0, 1]
        e1z = positions[i1, 2] - positions[i0, 2]
        e2x = positions[i2, 0] - positions[i0, 0]
        e2y = positions[i2, 1] - positions[i0, 1]
        e2z = positions[i2, 2] - positions[i0, 2]
        mx = e1y * e2z - e1z * e2y
        my = e1z * e2x - e1x * e2z
        mz = e1x * e2y - e1y * e2x
        length = np.sqrt(mx * mx + my * my + mz * mz)
        if length > 0.0:
            mx, my, mz = mx / length, my / length, mz / length
        nx, ny, nz = rest_normals[face, 0], rest_normals[face, 1], rest_normals[face, 2]
        w, x, y, z = rotations[face, 0], rotations[face, 1], rotations[face, 2], rotations[face, 3]
        for _ in range(iterations):
            r00 = 1.0 - 2.0 * (y * y + z * z)
            r01 = 2.0 * (x * y - z * w)
            r02 = 2.0 * (x * z + y * w)
            r10 = 2.0 * (x * y + z * w)
            r11 = 1.0 - 2.0 * (x * x + z * z)
            r12 = 2.0 * (y * z - x * w)
            r20 = 2.0 * (x * z - y * w)
            r21 = 2.0 * (y * z + x * w)
            r22 = 1.0 - 2.0 * (x * x + y * y)
            # The turn that best aligns the rotation's columns with a's: sum of their cross products.
            ox = (r10 * a[2, 0] - r20 * a[1, 0]) + (r11 * a[2, 1] - r21 * a[1, 1]) + (r12 * a[2, 2] - r22 * a[1, 2])
            oy = (r20 * a[0, 0] - r00 * a[2, 0]) + (r21 * a[0, 1] - r01 * a[2, 1]) + (r22 * a[0, 2] - r02 * a[2, 2])
            oz = (r00 * a[1, 0] - r10 * a[0, 0]) + (r01 * a[1, 1] - r11 * a[0, 1]) + (r02 * a[1, 2] - r12 * a[0, 2])
            alignment = abs(r00 * a[0, 0] + r10 * a[1, 0] + r20 * a[2, 0] + r01 * a[0, 1] + r11 * a[1, 1]
                            + r21 * a[2, 1] + r02 * a[0, 2] + r12 * a[1, 2] + r22 * a[2, 2]) + 1e-300
            ox /= alignment
            oy /= alignment
            oz /= alignment
            angle = np.sqrt(ox * ox + oy * oy + oz * oz)
            if angle < tolerance:
                break
            s = np.sin(0.5 * angle) / angle
            c = np.cos(0.5 * angle)
            px, py, pz = ox * s, oy * s, oz * s
            w, x, y, z = (c * w - px * x - py * y - pz * z, c * x + px * w + py * z - pz * y,
                          c * y - px * z + py * w + pz * x, c * z + px * y - py * x + pz * w)
            norm = np.sqrt(w * w + x * x + y * y + z * z)
            w, x, y, z = w / norm, x / norm, y / norm, z / norm
        cx = (1.0 - 2.0 * (y * y + z * z)) * nx + 2.0 * (x * y - z * w) * ny + 2.0 * (x * z + y * w) * nz
        cy = 2.0 * (x * y + z * w) * nx + (1.0 - 2.0 * (x * x + z * z)) * ny + 2.0 * (y * z - x * w) * nz
        cz = 2.0 * (x * z - y * w) * nx + 2.0 * (y * z + x * w) * ny + (1.0 - 2.0 * (x * x + y * y)) * nz
        cosine = cx * mx + cy * my + cz * mz
        rotations[face, 0], rotations[face, 1], rotations[face, 2], rotations[face, 3] = w, x, y, z
        if length == 0.0 or cosine <= min_cos:
            found[count] = face
            count += 1
    return count
