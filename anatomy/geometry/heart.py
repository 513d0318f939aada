"""Heart in its fibrous pericardium: an egg-shaped volume whose long axis runs from the base
(behind the sternum, right of the midline, at T5–T6) to the apex (left 5th intercostal space near
the mid-clavicular line) [textbook], with its underside flattened onto the diaphragm's central
tendon, which carries it down in inspiration.
"""

from __future__ import annotations

import numpy as np

from .implicit import mesh_implicit
from .spatial import HeightMap, distance_grid, winding_numbers

__all__ = ["HEART_CLEARANCE_MM", "build_heart"]

HEART_CLEARANCE_MM = 0.5
"""Gap kept between the heart's underside and the diaphragm's upper surface."""

_WALL_CLEARANCE_MM = 1.5
_SPACING_MM = 3.0


def build_heart(base: np.ndarray, apex: np.ndarray, radii: tuple[float, float], diaphragm_top: HeightMap,
                obstacles: list[tuple[np.ndarray, np.ndarray]], solids: list[tuple[np.ndarray, np.ndarray]],
                body_scale: float):
    """(vertices, faces, on_tendon indices) in mm.

    ``radii`` are the half-width and half-depth across the long axis at its widest; the shape
    narrows by a quarter toward the apex. ``obstacles`` (open surfaces: the chest wall) and
    ``solids`` (closed meshes: the sternum's parts, the cartilages, the airway) are kept ``_WALL_CLEARANCE_MM``
    away."""
    base, apex = np.asarray(base, float), np.asarray(apex, float)
    axis = apex - base
    length = float(np.linalg.norm(axis))
    e1 = axis / length
    e2 = np.cross(e1, [0.0, 0.0, 1.0])
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(e1, e2)
    centre = base + 0.45 * axis
    half_length = 0.5 * length + 6.0 * body_scale
    half_width, half_depth = radii
    taper = 0.25

    lo = np.minimum(base, apex) - max(half_width, half_depth) - 10.0 * body_scale
    hi = np.maximum(base, apex) + max(half_width, half_depth) + 10.0 * body_scale
    shape = np.ceil((hi - lo) / _SPACING_MM).astype(int) + 1
    clearance_grid = np.full(tuple(shape), np.inf)
    for vertices, faces in obstacles:
        distance_grid(vertices, faces, lo, _SPACING_MM, tuple(shape), cap=3.0 * _SPACING_MM, out=clearance_grid)
    for vertices, faces in solids:
        np.minimum(clearance_grid, _signed_distance_grid(vertices, faces, lo, tuple(shape)), out=clearance_grid)

    def sdf(points: np.ndarray) -> np.ndarray:
        local = points - centre
        u, v, w = local @ e1, local @ e2, local @ e3
        shrink = np.clip(1.0 - taper * u / half_length, 0.4, None)
        q = np.stack([u / half_length, v / (half_width * shrink), w / (half_depth * shrink)], axis=1)
        k0 = np.linalg.norm(q, axis=1)
        scale = min(half_length, half_width, half_depth)
        egg = (k0 - 1.0) * scale
        floor = diaphragm_top(points[:, :2])
        floor = np.where(np.isnan(floor), -np.inf, floor + HEART_CLEARANCE_MM)
        value = np.maximum(egg, floor - points[:, 2])
        # Keep off the chest wall and sternum (distance sampled on a grid, trilinear).
        return np.maximum(value, _WALL_CLEARANCE_MM - _trilinear(clearance_grid, lo, _SPACING_MM, points))

    vertices, faces = mesh_implicit(sdf, lo, hi, _SPACING_MM * body_scale, relax_iterations=4)
    floor = diaphragm_top(vertices[:, :2])
    on_tendon = np.nonzero(np.abs(vertices[:, 2] - (floor + HEART_CLEARANCE_MM)) < 1.0)[0]
    return vertices, faces, on_tendon


def _signed_distance_grid(vertices: np.ndarray, faces: np.ndarray, lo: np.ndarray, shape: tuple[int, int, int]):
    """Distance to a closed mesh, negative inside it. An unsigned distance is not enough: on a
    3 mm grid the thin shell it forbids around a bone can fall between grid points, and the
    heart's egg, which reaches the sternum, then took the bone's inside for its own (it sat
    3.7 mm into the sternum's body and 7 mm into the carina)."""
    cap = 3.0 * _SPACING_MM
    grid = distance_grid(vertices, faces, lo, _SPACING_MM, shape, cap=cap)
    # Grid points inside a solid lie within its bounding box; only those need a winding number.
    first = np.clip(np.ceil((vertices.min(axis=0) - lo) / _SPACING_MM), 0, np.array(shape) - 1).astype(int)
    last = np.clip(np.floor((vertices.max(axis=0) - lo) / _SPACING_MM), -1, np.array(shape) - 1).astype(int)
    if (last < first).any():
        return grid
    index = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(first, last)], indexing="ij"), axis=-1)
    index = index.reshape(-1, 3)
    inside = winding_numbers(lo + _SPACING_MM * index, vertices, faces) > 0.5
    cells = tuple(index[inside].T)
    grid[cells] = -np.minimum(grid[cells], cap)
    return grid


def _trilinear(grid: np.ndarray, lo: np.ndarray, spacing: float, points: np.ndarray) -> np.ndarray:
    shape = np.array(grid.shape)
    f = np.clip((points - lo) / spacing, 0.0, shape - 1.000001)
    i = np.floor(f).astype(int)
    t = f - i
    # Far from every obstacle the grid holds inf; cap it so interpolation stays finite.
    g = np.minimum(grid, 1e3)
    out = np.zeros(len(points))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = (t[:, 0] if dx else 1 - t[:, 0]) * (t[:, 1] if dy else 1 - t[:, 1]) * (t[:, 2] if dz else 1 - t[:, 2])
                out += w * g[i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz]
    return out
