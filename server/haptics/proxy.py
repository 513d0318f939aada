"""God-object proxy rendering of a point tool tip against the touchable surfaces (Zilles & Salisbury 1995).

The proxy is where the tool tip would be if organs were perfectly rigid. Each tick:

1. **Carry.** When a new surface snapshot appeared, the proxy moves with the surface: in contact it is
   re-evaluated from its contact face and barycentric weights; free, it is shifted by the motion of the
   nearest surface point within ``CARRY_REACH_M`` (so a breathing lung sweeping over a still tip is
   caught by step 4 instead of passing through it).
2. **Release.** Contact faces are kept only while the tip is still below them and the proxy still on
   them (within their edges and at rest height).
3. **Friction.** A friction cone (Salisbury et al. 1995; Ruspini 1997) on the goal (the point nearest
   the tip on the allowed side of the contact planes): the proxy stays put while its tangential pull
   is within ``static_friction`` x penetration, and once sliding aims ``dynamic_friction`` x
   penetration short of the goal.
4. **Solve.** Up to ``MAX_ITERATIONS`` times: the goal on the allowed side of every contact plane (at
   most three: a face, a concave crease, a corner); the proxy moves toward it unless the segment
   crosses a face (continuous collision, so a tip moving 0.5 mm per tick never tunnels through a thin
   rib); a crossed face becomes a contact plane. The proxy rests ``OFFSET_M`` above its faces so
   rounding never puts it behind one.
5. **Force.** ``F = k (contact - tip) - b v`` with ``k`` and ``b`` the contact tissue's fractions of the
   device's maxima, never pulling into the surface, clamped to the device's maximum force.

Kernels work on plain arrays (``nogil=True, cache=True``, no allocation per tick) and never raise;
:class:`Probe` is the checked Python API for tests and tools. State and output layouts are the
``SF_*``, ``SI_*`` and ``OUT_*`` constants.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba as nb
import numpy as np

from anatomy.feel import TISSUE_FEEL
from anatomy.ids import TISSUES

from .devices import DeviceLimits
from .grid import closest_face, cull, first_hit
from .surfaces import SYNC_ACTIVE, SYNC_SEQ, SurfaceSet
from .triangles import (
    add,
    barycentric_point,
    closest_on_triangle,
    cross,
    dot,
    norm,
    plane_barycentric,
    scale,
    sub,
    unit_normal,
    vertex,
)

__all__ = ["OUT_SIZE", "SF_SIZE", "SI_SIZE", "Contact", "Probe", "constrained_goal", "probe_tick", "tissue_table"]

# Per-slot float state.
SF_PROXY = 0  # (3) the proxy, OFFSET_M above its faces when in contact
SF_BARY = 3  # (3) barycentric weights of the contact point on the primary face
SF_SIZE = 8
# Per-slot integer state.
SI_DOWN = 0  # the stylus was engaged on the previous tick
SI_COUNT = 1  # number of contact planes (0-3)
SI_FACE = 2  # (3) their faces
SI_SIDE = 5  # (3) the side of each face the proxy is on: +1 front (outside), -1 back (open sheets)
SI_PRIMARY = 8  # the face the contact point is reported on, -1 when free
SI_PRIMARY_SIDE = 9
SI_STICKING = 10  # inside the static friction cone
SI_SIZE = 12
# One output row per slot.
OUT_PROXY = 0  # (3) contact point on the surface (the tip when free)
OUT_FORCE = 3  # (3) newtons on the tip
OUT_ORGAN = 6  # organ index in the SurfaceSet, -1 when free
OUT_FACE = 7  # global face index, -1 when free
OUT_BARY = 8  # (3) barycentric weights on that face
OUT_DEPTH = 11  # penetration along the normal, metres
OUT_NORMAL = 12  # (3) outward normal of the contact face
OUT_TIP = 15  # (3) the tip the force was computed for
OUT_DISPLAY = 18  # (3) pseudo-haptic stylus position: tip + lag (contact - tip)
OUT_TISSUE = 21  # tissue index (anatomy.ids.TISSUES), -1 when free
OUT_TIME = 22  # clock time of the tip
OUT_ENGAGED = 23
OUT_SIZE = 24
# Tissue table columns and device limits, as the kernels read them.
TT_STIFFNESS, TT_DAMPING, TT_STATIC, TT_DYNAMIC, TT_LAG = range(5)
LIM_STIFFNESS, LIM_FORCE, LIM_DAMPING = range(3)

#: Rest height of the proxy above its contact faces, metres: far above rounding at thorax scale
#: (1e-16 x 0.3 m), far below anything felt (0.4 mN at 400 N/m).
OFFSET_M = 1e-6
#: A contact face is dropped once the proxy is farther than this from its rest height above it.
KEEP_M = 5e-5
#: ... or once the proxy's projection falls this far (in barycentric weight) outside the face.
BARY_TOLERANCE = 1e-3
#: Segment hits this far (as a fraction of the segment) behind its start still count.
START_TOLERANCE = 1e-7
#: Plane feasibility tolerance of the goal, metres.
FEASIBLE_M = 1e-12
MAX_ITERATIONS = 6
#: A free proxy is carried by surface motion within this distance (one frame of fast breathing motion
#: under the display exaggeration).
CARRY_REACH_M = 0.004
#: A stylus engaged within this distance inside a closed organ starts with its proxy on the surface.
SNAP_REACH_M = 0.002


def tissue_table(feel: Mapping | None = None) -> np.ndarray:
    """float64 (T, 5) rows for ``anatomy.ids.TISSUES``: stiffness, damping, static, dynamic friction, lag."""
    feel = TISSUE_FEEL if feel is None else feel
    table = np.empty((len(TISSUES), 5))
    for i, tissue in enumerate(TISSUES):
        f = feel[tissue]
        table[i] = (f.stiffness, f.damping, f.static_friction, f.dynamic_friction, f.lag)
    return table


# --- kernels -------------------------------------------------------------------------------------


@nb.njit(nogil=True, cache=True)
def _plane(vertices, faces, f, side):
    a = vertex(vertices, faces[f, 0])
    b = vertex(vertices, faces[f, 1])
    c = vertex(vertices, faces[f, 2])
    n = unit_normal(a, b, c)
    if side < 0:
        n = scale(n, -1.0)
    return a, b, c, n


@nb.njit(nogil=True, cache=True)
def _project(x, k, m1, e1, m2, e2, m3, e3):
    """Nearest point to x on the intersection of the first k planes m . q = e (unit normals)."""
    if k == 0:
        return x, True
    if k == 1:
        return add(x, scale(m1, e1 - dot(m1, x))), True
    if k == 2:
        g = dot(m1, m2)
        det = 1.0 - g * g
        if det < 1e-10:  # parallel planes: no line of intersection worth trusting
            return x, False
        r1 = e1 - dot(m1, x)
        r2 = e2 - dot(m2, x)
        return add(x, add(scale(m1, (r1 - g * r2) / det), scale(m2, (r2 - g * r1) / det))), True
    c23 = cross(m2, m3)
    det = dot(m1, c23)
    if abs(det) < 1e-10:
        return x, False
    q = add(scale(c23, e1), add(scale(cross(m3, m1), e2), scale(cross(m1, m2), e3)))
    return scale(q, 1.0 / det), True


@nb.njit(nogil=True, cache=True)
def constrained_goal(x, n0, d0, n1, d1, n2, d2, count):
    """The point nearest x with n_k . q >= d_k for the first ``count`` (<= 3) planes: (q, found).

    The answer of this small convex problem is x projected onto the intersection of some subset of
    the planes; every subset is tried and the nearest projection that satisfies all planes wins.
    """
    best = x
    best_d2 = math.inf
    for mask in range(1 << count):
        k = 0
        m1 = m2 = m3 = (0.0, 0.0, 0.0)
        e1 = e2 = e3 = 0.0
        for plane in range(count):
            if mask & (1 << plane):
                n = n0 if plane == 0 else (n1 if plane == 1 else n2)
                d = d0 if plane == 0 else (d1 if plane == 1 else d2)
                if k == 0:
                    m1, e1 = n, d
                elif k == 1:
                    m2, e2 = n, d
                else:
                    m3, e3 = n, d
                k += 1
        q, ok = _project(x, k, m1, e1, m2, e2, m3, e3)
        if not ok:
            continue
        if count > 0 and dot(n0, q) < d0 - FEASIBLE_M:
            continue
        if count > 1 and dot(n1, q) < d1 - FEASIBLE_M:
            continue
        if count > 2 and dot(n2, q) < d2 - FEASIBLE_M:
            continue
        d2q = dot(sub(q, x), sub(q, x))
        if d2q < best_d2:
            best_d2 = d2q
            best = q
    return best, best_d2 < math.inf


@nb.njit(nogil=True, cache=True)
def _retain(p, x, state_i, vertices, faces):
    """Keep the contact faces the tip still presses and the proxy still rests on; True if any went."""
    count = state_i[SI_COUNT]
    kept = 0
    for k in range(count):
        f = state_i[SI_FACE + k]
        side = state_i[SI_SIDE + k]
        a, b, c, n = _plane(vertices, faces, f, side)
        if dot(n, n) == 0.0:
            continue
        if dot(n, sub(x, a)) >= OFFSET_M:
            continue  # the tip has come back out: nothing presses the proxy onto this face
        if abs(dot(n, sub(p, a)) - OFFSET_M) > KEEP_M:
            continue
        u, v, w = plane_barycentric(p, a, b, c)
        if not min(u, v, w) >= -BARY_TOLERANCE:  # also false for NaN
            continue  # the proxy slid off this face (over a convex edge)
        state_i[SI_FACE + kept] = f
        state_i[SI_SIDE + kept] = side
        kept += 1
    state_i[SI_COUNT] = kept
    return kept != count


@nb.njit(nogil=True, cache=True)
def _goal(x, state_i, vertices, faces):
    count = state_i[SI_COUNT]
    zero = (0.0, 0.0, 0.0)
    n0 = n1 = n2 = zero
    d0 = d1 = d2 = 0.0
    for k in range(count):
        a, _, _, n = _plane(vertices, faces, state_i[SI_FACE + k], state_i[SI_SIDE + k])
        d = dot(n, a) + OFFSET_M
        if k == 0:
            n0, d0 = n, d
        elif k == 1:
            n1, d1 = n, d
        else:
            n2, d2 = n, d
    return constrained_goal(x, n0, d0, n1, d1, n2, d2, count)


@nb.njit(nogil=True, cache=True)
def _move(p, target, state_i, vertices, faces, two_sided, index, slots, add_hit):
    """Move p toward target, stopping OFFSET_M above the first face crossed: (p, hit face or -1)."""
    exclude = (state_i[SI_FACE], state_i[SI_FACE + 1], state_i[SI_FACE + 2])
    t, f, side = first_hit(p, target, vertices, faces, two_sided, index, slots, exclude, state_i[SI_COUNT],
                           START_TOLERANCE)
    if f < 0:
        return target, -1
    hit = add(p, scale(sub(target, p), max(t, 0.0)))
    _, _, _, n = _plane(vertices, faces, f, side)
    count = state_i[SI_COUNT]
    if add_hit and count < 3:
        state_i[SI_FACE + count] = f
        state_i[SI_SIDE + count] = side
        state_i[SI_COUNT] = count + 1
    return add(hit, scale(n, OFFSET_M)), f


@nb.njit(nogil=True, cache=True)
def _solve(p, x, aim, state_i, vertices, faces, two_sided, index, slots):
    """Step 4 of the module docstring: the constrained proxy from p toward ``aim`` (the tip, or the
    friction-limited goal), with contact planes kept for tip x. Once the proxy slides off a face the
    aim becomes the tip, so a tick never ends hovering beside a convex edge."""
    settled = False
    for _ in range(MAX_ITERATIONS):
        goal, found = _goal(aim, state_i, vertices, faces)
        if not found:
            return p  # degenerate planes: stay where it is safe
        full = state_i[SI_COUNT] == 3
        p, hit = _move(p, goal, state_i, vertices, faces, two_sided, index, slots, True)
        if hit >= 0:
            if full:
                return p  # a fourth plane: the proxy is wedged, stay at the hit
            continue
        if not _retain(p, x, state_i, vertices, faces):
            settled = True
            break
        aim = x
    if not settled:
        # Out of iterations just after leaving a face (a deep tip sliding over a curved surface): one
        # last collision toward the tip, so the tick never ends off the surface with the tip inside.
        goal, found = _goal(x, state_i, vertices, faces)
        if found:
            p, _ = _move(p, goal, state_i, vertices, faces, two_sided, index, slots, True)
    return p


@nb.njit(nogil=True, cache=True)
def _primary(p, state_i, vertices, faces):
    """The contact face nearest the proxy: (face, side, contact point, weights, normal)."""
    best = -1
    best_side = 1
    best_d2 = math.inf
    point = p
    weights = (1.0, 0.0, 0.0)
    normal = (0.0, 0.0, 0.0)
    for k in range(state_i[SI_COUNT]):
        f = state_i[SI_FACE + k]
        side = state_i[SI_SIDE + k]
        a, b, c, n = _plane(vertices, faces, f, side)
        q, u, v, w = closest_on_triangle(p, a, b, c)
        d2 = dot(sub(q, p), sub(q, p))
        if d2 < best_d2:
            best_d2 = d2
            best = f
            best_side = side
            point = q
            weights = (u, v, w)
            normal = n
    return best, best_side, point, weights, normal


@nb.njit(nogil=True, cache=True)
def _place(x, state_i, vertices, faces, two_sided, index, slots):
    """The proxy for a stylus that has just engaged at x: x itself, or the surface above x when x is
    just inside a closed organ (a stylus put down on an organ's surface lands a hair inside half the time)."""
    state_i[SI_COUNT] = 0
    state_i[SI_STICKING] = 1
    f, q, _, _ = closest_face(x, SNAP_REACH_M, vertices, faces, index, slots)
    if f < 0 or two_sided[f] != 0:
        return x
    _, _, _, n = _plane(vertices, faces, f, 1)
    if dot(sub(x, q), n) >= 0.0:
        return x
    state_i[SI_FACE] = f
    state_i[SI_SIDE] = 1
    state_i[SI_COUNT] = 1
    return add(q, scale(n, OFFSET_M))


@nb.njit(nogil=True, cache=True)
def _carry(p, state_f, state_i, vertices, previous_vertices, faces, index, previous_slots):
    """Step 1 of the module docstring: the proxy moved with a newly published surface."""
    primary = state_i[SI_PRIMARY]
    if state_i[SI_COUNT] > 0 and primary >= 0:
        a, b, c, n = _plane(vertices, faces, primary, state_i[SI_PRIMARY_SIDE])
        on_surface = barycentric_point(a, b, c, state_f[SF_BARY], state_f[SF_BARY + 1], state_f[SF_BARY + 2])
        return add(on_surface, scale(n, OFFSET_M))
    f, q_old, weights, _ = closest_face(p, CARRY_REACH_M, previous_vertices, faces, index, previous_slots)
    if f < 0:
        return p
    q_new = barycentric_point(vertex(vertices, faces[f, 0]), vertex(vertices, faces[f, 1]),
                              vertex(vertices, faces[f, 2]), weights[0], weights[1], weights[2])
    return add(p, sub(q_new, q_old))


@nb.njit(nogil=True, cache=True)
def _friction_aim(p0, x, static, dynamic, state_i, vertices, faces):
    """Step 3: (aim, stuck). From the goal on the current contact planes: stay at p0 while the pull
    toward it is inside the static cone; once sliding, aim short of it by the dynamic cone."""
    goal, found = _goal(x, state_i, vertices, faces)
    if not found:
        return x, False
    move = sub(goal, p0)
    distance = norm(move)
    # Penetration below the surface itself (the goal rests OFFSET_M above it), as the force sees it.
    depth = max(0.0, norm(sub(x, goal)) - OFFSET_M)
    limit = (static if state_i[SI_STICKING] != 0 else dynamic) * depth
    if distance <= limit:
        state_i[SI_STICKING] = 1
        return p0, True
    state_i[SI_STICKING] = 0
    return sub(goal, scale(move, dynamic * depth / distance)), False


@nb.njit(nogil=True, cache=True)
def _mask(slots, touchable, out):
    """The snapshot's grid slots with untouchable organs marked -1 (skipped by every query)."""
    for organ in range(slots.shape[0]):
        out[organ] = slots[organ] if touchable[organ] != 0 else -1
    return out


@nb.njit(nogil=True, cache=True)
def _forget_untouchable(state_i, face_organ, touchable):
    """Let go of contact faces on organs just made untouchable (hidden while being pressed)."""
    kept = 0
    for k in range(state_i[SI_COUNT]):
        f = state_i[SI_FACE + k]
        if touchable[face_organ[f]] != 0:
            state_i[SI_FACE + kept] = f
            state_i[SI_SIDE + kept] = state_i[SI_SIDE + k]
            kept += 1
    state_i[SI_COUNT] = kept
    primary = state_i[SI_PRIMARY]
    if primary >= 0 and touchable[face_organ[primary]] == 0:
        state_i[SI_PRIMARY] = -1


@nb.njit(nogil=True, cache=True)
def _write_free(out, x, t_now, engaged):
    for axis in range(3):
        out[OUT_PROXY + axis] = x[axis]
        out[OUT_FORCE + axis] = 0.0
        out[OUT_BARY + axis] = 0.0
        out[OUT_NORMAL + axis] = 0.0
        out[OUT_TIP + axis] = x[axis]
        out[OUT_DISPLAY + axis] = x[axis]
    out[OUT_ORGAN] = -1.0
    out[OUT_FACE] = -1.0
    out[OUT_DEPTH] = 0.0
    out[OUT_TISSUE] = -1.0
    out[OUT_TIME] = t_now
    out[OUT_ENGAGED] = 1.0 if engaged else 0.0


@nb.njit(nogil=True, cache=True)
def probe_tick(x, velocity, engaged, t_now, faces, face_organ, face_tissue, two_sided, vertices, grid_of, index,
               buffer, previous, tissues, limits, state_f, state_i, out, touchable, scratch):
    """One force-loop tick for one probe.

    Args (plain values and arrays; see the module docstring for the layouts):
        x, velocity: the tip and its velocity, 3-tuples (m, m/s); ``engaged``: the stylus is in use.
        faces ... two_sided: the SurfaceSet's static arrays; vertices (2, N, 3) and grid_of (2, O): its
            two snapshots; index: its per-organ grids (``SurfaceSet.index``). ``buffer`` is the snapshot
            to render against, ``previous`` the one of the previous tick (equal when nothing was
            published since).
        tissues (T, 5), limits (3,): tissue table and device limits.
        state_f (SF_SIZE,), state_i (SI_SIZE,): this probe's state, updated; out (OUT_SIZE,): written.
        touchable (O,) int64: non-zero for the organs the probe may touch (hidden organs are not).
        scratch (3, O) int64: working space (no allocation per tick).
    """
    if not engaged:
        state_i[SI_DOWN] = 0
        state_i[SI_COUNT] = 0
        state_i[SI_PRIMARY] = -1
        for axis in range(3):
            state_f[SF_PROXY + axis] = x[axis]
        _write_free(out, x, t_now, False)
        return
    V = vertices[buffer]
    slots = _mask(grid_of[buffer], touchable, scratch[0])
    _forget_untouchable(state_i, face_organ, touchable)
    if state_i[SI_DOWN] == 0:
        state_i[SI_DOWN] = 1
        p = _place(x, state_i, V, faces, two_sided, index, slots)
        was_touching = False
    else:
        p = (state_f[SF_PROXY], state_f[SF_PROXY + 1], state_f[SF_PROXY + 2])
        if previous != buffer:
            p = _carry(p, state_f, state_i, V, vertices[previous], faces, index,
                       _mask(grid_of[previous], touchable, scratch[1]))
        was_touching = state_i[SI_COUNT] > 0
    # Every point this tick's queries visit lies within |x - p| of the tip (the goal is the feasible
    # point nearest the tip, and p is feasible), so organs beyond that are culled once, not per query.
    d = norm(sub(x, p)) + 1e-4
    slots = cull((x[0] - d, x[1] - d, x[2] - d), (x[0] + d, x[1] + d, x[2] + d), slots, index[4], index[5],
                 scratch[2])
    _retain(p, x, state_i, V, faces)
    stuck = False
    aim = x
    if was_touching and state_i[SI_COUNT] > 0:
        tissue = face_tissue[state_i[SI_PRIMARY]] if state_i[SI_PRIMARY] >= 0 else face_tissue[state_i[SI_FACE]]
        aim, stuck = _friction_aim(p, x, tissues[tissue, TT_STATIC], tissues[tissue, TT_DYNAMIC], state_i, V, faces)
    else:
        state_i[SI_STICKING] = 1
    if not stuck:
        p = _solve(p, x, aim, state_i, V, faces, two_sided, index, slots)
    if state_i[SI_COUNT] == 0:
        state_i[SI_PRIMARY] = -1
        state_i[SI_STICKING] = 1
        for axis in range(3):
            state_f[SF_PROXY + axis] = p[axis]
        _write_free(out, x, t_now, True)
        return
    face, side, contact, weights, normal = _primary(p, state_i, V, faces)
    tissue = face_tissue[face]
    for axis in range(3):
        state_f[SF_PROXY + axis] = p[axis]
        state_f[SF_BARY + axis] = weights[axis]
    state_i[SI_PRIMARY] = face
    state_i[SI_PRIMARY_SIDE] = side

    k = tissues[tissue, TT_STIFFNESS] * limits[LIM_STIFFNESS]
    b = tissues[tissue, TT_DAMPING] * limits[LIM_DAMPING]
    force = sub(scale(sub(contact, x), k), scale(velocity, b))
    pressing = dot(force, normal)
    if pressing < 0.0:  # a surface pushes, it never pulls the tip in
        force = sub(force, scale(normal, pressing))
    magnitude = norm(force)
    if magnitude > limits[LIM_FORCE]:
        force = scale(force, limits[LIM_FORCE] / magnitude)
    lag = tissues[tissue, TT_LAG]
    for axis in range(3):
        out[OUT_PROXY + axis] = contact[axis]
        out[OUT_FORCE + axis] = force[axis]
        out[OUT_BARY + axis] = weights[axis]
        out[OUT_NORMAL + axis] = normal[axis]
        out[OUT_TIP + axis] = x[axis]
        out[OUT_DISPLAY + axis] = x[axis] + lag * (contact[axis] - x[axis])
    out[OUT_ORGAN] = face_organ[face]
    out[OUT_FACE] = face
    out[OUT_DEPTH] = max(0.0, dot(normal, sub(contact, x)))
    out[OUT_TISSUE] = tissue
    out[OUT_TIME] = t_now
    out[OUT_ENGAGED] = 1.0


# --- the checked Python API ----------------------------------------------------------------------


@dataclass(frozen=True)
class Contact:
    """One probe's result for one tick, decoded from an output row."""

    proxy: np.ndarray
    """(3,) contact point on the surface, or the tip when free."""
    force: np.ndarray
    """(3,) newtons on the tool tip."""
    organ: int
    """Organ index in the SurfaceSet (``organ_id`` names it), -1 when free."""
    organ_id: str | None
    face: int
    barycentric: np.ndarray
    """(3,) weights of the contact point on ``face``."""
    depth: float
    """Penetration along the normal, metres."""
    normal: np.ndarray
    """(3,) outward normal of the contact face."""
    tip: np.ndarray
    display: np.ndarray
    """(3,) where to draw the stylus for pseudo-haptics (tip pulled toward the surface by the tissue's lag)."""
    tissue: str | None
    time: float
    engaged: bool

    @property
    def touching(self) -> bool:
        return self.organ >= 0

    @classmethod
    def from_row(cls, row: np.ndarray, organ_ids) -> Contact:
        organ = int(row[OUT_ORGAN])
        tissue = int(row[OUT_TISSUE])
        return cls(
            proxy=row[OUT_PROXY:OUT_PROXY + 3].copy(),
            force=row[OUT_FORCE:OUT_FORCE + 3].copy(),
            organ=organ,
            organ_id=organ_ids[organ] if organ >= 0 else None,
            face=int(row[OUT_FACE]),
            barycentric=row[OUT_BARY:OUT_BARY + 3].copy(),
            depth=float(row[OUT_DEPTH]),
            normal=row[OUT_NORMAL:OUT_NORMAL + 3].copy(),
            tip=row[OUT_TIP:OUT_TIP + 3].copy(),
            display=row[OUT_DISPLAY:OUT_DISPLAY + 3].copy(),
            tissue=TISSUES[tissue] if tissue >= 0 else None,
            time=float(row[OUT_TIME]),
            engaged=bool(row[OUT_ENGAGED]),
        )


def _vector(value, name: str) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,):
        raise ValueError(f"{name} must have shape (3,); shape is {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return float(array[0]), float(array[1]), float(array[2])


class Probe:
    """One probe rendered against a :class:`SurfaceSet` outside the force loop (tests, tools): the same
    kernel the loop runs, one :meth:`step` per tick.

    Step at least once per surface update for the proxy to ride a moving surface exactly (the carry
    compares the current snapshot with the one before it).
    """

    def __init__(self, surfaces: SurfaceSet, *, limits: DeviceLimits | None = None, feel: Mapping | None = None) -> None:
        if not isinstance(surfaces, SurfaceSet):
            raise TypeError(f"surfaces must be a SurfaceSet, got {type(surfaces).__name__}")
        self.surfaces = surfaces
        self.limits = limits or DeviceLimits()
        self._limits = self.limits.as_array()
        self._tissues = tissue_table(feel)
        self._state_f = np.zeros(SF_SIZE)
        self._state_i = np.zeros(SI_SIZE, dtype=np.int64)
        self._state_i[SI_PRIMARY] = -1
        self._out = np.zeros(OUT_SIZE)
        self._touchable = np.ones(len(surfaces.organ_ids), dtype=np.int64)
        self._scratch = np.zeros((3, len(surfaces.organ_ids)), dtype=np.int64)
        self._buffer = int(surfaces.arrays["sync"][SYNC_ACTIVE])
        self._sequence = int(surfaces.arrays["sync"][SYNC_SEQ])

    def step(self, tip, velocity=(0.0, 0.0, 0.0), *, engaged: bool = True, t: float = 0.0) -> Contact:
        """Render ``tip`` (3,) metres moving at ``velocity`` (3,) m/s; ``engaged=False`` lifts the stylus."""
        x = _vector(tip, "tip")
        v = _vector(velocity, "velocity")
        a = self.surfaces.arrays
        buffer = int(a["sync"][SYNC_ACTIVE])
        sequence = int(a["sync"][SYNC_SEQ])
        previous = self._buffer if sequence != self._sequence else buffer
        if sequence != self._sequence and previous == buffer:
            previous = 1 - buffer  # two updates since the last step: the other buffer is the older one
        probe_tick(x, v, bool(engaged), float(t), a["faces"], a["face_organ"], a["face_tissue"], a["two_sided"],
                   a["vertices"], a["grid_of"], self.surfaces.index, buffer, previous, self._tissues, self._limits,
                   self._state_f, self._state_i, self._out, self._touchable, self._scratch)
        self._buffer = buffer
        self._sequence = sequence
        return Contact.from_row(self._out, self.surfaces.organ_ids)

    def lift(self) -> Contact:
        return self.step(self._out[OUT_TIP:OUT_TIP + 3], engaged=False)

    def set_touchable(self, organ_ids) -> None:
        """Only these organs can be touched from the next step (e.g. the shown ones)."""
        self._touchable[:] = self.surfaces.organ_mask(organ_ids)

    @property
    def proxy(self) -> np.ndarray:
        """(3,) the internal proxy (``OFFSET_M`` above the contact point when touching)."""
        return self._state_f[SF_PROXY:SF_PROXY + 3].copy()
