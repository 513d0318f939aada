"""Mesh helpers shared by the organ builders: tube sweeps and grids, normals, and the checks every
closed organ must pass (see also `surface_nets` for implicit surfaces and `remesh` for smoothing
and sliver repair).

All functions take and return plain arrays: vertices (N, 3) float64, faces (F, 3) int64 or int32,
counter-clockwise seen from outside (so normals point outward).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "MeshCheck",
    "check_mesh",
    "signed_volume",
    "face_normals",
    "vertex_normals",
    "triangle_angles_deg",
    "edges_of",
    "vertex_neighbours",
    "longest_edges",
    "surface_samples",
    "sweep_tube",
    "grid_faces",
    "merge",
    "remove_unused_vertices",
    "largest_component",
]


# ----------------------------------------------------------------------------- checks


@dataclass(frozen=True)
class MeshCheck:
    """Topology and quality summary of a triangle mesh."""

    boundary_edges: int
    """Edges used by one face only (0 for a closed mesh)."""
    non_manifold_edges: int
    """Edges used by more than two faces."""
    misoriented_edges: int
    """Interior edges whose two faces traverse them in the same direction."""
    signed_volume: float
    """Volume enclosed (positive when normals point outward); meaningful when closed."""
    min_angle_deg: float
    """Smallest triangle angle."""
    min_area: float
    """Smallest triangle area."""

    @property
    def closed(self) -> bool:
        """Watertight, two faces per edge, consistently and outwardly wound."""
        return (
            self.boundary_edges == 0
            and self.non_manifold_edges == 0
            and self.misoriented_edges == 0
            and self.signed_volume > 0.0
        )


def edges_of(faces: np.ndarray) -> np.ndarray:
    """Directed edges (3F, 2) in face order: (a, b), (b, c), (c, a)."""
    faces = np.asarray(faces, dtype=np.int64)
    return np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def face_normals(vertices: np.ndarray, faces: np.ndarray, *, unit: bool = True) -> np.ndarray:
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if unit:
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = normals / np.where(length > 0.0, length, 1.0)
    return normals


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals."""
    area_normals = face_normals(vertices, faces, unit=False)
    faces = np.asarray(faces)
    normals = np.zeros((len(vertices), 3))
    for corner in range(3):
        for axis in range(3):
            normals[:, axis] += np.bincount(faces[:, corner], weights=area_normals[:, axis], minlength=len(vertices))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0.0, length, 1.0)


def triangle_angles_deg(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) interior angles in degrees."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    angles = np.empty((len(tri), 3))
    for corner in range(3):
        u = tri[:, (corner + 1) % 3] - tri[:, corner]
        v = tri[:, (corner + 2) % 3] - tri[:, corner]
        cosine = np.einsum("ij,ij->i", u, v) / np.maximum(
            np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-300
        )
        angles[:, corner] = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    return angles


def check_mesh(vertices: np.ndarray, faces: np.ndarray) -> MeshCheck:
    directed = edges_of(faces)
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    # On a consistently wound closed surface each undirected edge appears once as (a, b) with
    # a < b and once as (b, a); "forward" counts how often it appears with a < b.
    forward = np.bincount(inverse, weights=(directed[:, 0] < directed[:, 1]).astype(float), minlength=len(counts))
    two = counts == 2
    areas = 0.5 * np.linalg.norm(face_normals(vertices, faces, unit=False), axis=1)
    return MeshCheck(
        boundary_edges=int(np.count_nonzero(counts == 1)),
        non_manifold_edges=int(np.count_nonzero(counts > 2)),
        misoriented_edges=int(np.count_nonzero(two & (forward != 1))),
        signed_volume=signed_volume(vertices, faces),
        min_angle_deg=float(triangle_angles_deg(vertices, faces).min()),
        min_area=float(areas.min()),
    )


def vertex_neighbours(n_vertices: int, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency (offsets (N+1,), neighbours) of the mesh's edge graph, without duplicates."""
    directed = edges_of(faces)
    both = np.unique(np.vstack([directed, directed[:, ::-1]]), axis=0)
    offsets = np.zeros(n_vertices + 1, dtype=np.int64)
    np.add.at(offsets, both[:, 0] + 1, 1)
    return np.cumsum(offsets), both[:, 1].copy()


def longest_edges(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) each triangle's longest edge."""
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    return np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Points covering the surface no sparser than ``spacing``: the vertices, then, on every triangle whose
    longest edge is over ``spacing``, a barycentric grid of n = ceil(longest / spacing) steps a side
    (without its corners; points on an edge shared by two such triangles come twice)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if not spacing > 0:
        raise ValueError(f"spacing: expected a distance > 0, got {spacing!r}")
    corners = vertices[faces]
    steps = np.ceil(longest_edges(vertices, faces) / spacing).astype(np.int64)
    samples = [vertices]
    for n in np.unique(steps[steps > 1]):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        # Within the triangle, less its three corners ((0, 0), (n, 0) and (0, n)).
        keep = (i + j <= n) & ~((i == n) | (j == n) | ((i == 0) & (j == 0)))
        u, v = i[keep] / n, j[keep] / n
        weights = np.column_stack([1.0 - u - v, u, v])
        chosen = corners[steps == n]
        samples.append(np.einsum("pk,fkd->fpd", weights, chosen).reshape(-1, 3))
    return np.ascontiguousarray(np.vstack(samples))


# ----------------------------------------------------------------------------- construction


def merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate meshes, renumbering faces."""
    vertices, faces, offset = [], [], 0
    for part_vertices, part_faces in parts:
        vertices.append(np.asarray(part_vertices, dtype=np.float64))
        faces.append(np.asarray(part_faces, dtype=np.int64) + offset)
        offset += len(part_vertices)
    return np.vstack(vertices), np.vstack(faces)


def remove_unused_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop vertices no face uses. Returns (vertices, faces, old index of each kept vertex)."""
    used = np.unique(np.asarray(faces))
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return np.asarray(vertices)[used], remap[faces], used


def grid_faces(rows: int, cols: int, *, wrap_cols: bool = False, vertices: np.ndarray | None = None) -> np.ndarray:
    """Triangles of a rows x cols vertex grid (row-major), two per quad.

    Quad (r, c) -> (r, c+1) -> (r+1, c+1) -> (r+1, c) is split along (r, c)-(r+1, c+1), or, when
    ``vertices`` are given, along whichever diagonal is shorter (better angles on sheared
    quads). With ``wrap_cols`` the last column connects back to the first (a tube)."""
    c_count = cols if wrap_cols else cols - 1
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(c_count), indexing="ij")
    r, c = r.ravel(), c.ravel()
    c1 = (c + 1) % cols
    a, b = r * cols + c, r * cols + c1
    d, e = (r + 1) * cols + c, (r + 1) * cols + c1
    if vertices is None:
        main = np.ones(len(a), dtype=bool)
    else:
        main = np.linalg.norm(vertices[a] - vertices[e], axis=1) <= np.linalg.norm(vertices[b] - vertices[d], axis=1)
    return np.vstack([
        np.stack([a[main], b[main], e[main]], 1), np.stack([a[main], e[main], d[main]], 1),
        np.stack([a[~main], b[~main], d[~main]], 1), np.stack([b[~main], e[~main], d[~main]], 1),
    ])


def sweep_tube(
    centres: np.ndarray,
    normals: np.ndarray,
    binormals: np.ndarray,
    half_width_n: np.ndarray,
    half_width_b: np.ndarray,
    *,
    segments: int = 16,
    start_cap_depth: float = 0.0,
    end_cap_depth: float = 0.0,
    cap_rings: int = 2,
    squareness: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed elliptical tube along a polyline.

    Ring k is ``centres[k] + a_k c(phi) normals[k] + b_k s(phi) binormals[k]`` with
    ``phi = 2 pi j / segments`` and c = cos, s = sin for an ellipse; ``squareness`` > 2 gives a
    superellipse (|x/a|^p + |y/b|^p = 1, a rounded rectangle for p ≈ 4). A cap depth > 0 closes that end with a half-ellipsoid of that depth
    (``cap_rings`` extra rings and a pole); 0 closes it with a flat fan.

    Returns (vertices, faces, ring_of_vertex) where ring_of_vertex is the index k of the swept
    ring each vertex belongs to (-1 for cap vertices), so callers can pick vertices by position
    along the tube. Vertex ``k * segments + j`` is ring k, angle j, for the swept rings.
    """
    centres = np.asarray(centres, dtype=np.float64)
    m = len(centres)
    phi = 2.0 * np.pi * np.arange(segments) / segments
    power = 2.0 / squareness
    cos_phi = np.sign(np.cos(phi)) * np.abs(np.cos(phi)) ** power
    sin_phi = np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** power

    def ring(k: int, shrink: float, shift: np.ndarray) -> np.ndarray:
        return (
            centres[k] + shift
            + shrink * half_width_n[k] * cos_phi[:, None] * normals[k]
            + shrink * half_width_b[k] * sin_phi[:, None] * binormals[k]
        )

    tangent_start = centres[1] - centres[0]
    tangent_start /= np.linalg.norm(tangent_start)
    tangent_end = centres[-1] - centres[-2]
    tangent_end /= np.linalg.norm(tangent_end)

    swept = [ring(k, 1.0, np.zeros(3)) for k in range(m)]
    start_rings, end_rings = [], []
    start_pole, end_pole = centres[0].copy(), centres[-1].copy()
    if start_cap_depth > 0.0:
        angles = np.arange(1, cap_rings + 1) * (0.5 * np.pi) / (cap_rings + 1)
        start_rings = [ring(0, np.cos(a), -tangent_start * start_cap_depth * np.sin(a)) for a in angles[::-1]]
        start_pole = centres[0] - tangent_start * start_cap_depth
    if end_cap_depth > 0.0:
        angles = np.arange(1, cap_rings + 1) * (0.5 * np.pi) / (cap_rings + 1)
        end_rings = [ring(m - 1, np.cos(a), tangent_end * end_cap_depth * np.sin(a)) for a in angles]
        end_pole = centres[-1] + tangent_end * end_cap_depth

    # Swept rings come first so the documented index layout holds; `blocks` lists the ring
    # blocks in their order along the tube (start cap, swept rings, end cap).
    ring_vertices = np.vstack(swept + start_rings + end_rings)
    n_start, n_end = len(start_rings), len(end_rings)
    blocks = np.concatenate([
        m + np.arange(n_start),
        np.arange(m),
        m + n_start + np.arange(n_end),
    ])
    j = np.arange(segments)
    j1 = (j + 1) % segments
    faces = []
    for a_block, b_block in zip(blocks[:-1], blocks[1:]):
        a0, b0 = a_block * segments, b_block * segments
        faces.append(np.stack([a0 + j, a0 + j1, b0 + j1], 1))
        faces.append(np.stack([a0 + j, b0 + j1, b0 + j], 1))
    start_pole_index = len(ring_vertices)
    end_pole_index = start_pole_index + 1
    first, last = blocks[0] * segments, blocks[-1] * segments
    faces.append(np.stack([np.full(segments, start_pole_index), first + j1, first + j], 1))
    faces.append(np.stack([np.full(segments, end_pole_index), last + j, last + j1], 1))
    faces = np.vstack(faces)
    vertices = np.vstack([ring_vertices, start_pole, end_pole])

    # The winding above is outward when normals x binormals points along the tube; fix it
    # otherwise so callers may pass either handedness.
    mid = m // 2
    handed = np.dot(np.cross(normals[mid], binormals[mid]), centres[min(mid + 1, m - 1)] - centres[max(mid - 1, 0)])
    if handed < 0.0:
        faces = faces[:, ::-1]

    ring_of_vertex = np.full(len(vertices), -1, dtype=np.int64)
    ring_of_vertex[: m * segments] = np.repeat(np.arange(m), segments)
    return vertices, faces, ring_of_vertex


def largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep the connected piece with the most faces: surface extraction can leave crumbs or a
    small void shell inside a solid. Returns (vertices, faces, original index of each kept
    vertex)."""
    faces = np.asarray(faces, dtype=np.int64)
    label = np.arange(len(vertices))
    edges = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    while True:
        low = np.minimum(label[edges[:, 0]], label[edges[:, 1]])
        merged = label.copy()
        np.minimum.at(merged, edges[:, 0], low)
        np.minimum.at(merged, edges[:, 1], low)
        merged = merged[merged]
        if np.array_equal(merged, label):
            break
        label = merged
    face_label = label[faces[:, 0]]
    values, counts = np.unique(face_label, return_counts=True)
    return remove_unused_vertices(vertices, faces[face_label == values[np.argmax(counts)]])
