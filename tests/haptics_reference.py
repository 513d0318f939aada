"""Slow, obviously correct numpy twins of the haptics kernels (``server.haptics``), used only by tests.

Each twin works from first principles: brute force over every face instead of the grid, linear algebra
instead of hand-unrolled formulas, Dykstra's alternating projections instead of the subset search. An
agreement with the fast kernels therefore means something.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

# The kernels' constants, restated so a change there has to be made here on purpose.
OFFSET_M = 1e-6
KEEP_M = 5e-5
BARY_TOLERANCE = 1e-3
START_TOLERANCE = 1e-7
MAX_ITERATIONS = 6
CARRY_REACH_M = 0.004
SNAP_REACH_M = 0.002


# --- geometry --------------------------------------------------------------------------------------


def face_normal(a, b, c) -> np.ndarray:
    n = np.cross(np.subtract(b, a), np.subtract(c, a))
    length = np.linalg.norm(n)
    return n / length if length > 0 else np.zeros(3)


def closest_on_segment(p, a, b) -> tuple[np.ndarray, float]:
    ab = np.subtract(b, a)
    denominator = ab @ ab
    t = 0.0 if denominator == 0 else float(np.clip((np.subtract(p, a) @ ab) / denominator, 0.0, 1.0))
    return np.asarray(a) + t * ab, t


def closest_on_triangle(p, a, b, c) -> tuple[np.ndarray, np.ndarray]:
    """Closest point and its barycentric weights: the plane projection if it falls inside, else the best
    of the three edges' closest points."""
    p, a, b, c = (np.asarray(v, dtype=float) for v in (p, a, b, c))
    n = np.cross(b - a, c - a)
    if n @ n > 0:
        projection = p - ((p - a) @ n) / (n @ n) * n
        weights = plane_barycentric(projection, a, b, c)
        if weights.min() >= 0:
            return projection, weights
    best = None
    for (i, u), (j, w) in ((((0, a), (1, b))), (((1, b), (2, c))), (((2, c), (0, a)))):
        q, t = closest_on_segment(p, u, w)
        d = np.linalg.norm(q - p)
        if best is None or d < best[0]:
            weights = np.zeros(3)
            weights[i] += 1 - t
            weights[j] += t
            best = (d, q, weights)
    return best[1], best[2]


def plane_barycentric(p, a, b, c) -> np.ndarray:
    """Weights (u, v, w) with p's projection = u a + v b + w c, by least squares on the edge basis."""
    p, a, b, c = (np.asarray(v, dtype=float) for v in (p, a, b, c))
    basis = np.stack([b - a, c - a], axis=1)
    (v, w), *_ = np.linalg.lstsq(basis, p - a, rcond=None)
    return np.array([1 - v - w, v, w])


def segment_hit(p, q, a, b, c, two_sided: bool) -> tuple[float, int]:
    """(t, side) where p + t (q - p) crosses triangle abc, by intersecting the plane and testing the
    weights; (inf, 0) if it does not (or arrives from the back of a one-sided triangle)."""
    p, q, a, b, c = (np.asarray(v, dtype=float) for v in (p, q, a, b, c))
    n = np.cross(b - a, c - a)
    d = q - p
    denominator = d @ n
    if denominator == 0:
        return math.inf, 0
    side = 1 if denominator < 0 else -1
    if side < 0 and not two_sided:
        return math.inf, 0
    t = ((a - p) @ n) / denominator
    if t < -START_TOLERANCE or t > 1:
        return math.inf, 0
    weights = plane_barycentric(p + t * d, a, b, c)
    if weights.min() < -1e-12:
        return math.inf, 0
    return float(t), side


def first_hit(p, q, vertices, faces, two_sided, exclude=()) -> tuple[float, int, int]:
    best = (math.inf, -1, 0)
    for f, (i, j, k) in enumerate(faces):
        if f in exclude:
            continue
        t, side = segment_hit(p, q, vertices[i], vertices[j], vertices[k], bool(two_sided[f]))
        if t < best[0]:
            best = (t, f, side)
    return best


def closest_face(p, reach, vertices, faces) -> tuple[int, np.ndarray, np.ndarray, float]:
    best = (-1, None, None, reach)
    for f, (i, j, k) in enumerate(faces):
        q, weights = closest_on_triangle(p, vertices[i], vertices[j], vertices[k])
        d = float(np.linalg.norm(q - p))
        if d < best[3]:
            best = (f, q, weights, d)
    return best


def grid_lists(vertices, faces, cell, margin) -> tuple[np.ndarray, np.ndarray, dict[int, list[int]]]:
    """(origin, dims, cell index -> sorted faces) of the uniform grid, cell by cell from each face's box."""
    lo = vertices.min(axis=0) - margin
    hi = vertices.max(axis=0) + margin
    dims = np.floor((hi - lo) / cell).astype(int) + 1
    lists: dict[int, list[int]] = {}
    for f, corners in enumerate(faces):
        box_lo = vertices[corners].min(axis=0) - margin
        box_hi = vertices[corners].max(axis=0) + margin
        first = np.clip(np.floor((box_lo - lo) / cell).astype(int), 0, dims - 1)
        last = np.clip(np.floor((box_hi - lo) / cell).astype(int), 0, dims - 1)
        for i, j, k in itertools.product(*(range(first[a], last[a] + 1) for a in range(3))):
            lists.setdefault(int((i * dims[1] + j) * dims[2] + k), []).append(f)
    return lo, dims, {c: sorted(v) for c, v in lists.items()}


# --- the goal --------------------------------------------------------------------------------------


def constrained_goal(x, normals, offsets, cycles: int = 20000) -> np.ndarray:
    """Nearest point to x with n_k . q >= d_k for every plane, by Dykstra's alternating projections."""
    q = np.asarray(x, dtype=float).copy()
    corrections = [np.zeros(3) for _ in normals]
    for _ in range(cycles):
        before = q.copy()
        for k, (n, d) in enumerate(zip(normals, offsets)):
            y = q + corrections[k]
            n = np.asarray(n, dtype=float)
            projected = y if n @ y >= d else y + (d - n @ y) * n
            corrections[k] = y - projected
            q = projected
        if np.linalg.norm(q - before) < 1e-15:
            break
    return q


def goal_by_subsets(x, normals, offsets) -> np.ndarray | None:
    """The same goal by linear algebra: the nearest feasible projection onto any subset's intersection."""
    x = np.asarray(x, dtype=float)
    best = None
    for size in range(len(normals) + 1):
        for subset in itertools.combinations(range(len(normals)), size):
            if subset:
                N = np.array([normals[k] for k in subset], dtype=float)
                d = np.array([offsets[k] for k in subset], dtype=float)
                gram = N @ N.T
                if abs(np.linalg.det(gram)) < 1e-10:
                    continue
                q = x + N.T @ np.linalg.solve(gram, d - N @ x)
            else:
                q = x
            feasible = all(np.asarray(n) @ q >= dk - 1e-12 for n, dk in zip(normals, offsets))
            if feasible and (best is None or np.linalg.norm(q - x) < np.linalg.norm(best - x)):
                best = q
    return best


# --- input -----------------------------------------------------------------------------------------


def interpolate(samples, t) -> tuple[np.ndarray, np.ndarray, bool]:
    """(position, velocity, engaged) at time t from a plain list of (t, x, y, z, engaged) samples."""
    samples = [tuple(map(float, s)) for s in samples]
    if not samples:
        return np.zeros(3), np.zeros(3), False
    before = [s for s in samples if s[0] <= t]
    if not before:
        return np.array(samples[0][1:4]), np.zeros(3), False
    here = before[-1]
    later = [s for s in samples if s[0] > here[0]]
    if not later or not here[4] or not later[0][4]:
        return np.array(here[1:4]), np.zeros(3), bool(here[4])
    there = later[0]
    alpha = (t - here[0]) / (there[0] - here[0])
    a, b = np.array(here[1:4]), np.array(there[1:4])
    return a + alpha * (b - a), (b - a) / (there[0] - here[0]), True


# --- the probe -------------------------------------------------------------------------------------


class ReferenceProbe:
    """The proxy algorithm of ``server.haptics.proxy`` step by step, on whole meshes without a grid.

    Args:
        vertices, faces, face_tissue, two_sided: one mesh (the first snapshot).
        tissues: (T, 5) rows (stiffness, damping, static, dynamic, lag); limits (stiffness, force, damping).
    """

    def __init__(self, vertices, faces, face_tissue, two_sided, tissues, limits) -> None:
        self.vertices = np.asarray(vertices, dtype=float).copy()
        self.previous = self.vertices.copy()
        self.faces = np.asarray(faces)
        self.face_tissue = np.asarray(face_tissue)
        self.two_sided = np.asarray(two_sided)
        self.tissues = np.asarray(tissues)
        self.limits = np.asarray(limits)
        self.down = False
        self.constraints: list[tuple[int, int]] = []
        self.sticking = True
        self.proxy = np.zeros(3)
        self.primary: tuple[int, int, np.ndarray] | None = None

    def move_surface(self, vertices) -> None:
        self.previous = self.vertices
        self.vertices = np.asarray(vertices, dtype=float).copy()
        self._changed = True

    def _plane(self, f, side, vertices=None):
        v = self.vertices if vertices is None else vertices
        a, b, c = v[self.faces[f]]
        return a, b, c, side * face_normal(a, b, c)

    def _retain(self, p, x) -> bool:
        kept = []
        for f, side in self.constraints:
            a, b, c, n = self._plane(f, side)
            if n @ n == 0 or n @ (x - a) >= OFFSET_M or abs(n @ (p - a) - OFFSET_M) > KEEP_M:
                continue
            if not plane_barycentric(p, a, b, c).min() >= -BARY_TOLERANCE:
                continue
            kept.append((f, side))
        dropped = len(kept) != len(self.constraints)
        self.constraints = kept
        return dropped

    def _goal(self, aim):
        normals, offsets = [], []
        for f, side in self.constraints:
            a, _, _, n = self._plane(f, side)
            normals.append(n)
            offsets.append(n @ a + OFFSET_M)
        return goal_by_subsets(aim, normals, offsets)

    def _move(self, p, target, add_hit=True):
        exclude = [f for f, _ in self.constraints]
        t, f, side = first_hit(p, target, self.vertices, self.faces, self.two_sided, exclude)
        if f < 0:
            return target, -1
        hit = p + max(t, 0.0) * (target - p)
        _, _, _, n = self._plane(f, side)
        if add_hit and len(self.constraints) < 3:
            self.constraints.append((f, side))
        return hit + OFFSET_M * n, f

    def _solve(self, p, x, aim):
        for _ in range(MAX_ITERATIONS):
            goal = self._goal(aim)
            if goal is None:
                return p
            full = len(self.constraints) == 3
            p, hit = self._move(p, goal)
            if hit >= 0:
                if full:
                    return p
                continue
            if not self._retain(p, x):
                return p
            aim = x
        goal = self._goal(x)
        if goal is not None:
            p, _ = self._move(p, goal)
        return p

    def _primary(self, p):
        best = None
        for f, side in self.constraints:
            a, b, c, n = self._plane(f, side)
            q, weights = closest_on_triangle(p, a, b, c)
            d = np.linalg.norm(q - p)
            if best is None or d < best[0]:
                best = (d, f, side, q, weights, n)
        return best[1:]

    def step(self, tip, velocity=(0.0, 0.0, 0.0), engaged=True) -> dict:
        x = np.asarray(tip, dtype=float)
        v = np.asarray(velocity, dtype=float)
        changed = getattr(self, "_changed", False)
        self._changed = False
        if not engaged:
            self.down = False
            self.constraints = []
            self.primary = None
            self.proxy = x
            return {"touching": False, "proxy": x, "force": np.zeros(3)}
        if not self.down:
            self.down = True
            self.constraints = []
            self.sticking = True
            p = x
            f, q, _, _ = closest_face(x, SNAP_REACH_M, self.vertices, self.faces)
            if f >= 0 and not self.two_sided[f]:
                _, _, _, n = self._plane(f, 1)
                if (x - q) @ n < 0:
                    self.constraints = [(f, 1)]
                    p = q + OFFSET_M * n
            was_touching = False
        else:
            p = self.proxy
            if changed:
                if self.constraints and self.primary is not None:
                    f, side, weights = self.primary
                    a, b, c, n = self._plane(f, side)
                    p = weights @ np.array([a, b, c]) + OFFSET_M * n
                else:
                    f, q_old, weights, _ = closest_face(p, CARRY_REACH_M, self.previous, self.faces)
                    if f >= 0:
                        p = p + weights @ self.vertices[self.faces[f]] - q_old
            was_touching = bool(self.constraints)
        self._retain(p, x)
        aim, stuck = x, False
        if was_touching and self.constraints:
            f = self.primary[0] if self.primary is not None else self.constraints[0][0]
            static, dynamic = self.tissues[self.face_tissue[f], 2:4]
            goal = self._goal(x)
            if goal is not None:
                move = goal - p
                distance = np.linalg.norm(move)
                depth = max(0.0, np.linalg.norm(x - goal) - OFFSET_M)
                if distance <= (static if self.sticking else dynamic) * depth:
                    self.sticking, stuck = True, True
                else:
                    self.sticking = False
                    aim = goal - dynamic * depth / distance * move
        else:
            self.sticking = True
        if not stuck:
            p = self._solve(p, x, aim)
        self.proxy = p
        if not self.constraints:
            self.primary = None
            self.sticking = True
            return {"touching": False, "proxy": x, "force": np.zeros(3)}
        f, side, contact, weights, normal = self._primary(p)
        self.primary = (f, side, weights)
        row = self.tissues[self.face_tissue[f]]
        force = row[0] * self.limits[0] * (contact - x) - row[1] * self.limits[2] * v
        pressing = force @ normal
        if pressing < 0:
            force = force - pressing * normal
        magnitude = np.linalg.norm(force)
        if magnitude > self.limits[1]:
            force = force * self.limits[1] / magnitude
        return {"touching": True, "proxy": contact, "force": force, "face": f, "normal": normal,
                "depth": max(0.0, normal @ (contact - x))}


def inside_closed_mesh(point, vertices, faces, direction=(0.5773, 0.5774, 0.5775)) -> bool:
    """Whether ``point`` is inside a closed mesh: the parity of a ray's crossings, all faces at once."""
    o = np.asarray(point, dtype=float)
    d = np.asarray(direction, dtype=float)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-18
    inverse = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    u = inverse * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inverse * (q @ d)
    t = inverse * np.einsum("ij,ij->i", e2, q)
    crossings = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return bool(np.count_nonzero(crossings) % 2)
