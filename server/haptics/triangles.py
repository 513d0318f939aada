"""Point-triangle and segment-triangle primitives for the force loop, on 3-tuples of floats.

The loop calls these a few hundred times a millisecond, so they take and return tuples (kept in
registers by numba) instead of allocating small arrays. Inlined into their callers.
"""

from __future__ import annotations

import math

import numba as nb

__all__ = [
    "add",
    "barycentric_point",
    "closest_on_triangle",
    "cross",
    "dot",
    "norm",
    "plane_barycentric",
    "scale",
    "segment_hit",
    "sub",
    "unit_normal",
    "vertex",
]

_NJIT = {"nogil": True, "cache": True, "inline": "always"}


@nb.njit(**_NJIT)
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@nb.njit(**_NJIT)
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@nb.njit(**_NJIT)
def scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


@nb.njit(**_NJIT)
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@nb.njit(**_NJIT)
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@nb.njit(**_NJIT)
def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@nb.njit(**_NJIT)
def vertex(vertices, i):
    return (vertices[i, 0], vertices[i, 1], vertices[i, 2])


@nb.njit(**_NJIT)
def unit_normal(a, b, c):
    """Normal of triangle abc by the right-hand rule (outward for counter-clockwise winding); zero if
    the triangle is degenerate."""
    n = cross(sub(b, a), sub(c, a))
    length = norm(n)
    if length <= 0.0:
        return (0.0, 0.0, 0.0)
    return scale(n, 1.0 / length)


@nb.njit(**_NJIT)
def barycentric_point(a, b, c, u, v, w):
    return (u * a[0] + v * b[0] + w * c[0], u * a[1] + v * b[1] + w * c[1], u * a[2] + v * b[2] + w * c[2])


@nb.njit(**_NJIT)
def plane_barycentric(p, a, b, c):
    """Barycentric weights (u, v, w) of p's projection onto the plane of abc; NaN if degenerate.

    Unlike :func:`closest_on_triangle` the weights may be negative: their sign says on which side of
    each edge the projection falls.
    """
    e1 = sub(b, a)
    e2 = sub(c, a)
    r = sub(p, a)
    d11 = dot(e1, e1)
    d12 = dot(e1, e2)
    d22 = dot(e2, e2)
    r1 = dot(r, e1)
    r2 = dot(r, e2)
    det = d11 * d22 - d12 * d12
    if det <= 0.0:
        return math.nan, math.nan, math.nan
    v = (d22 * r1 - d12 * r2) / det
    w = (d11 * r2 - d12 * r1) / det
    return 1.0 - v - w, v, w


@nb.njit(**_NJIT)
def closest_on_triangle(p, a, b, c):
    """Closest point of triangle abc to p and its barycentric weights (u, v, w) on (a, b, c).

    Works through the Voronoi regions of the vertices, edges and face (the classic region test, see
    Ericson, Real-Time Collision Detection 5.1.5); a degenerate triangle falls into a vertex or edge
    region, so no division by zero.
    """
    ab = sub(b, a)
    ac = sub(c, a)
    ap = sub(p, a)
    d1 = dot(ab, ap)
    d2 = dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a, 1.0, 0.0, 0.0
    bp = sub(p, b)
    d3 = dot(ab, bp)
    d4 = dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b, 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return add(a, scale(ab, t)), 1.0 - t, t, 0.0
    cp = sub(p, c)
    d5 = dot(ab, cp)
    d6 = dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c, 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return add(a, scale(ac, t)), 1.0 - t, 0.0, t
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return add(b, scale(sub(c, b), t)), 0.0, 1.0 - t, t
    total = va + vb + vc
    v = vb / total
    w = vc / total
    return add(a, add(scale(ab, v), scale(ac, w))), 1.0 - v - w, v, w


@nb.njit(**_NJIT)
def segment_hit(p, q, a, b, c, two_sided, start_tolerance):
    """Where the segment p -> q enters triangle abc: (t, side), t in [-start_tolerance, 1] or t = inf.

    ``side`` is +1 when the segment arrives from the front (the side the normal points to), -1 from
    the back. A one-sided triangle (a closed organ's surface) only stops segments from the front, so
    a proxy that is somehow inside an organ can leave it. ``start_tolerance`` (a fraction of the
    segment) accepts a start a hair behind the plane, where rounding leaves a proxy resting on it.
    Möller-Trumbore: the barycentric solve of p + t (q - p) = a + v (b - a) + w (c - a).
    """
    direction = sub(q, p)
    e1 = sub(b, a)
    e2 = sub(c, a)
    pvec = cross(direction, e2)
    det = dot(e1, pvec)
    # det = -(q - p) . ((b - a) x (c - a)): positive when the segment runs against the normal.
    if det == 0.0 or not math.isfinite(det):
        return math.inf, 0
    side = 1 if det > 0.0 else -1
    if side < 0 and not two_sided:
        return math.inf, 0
    inverse = 1.0 / det
    tvec = sub(p, a)
    v = dot(tvec, pvec) * inverse
    if v < 0.0 or v > 1.0:
        return math.inf, 0
    qvec = cross(tvec, e1)
    w = dot(direction, qvec) * inverse
    if w < 0.0 or v + w > 1.0:
        return math.inf, 0
    t = dot(e2, qvec) * inverse
    if t < -start_tolerance or t > 1.0:
        return math.inf, 0
    return t, side
