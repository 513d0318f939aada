"""Nearest-surface queries on triangle meshes, accelerated by a uniform grid (numba kernels).

The lungs are carved out of the space the other organs leave free, and the tests measure how
closely they fit; both need "distance from these points to that surface" for a few thousand
points against tens of thousands of triangles. Kernels are serial with ``cache=True`` (no
function-typed arguments) and never raise; wrappers validate.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["TriangleIndex", "HeightMap", "distance_grid", "flood_fill", "winding_numbers"]


@nb.njit(cache=True, inline="always")
def _closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point to p on triangle abc (Ericson, Real-Time Collision Detection, 5.1.5)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz)
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@nb.njit(cache=True)
def _bin_triangles(tri, lo, cell, dims):
    """CSR lists of the triangles whose bounding box overlaps each grid cell."""
    n = tri.shape[0]
    n_cells = dims[0] * dims[1] * dims[2]
    counts = np.zeros(n_cells + 1, dtype=np.int64)
    ranges = np.empty((n, 6), dtype=np.int64)
    for t in range(n):
        for axis in range(3):
            mn = min(tri[t, 0, axis], tri[t, 1, axis], tri[t, 2, axis])
            mx = max(tri[t, 0, axis], tri[t, 1, axis], tri[t, 2, axis])
            i0 = int((mn - lo[axis]) / cell)
            i1 = int((mx - lo[axis]) / cell)
            ranges[t, axis] = min(max(i0, 0), dims[axis] - 1)
            ranges[t, 3 + axis] = min(max(i1, 0), dims[axis] - 1)
        for i in range(ranges[t, 0], ranges[t, 3] + 1):
            for j in range(ranges[t, 1], ranges[t, 4] + 1):
                for k in range(ranges[t, 2], ranges[t, 5] + 1):
                    counts[(i * dims[1] + j) * dims[2] + k + 1] += 1
    for c in range(n_cells):
        counts[c + 1] += counts[c]
    items = np.empty(counts[n_cells], dtype=np.int64)
    fill = counts[:-1].copy()
    for t in range(n):
        for i in range(ranges[t, 0], ranges[t, 3] + 1):
            for j in range(ranges[t, 1], ranges[t, 4] + 1):
                for k in range(ranges[t, 2], ranges[t, 5] + 1):
                    c = (i * dims[1] + j) * dims[2] + k
                    items[fill[c]] = t
                    fill[c] += 1
    return counts, items


@nb.njit(cache=True, inline="always")
def _nearest_in_cell(p, px, py, pz, c, tri, offsets, items, limit, best_d2, best_point, best_face):
    """Lowers point p's best (squared distance, point, face) to the nearest triangle of cell c, if nearer
    and within ``limit`` (squared); the first of equally near triangles is kept."""
    for s in range(offsets[c], offsets[c + 1]):
        t = items[s]
        qx, qy, qz = _closest_on_triangle(
            px, py, pz,
            tri[t, 0, 0], tri[t, 0, 1], tri[t, 0, 2],
            tri[t, 1, 0], tri[t, 1, 1], tri[t, 1, 2],
            tri[t, 2, 0], tri[t, 2, 1], tri[t, 2, 2],
        )
        d2 = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
        if d2 < best_d2[p] and d2 <= limit:
            best_d2[p] = d2
            best_point[p, 0] = qx
            best_point[p, 1] = qy
            best_point[p, 2] = qz
            best_face[p] = t


@nb.njit(cache=True)
def _closest_query(points, tri, lo, cell, dims, offsets, items, max_distance):
    n = points.shape[0]
    best_d2 = np.full(n, np.inf)
    best_point = np.full((n, 3), np.nan)
    best_face = np.full(n, -1, dtype=np.int64)
    reach = max_distance
    for p in range(n):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        lo_i = np.empty(3, dtype=np.int64)
        hi_i = np.empty(3, dtype=np.int64)
        outside = False
        for axis in range(3):
            a = int(np.floor((points[p, axis] - reach - lo[axis]) / cell))
            b = int(np.floor((points[p, axis] + reach - lo[axis]) / cell))
            if b < 0 or a >= dims[axis]:
                outside = True
            lo_i[axis] = max(a, 0)
            hi_i[axis] = min(b, dims[axis] - 1)
        if outside:
            continue
        limit = max_distance * max_distance
        for i in range(lo_i[0], hi_i[0] + 1):
            for j in range(lo_i[1], hi_i[1] + 1):
                for k in range(lo_i[2], hi_i[2] + 1):
                    c = (i * dims[1] + j) * dims[2] + k
                    _nearest_in_cell(p, px, py, pz, c, tri, offsets, items, limit, best_d2, best_point, best_face)
    return np.sqrt(best_d2), best_point, best_face


@nb.njit(cache=True, inline="always")
def _gap_to_cell(x, lo, cell, i):
    """How far coordinate x lies outside grid slab i along one axis (0 inside it)."""
    start = lo + i * cell
    if x < start:
        return start - x
    if x > start + cell:
        return x - start - cell
    return 0.0


@nb.njit(cache=True)
def _closest_query_outward(points, tri, lo, cell, dims, offsets, items, max_distance):
    """``_closest_query`` visiting the cells in rings of growing Chebyshev distance from the point's cell,
    skipping cells farther than the best triangle so far and stopping once no farther ring can hold a
    nearer one."""
    n = points.shape[0]
    best_d2 = np.full(n, np.inf)
    best_point = np.full((n, 3), np.nan)
    best_face = np.full(n, -1, dtype=np.int64)
    limit = max_distance * max_distance
    rings = int(np.ceil(max_distance / cell)) + 1
    home = np.empty(3, dtype=np.int64)
    for p in range(n):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        for axis in range(3):
            home[axis] = int(np.floor((points[p, axis] - lo[axis]) / cell))
        if p > 0 and best_face[p - 1] >= 0:
            # Points given in surface order mostly share their nearest triangle with the one before, and
            # its distance bounds the search from the start. (This repeats _nearest_in_cell's test of one
            # triangle: sharing a helper between the two made the kernel three times slower.)
            t = best_face[p - 1]
            qx, qy, qz = _closest_on_triangle(
                px, py, pz,
                tri[t, 0, 0], tri[t, 0, 1], tri[t, 0, 2],
                tri[t, 1, 0], tri[t, 1, 1], tri[t, 1, 2],
                tri[t, 2, 0], tri[t, 2, 1], tri[t, 2, 2],
            )
            d2 = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
            if d2 <= limit:
                best_d2[p] = d2
                best_point[p, 0] = qx
                best_point[p, 1] = qy
                best_point[p, 2] = qz
                best_face[p] = t
        for r in range(rings + 1):
            # Every cell of ring r lies at least (r - 1) cells from the point.
            floor = max(r - 1, 0) * cell
            if floor * floor > min(best_d2[p], limit):
                break
            for i in range(max(home[0] - r, 0), min(home[0] + r, dims[0] - 1) + 1):
                gx = _gap_to_cell(px, lo[0], cell, i)
                edge_i = abs(i - home[0]) == r
                for j in range(max(home[1] - r, 0), min(home[1] + r, dims[1] - 1) + 1):
                    gy = _gap_to_cell(py, lo[1], cell, j)
                    edge_j = edge_i or abs(j - home[1]) == r
                    # Inside the ring's faces along i and j, only its two ends along k (r > 0 there).
                    k_step = 1 if edge_j else 2 * r
                    k = home[2] - r
                    while k <= home[2] + r:
                        if 0 <= k < dims[2]:
                            gz = _gap_to_cell(pz, lo[2], cell, k)
                            gap2 = gx * gx + gy * gy + gz * gz
                            if gap2 <= limit and gap2 < best_d2[p]:
                                c = (i * dims[1] + j) * dims[2] + k
                                _nearest_in_cell(p, px, py, pz, c, tri, offsets, items, limit, best_d2,
                                                 best_point, best_face)
                        k += k_step
    return np.sqrt(best_d2), best_point, best_face


class TriangleIndex:
    """Closest-point queries against a fixed triangle set.

    Args:
        vertices: (N, 3) float.
        faces: (F, 3) int.
        cell: grid cell size, in the vertices' units; about the query radius works well. It is
            enlarged if needed to keep the grid under about four million cells.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, cell: float):
        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ValueError(f"TriangleIndex needs (N, 3) vertices and (F>0, 3) faces; got {vertices.shape}, {faces.shape}")
        if not cell > 0:
            raise ValueError(f"TriangleIndex cell must be > 0, got {cell!r}")
        self.vertices = vertices
        self.faces = faces
        self.triangles = np.ascontiguousarray(vertices[faces])
        self.lo = self.triangles.reshape(-1, 3).min(axis=0) - 1e-9
        hi = self.triangles.reshape(-1, 3).max(axis=0)
        # Bound the grid to a few million cells, whatever cell size the caller asks for.
        extent = np.maximum(hi - self.lo, 1e-12)
        self.cell = max(float(cell), float(np.cbrt(np.prod(extent) / 4e6)))
        self.dims = np.maximum(np.ceil(extent / self.cell).astype(np.int64), 1)
        self.offsets, self.items = _bin_triangles(self.triangles, self.lo, self.cell, self.dims)
        normals = np.cross(self.triangles[:, 1] - self.triangles[:, 0], self.triangles[:, 2] - self.triangles[:, 0])
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        self.face_normals = normals / np.where(length > 0, length, 1.0)

    def closest(self, points: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance (P,), closest point (P, 3), face index (P,)) for each point.

        Points farther than ``max_distance`` from every triangle get distance inf, point NaN and
        face -1."""
        points = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        return _closest_query(points, self.triangles, self.lo, self.cell, self.dims, self.offsets, self.items,
                              float(max_distance))

    def closest_far(self, points: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`closest` for a ``max_distance`` many cells wide: the same distances and points (of equally
        near triangles it may name another), searching outward from each point and stopping at the nearest,
        where :meth:`closest` tests every triangle within reach. Finding the heart triangle nearest each of
        50,000 chest-wall points up to 40 mm away took 3 s that way."""
        points = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        return _closest_query_outward(points, self.triangles, self.lo, self.cell, self.dims, self.offsets,
                                      self.items, float(max_distance))

    def signed_distance(self, points: np.ndarray, max_distance: float) -> np.ndarray:
        """Distance signed by the nearest face's normal: positive on the side the normal points
        to. NaN beyond ``max_distance``. Reliable near smooth, consistently wound surfaces."""
        distance, closest, face = self.closest(points, max_distance)
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        found = face >= 0
        sign = np.ones(len(points))
        sign[found] = np.sign(np.einsum("ij,ij->i", points[found] - closest[found], self.face_normals[face[found]]))
        sign[sign == 0] = 1.0
        result = np.where(found, distance * sign, np.nan)
        return result


@nb.njit(cache=True)
def _rasterise_distance(tri, origin, spacing, shape, cap, out):
    for t in range(tri.shape[0]):
        lo = np.empty(3, dtype=np.int64)
        hi = np.empty(3, dtype=np.int64)
        skip = False
        for axis in range(3):
            mn = min(tri[t, 0, axis], tri[t, 1, axis], tri[t, 2, axis]) - cap
            mx = max(tri[t, 0, axis], tri[t, 1, axis], tri[t, 2, axis]) + cap
            lo[axis] = max(int(np.ceil((mn - origin[axis]) / spacing)), 0)
            hi[axis] = min(int(np.floor((mx - origin[axis]) / spacing)), shape[axis] - 1)
            if hi[axis] < lo[axis]:
                skip = True
        if skip:
            continue
        for i in range(lo[0], hi[0] + 1):
            px = origin[0] + i * spacing
            for j in range(lo[1], hi[1] + 1):
                py = origin[1] + j * spacing
                for k in range(lo[2], hi[2] + 1):
                    pz = origin[2] + k * spacing
                    qx, qy, qz = _closest_on_triangle(
                        px, py, pz,
                        tri[t, 0, 0], tri[t, 0, 1], tri[t, 0, 2],
                        tri[t, 1, 0], tri[t, 1, 1], tri[t, 1, 2],
                        tri[t, 2, 0], tri[t, 2, 1], tri[t, 2, 2],
                    )
                    d = np.sqrt((qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2)
                    if d < out[i, j, k]:
                        out[i, j, k] = d


def distance_grid(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, spacing: float,
                  shape: tuple[int, int, int], cap: float, out: np.ndarray | None = None) -> np.ndarray:
    """Unsigned distance from each grid point to the mesh, exact up to ``cap`` (inf beyond).

    Grid point (i, j, k) is ``origin + spacing * (i, j, k)``. Pass ``out`` to take the minimum
    with distances already there (several meshes into one grid)."""
    if out is None:
        out = np.full(shape, np.inf)
    tri = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[np.asarray(faces)])
    _rasterise_distance(tri, np.asarray(origin, dtype=np.float64), float(spacing), np.asarray(shape, dtype=np.int64),
                        float(cap), out)
    return out


@nb.njit(cache=True)
def _flood(free, seed):
    nx, ny, nz = free.shape
    reached = np.zeros(free.shape, dtype=np.bool_)
    queue = np.empty((nx * ny * nz, 3), dtype=np.int64)
    head, tail = 0, 0
    if not free[seed[0], seed[1], seed[2]]:
        return reached, False
    reached[seed[0], seed[1], seed[2]] = True
    queue[tail] = seed
    tail += 1
    touched_boundary = False
    while head < tail:
        i, j, k = queue[head]
        head += 1
        if i == 0 or j == 0 or k == 0 or i == nx - 1 or j == ny - 1 or k == nz - 1:
            touched_boundary = True
        for d in range(6):
            a, b, c = i, j, k
            if d == 0:
                a -= 1
            elif d == 1:
                a += 1
            elif d == 2:
                b -= 1
            elif d == 3:
                b += 1
            elif d == 4:
                c -= 1
            else:
                c += 1
            if 0 <= a < nx and 0 <= b < ny and 0 <= c < nz and free[a, b, c] and not reached[a, b, c]:
                reached[a, b, c] = True
                queue[tail, 0] = a
                queue[tail, 1] = b
                queue[tail, 2] = c
                tail += 1
    return reached, touched_boundary


def flood_fill(free: np.ndarray, seed: tuple[int, int, int]) -> tuple[np.ndarray, bool]:
    """Voxels 6-connected to ``seed`` through ``free`` voxels, and whether they reach the grid
    boundary (a leak, when the region was meant to be enclosed)."""
    return _flood(np.ascontiguousarray(free, dtype=np.bool_), np.asarray(seed, dtype=np.int64))


@nb.njit(cache=True)
def _winding(points, tri):
    out = np.zeros(points.shape[0])
    for p in range(points.shape[0]):
        total = 0.0
        for t in range(tri.shape[0]):
            ax, ay, az = tri[t, 0, 0] - points[p, 0], tri[t, 0, 1] - points[p, 1], tri[t, 0, 2] - points[p, 2]
            bx, by, bz = tri[t, 1, 0] - points[p, 0], tri[t, 1, 1] - points[p, 1], tri[t, 1, 2] - points[p, 2]
            cx, cy, cz = tri[t, 2, 0] - points[p, 0], tri[t, 2, 1] - points[p, 1], tri[t, 2, 2] - points[p, 2]
            la = np.sqrt(ax * ax + ay * ay + az * az)
            lb = np.sqrt(bx * bx + by * by + bz * bz)
            lc = np.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
            div = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la \
                + (cx * ax + cy * ay + cz * az) * lb
            total += 2.0 * np.arctan2(det, div)
        out[p] = total / (4.0 * np.pi)
    return out


def winding_numbers(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point w.r.t. a closed mesh: ~1 inside, ~0 outside."""
    tri = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[np.asarray(faces)])
    return _winding(np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3)), tri)


@nb.njit(cache=True)
def _height_map(tri, origin, spacing, shape, out):
    for t in range(tri.shape[0]):
        x0, y0, z0 = tri[t, 0, 0], tri[t, 0, 1], tri[t, 0, 2]
        x1, y1, z1 = tri[t, 1, 0], tri[t, 1, 1], tri[t, 1, 2]
        x2, y2, z2 = tri[t, 2, 0], tri[t, 2, 1], tri[t, 2, 2]
        den = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
        if abs(den) < 1e-12:
            continue
        i0 = max(int(np.ceil((min(x0, x1, x2) - origin[0]) / spacing)), 0)
        i1 = min(int(np.floor((max(x0, x1, x2) - origin[0]) / spacing)), shape[0] - 1)
        j0 = max(int(np.ceil((min(y0, y1, y2) - origin[1]) / spacing)), 0)
        j1 = min(int(np.floor((max(y0, y1, y2) - origin[1]) / spacing)), shape[1] - 1)
        for i in range(i0, i1 + 1):
            x = origin[0] + i * spacing
            for j in range(j0, j1 + 1):
                y = origin[1] + j * spacing
                w0 = ((y1 - y2) * (x - x2) + (x2 - x1) * (y - y2)) / den
                w1 = ((y2 - y0) * (x - x2) + (x0 - x2) * (y - y2)) / den
                w2 = 1.0 - w0 - w1
                if w0 < -1e-9 or w1 < -1e-9 or w2 < -1e-9:
                    continue
                z = w0 * z0 + w1 * z1 + w2 * z2
                if z > out[i, j]:
                    out[i, j] = z


class HeightMap:
    """Highest point of a triangle set above each point of a regular (x, y) grid; NaN where no
    triangle covers it. Bilinear lookups in between."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, spacing: float):
        tri = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[np.asarray(faces)])
        self.origin = tri[:, :, :2].reshape(-1, 2).min(axis=0)
        top = tri[:, :, :2].reshape(-1, 2).max(axis=0)
        self.spacing = float(spacing)
        self.shape = (np.ceil((top - self.origin) / spacing).astype(np.int64) + 1)
        grid = np.full(tuple(self.shape), -np.inf)
        _height_map(tri, self.origin, self.spacing, self.shape, grid)
        grid[np.isinf(grid)] = np.nan
        self.grid = grid

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        f = (xy - self.origin) / self.spacing
        i = np.clip(np.floor(f).astype(np.int64), 0, self.shape - 2)
        t = np.clip(f - i, 0.0, 1.0)
        g = self.grid
        v00 = g[i[:, 0], i[:, 1]]
        v10 = g[i[:, 0] + 1, i[:, 1]]
        v01 = g[i[:, 0], i[:, 1] + 1]
        v11 = g[i[:, 0] + 1, i[:, 1] + 1]
        value = (v00 * (1 - t[:, 0]) * (1 - t[:, 1]) + v10 * t[:, 0] * (1 - t[:, 1])
                 + v01 * (1 - t[:, 0]) * t[:, 1] + v11 * t[:, 0] * t[:, 1])
        outside = (f < 0).any(axis=1) | (f > self.shape - 1).any(axis=1)
        value[outside] = np.nan
        return value
