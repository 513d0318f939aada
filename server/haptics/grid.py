"""Uniform grids over triangles, one per organ: binning (when an organ has moved) and the force loop's queries.

One grid is stored as plain arrays so the loop kernel can read it without Python:

* ``grid_real`` float64 (5,): origin x, y, z, cell size, margin (metres);
* ``grid_int`` int64 (4,): cells along x, y, z, number of items;
* ``cell_start`` int32 (C + 1,) and ``cell_items`` int32 (I,): CSR lists of the (global) faces whose
  bounding box, grown by the margin, overlaps each cell.

The margin lets one binning serve while the triangles move less than it ("refit"): a face binned with
its box grown by m is still listed in every cell it touches after its vertices moved by less than m.

Each organ has its own grid (two slots of it, see ``server.haptics.surfaces``), so an organ that moved
past the margin is re-binned alone: the lungs and the diaphragm every few frames, the spine never. The
queries take the whole set as an ``index`` tuple ``(cell_pool, item_pool, cell_base, item_base,
grid_real, grid_int)``: organ o's grid in slot g has its cells at ``cell_pool[cell_base[o, g]:]``, its
items at ``item_pool[item_base[o, g]:]`` and its header in ``grid_real[o, g]``, ``grid_int[o, g]``;
``slots[o]`` says which slot a snapshot uses, or -1 to skip the organ: :func:`cull` marks the organs a
probe cannot reach this tick, so its queries need not look at them. Kernels never raise; they return
counts or sentinels and the Python side checks.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .triangles import closest_on_triangle, segment_hit, vertex

__all__ = [
    "CELLS_TOO_FEW",
    "GRID_INT",
    "GRID_REAL",
    "ITEMS_TOO_FEW",
    "bin_faces",
    "closest_face",
    "cull",
    "first_hit",
]

GRID_REAL = 5
GRID_INT = 4
#: bin_faces results (negative): the grid needs more cells, or more item slots, than were allocated.
CELLS_TOO_FEW = -1
ITEMS_TOO_FEW = -2


@nb.njit(nogil=True, cache=True)
def _cell_range(lo, hi, origin_axis, cell, dims_axis):
    """Cells [i0, i1] along one axis overlapping [lo, hi]; empty (i0 > i1) outside the grid or for NaN."""
    # np.floor stays a float in numba (math.floor converts to int64 at once, undefined for NaN or huge
    # values), so the range can be clamped before any conversion.
    a = np.floor((lo - origin_axis) / cell)
    b = np.floor((hi - origin_axis) / cell)
    if not (a <= b) or b < 0.0 or a > dims_axis - 1:
        return 1, 0
    return int(max(a, 0.0)), int(min(b, dims_axis - 1.0))


@nb.njit(nogil=True, cache=True)
def bin_faces(vertices, faces, face_start, face_end, vertex_start, vertex_end, cell, margin, cell_start,
              cell_items, grid_real, grid_int):
    """Bin faces [face_start, face_end) over the bounds of vertices [vertex_start, vertex_end) (the faces'
    own vertices) into cells of edge ``cell``.

    Writes ``grid_real``, ``grid_int``, ``cell_start`` and ``cell_items`` (global face indices) and
    returns the number of items, or CELLS_TOO_FEW / ITEMS_TOO_FEW (then the grid is unusable; grow
    ``cell``, or after ITEMS_TOO_FEW allocate the ``grid_int[3]`` items it needed).
    """
    lo = np.empty(3)
    hi = np.empty(3)
    for axis in range(3):
        lo[axis] = np.inf
        hi[axis] = -np.inf
    # Over the vertices rather than the faces' corners: a third of the reads.
    for i in range(vertex_start, vertex_end):
        for axis in range(3):
            lo[axis] = min(lo[axis], vertices[i, axis])
            hi[axis] = max(hi[axis], vertices[i, axis])
    dims = np.empty(3, dtype=np.int64)
    n_cells = 1
    for axis in range(3):
        lo[axis] -= margin
        hi[axis] += margin
        dims[axis] = int(np.floor((hi[axis] - lo[axis]) / cell)) + 1
        n_cells *= dims[axis]
    if n_cells > cell_start.shape[0] - 1:
        return CELLS_TOO_FEW
    for c in range(n_cells + 1):
        cell_start[c] = 0
    # Two passes over the faces: count per cell, then fill, with cell_start[c + 1] as the running
    # cursor of cell c (so no scratch array), shifted back into place at the end.
    total = 0
    for phase in range(2):
        for f in range(face_start, face_end):
            a = faces[f, 0]
            b = faces[f, 1]
            c = faces[f, 2]
            i0, i1 = _cell_range(min(vertices[a, 0], vertices[b, 0], vertices[c, 0]) - margin,
                                 max(vertices[a, 0], vertices[b, 0], vertices[c, 0]) + margin, lo[0], cell, dims[0])
            j0, j1 = _cell_range(min(vertices[a, 1], vertices[b, 1], vertices[c, 1]) - margin,
                                 max(vertices[a, 1], vertices[b, 1], vertices[c, 1]) + margin, lo[1], cell, dims[1])
            k0, k1 = _cell_range(min(vertices[a, 2], vertices[b, 2], vertices[c, 2]) - margin,
                                 max(vertices[a, 2], vertices[b, 2], vertices[c, 2]) + margin, lo[2], cell, dims[2])
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    for k in range(k0, k1 + 1):
                        index = (i * dims[1] + j) * dims[2] + k
                        if phase == 0:
                            cell_start[index + 1] += 1
                        else:
                            cell_items[cell_start[index + 1]] = f
                            cell_start[index + 1] += 1
        if phase == 0:
            for index in range(n_cells):
                cell_start[index + 1] += cell_start[index]
            total = cell_start[n_cells]
            grid_int[3] = total  # what a retry would need
            if total > cell_items.shape[0]:
                return ITEMS_TOO_FEW
            # Turn the end offsets into start offsets, one cell to the right, for the fill pass.
            for index in range(n_cells, 0, -1):
                cell_start[index] = cell_start[index - 1]
            cell_start[0] = 0
    for axis in range(3):
        grid_real[axis] = lo[axis]
    grid_real[3] = cell
    grid_real[4] = margin
    for axis in range(3):
        grid_int[axis] = dims[axis]
    grid_int[3] = total
    return total


@nb.njit(nogil=True, cache=True)
def _overlaps(lo, hi, grid_real, grid_int):
    """Whether the box [lo, hi] meets the grid's box (NaN never does)."""
    cell = grid_real[3]
    for axis in range(3):
        origin = grid_real[axis]
        if not (hi[axis] >= origin and lo[axis] <= origin + grid_int[axis] * cell):
            return False
    return True


@nb.njit(nogil=True, cache=True)
def cull(lo, hi, slots, grid_real, grid_int, out):
    """``out[o]`` = ``slots[o]`` for the organs whose grid box meets [lo, hi], -1 for the others."""
    for organ in range(slots.shape[0]):
        g = slots[organ]
        out[organ] = g if g >= 0 and _overlaps(lo, hi, grid_real[organ, g], grid_int[organ, g]) else -1
    return out


@nb.njit(nogil=True, cache=True)
def first_hit(p, q, vertices, faces, two_sided, index, slots, exclude, n_exclude, start_tolerance):
    """The first face the segment p -> q enters: (t, face, side), or (inf, -1, 0).

    ``index`` and ``slots``: the per-organ grids (module docstring). ``exclude`` is a tuple of 3 face
    indices of which the first ``n_exclude`` are skipped (the constraints the proxy already rests on).
    """
    cell_pool, item_pool, cell_base, item_base, grid_real, grid_int = index
    lo = (min(p[0], q[0]), min(p[1], q[1]), min(p[2], q[2]))
    hi = (max(p[0], q[0]), max(p[1], q[1]), max(p[2], q[2]))
    best_t = math.inf
    best_face = -1
    best_side = 0
    n_faces = faces.shape[0]
    for organ in range(slots.shape[0]):
        g = slots[organ]
        if g < 0:
            continue
        gr = grid_real[organ, g]
        gi = grid_int[organ, g]
        if not _overlaps(lo, hi, gr, gi):
            continue
        cells = cell_base[organ, g]
        items = item_base[organ, g]
        cell = gr[3]
        i0, i1 = _cell_range(lo[0], hi[0], gr[0], cell, gi[0])
        j0, j1 = _cell_range(lo[1], hi[1], gr[1], cell, gi[1])
        k0, k1 = _cell_range(lo[2], hi[2], gr[2], cell, gi[2])
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    c = cells + (i * gi[1] + j) * gi[2] + k
                    for s in range(items + cell_pool[c], items + cell_pool[c + 1]):
                        f = item_pool[s]
                        if f < 0 or f >= n_faces:
                            continue  # never index outside the mesh, whatever the arrays hold
                        skip = False
                        for e in range(n_exclude):
                            if exclude[e] == f:
                                skip = True
                        if skip:
                            continue
                        t, side = segment_hit(p, q, vertex(vertices, faces[f, 0]), vertex(vertices, faces[f, 1]),
                                              vertex(vertices, faces[f, 2]), two_sided[f] != 0, start_tolerance)
                        if t < best_t:
                            best_t = t
                            best_face = f
                            best_side = side
    return best_t, best_face, best_side


@nb.njit(nogil=True, cache=True)
def closest_face(p, reach, vertices, faces, index, slots):
    """The face closest to p within ``reach``: (face, point, (u, v, w), distance) or face -1."""
    cell_pool, item_pool, cell_base, item_base, grid_real, grid_int = index
    lo = (p[0] - reach, p[1] - reach, p[2] - reach)
    hi = (p[0] + reach, p[1] + reach, p[2] + reach)
    best_d2 = reach * reach
    best_face = -1
    best_point = (0.0, 0.0, 0.0)
    best_weights = (0.0, 0.0, 0.0)
    n_faces = faces.shape[0]
    for organ in range(slots.shape[0]):
        g = slots[organ]
        if g < 0:
            continue
        gr = grid_real[organ, g]
        gi = grid_int[organ, g]
        if not _overlaps(lo, hi, gr, gi):
            continue
        cells = cell_base[organ, g]
        items = item_base[organ, g]
        cell = gr[3]
        i0, i1 = _cell_range(lo[0], hi[0], gr[0], cell, gi[0])
        j0, j1 = _cell_range(lo[1], hi[1], gr[1], cell, gi[1])
        k0, k1 = _cell_range(lo[2], hi[2], gr[2], cell, gi[2])
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    c = cells + (i * gi[1] + j) * gi[2] + k
                    for s in range(items + cell_pool[c], items + cell_pool[c + 1]):
                        f = item_pool[s]
                        if f < 0 or f >= n_faces:
                            continue
                        point, u, v, w = closest_on_triangle(p, vertex(vertices, faces[f, 0]),
                                                             vertex(vertices, faces[f, 1]),
                                                             vertex(vertices, faces[f, 2]))
                        d2 = (point[0] - p[0]) ** 2 + (point[1] - p[1]) ** 2 + (point[2] - p[2]) ** 2
                        if d2 < best_d2:
                            best_d2 = d2
                            best_face = f
                            best_point = point
                            best_weights = (u, v, w)
    return best_face, best_point, best_weights, math.sqrt(best_d2)
