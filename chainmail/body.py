"""A ChainMail body: elements joined by links, deformed by sponsors and relaxed toward its rest shape.

State model: the body stores each element's displacement ``u`` from a *base pose* (the rest shape unless a
caller passes ``base=``), and ``positions = base + u``. The link limits always apply to ``u``: a carrier's
rigid motion given as the base is therefore never read as shear, and when a call brings a new base the
elements ride on it, keeping their displacement from it. Every call that takes ``base`` uses the rest shape
when it is ``None``; a caller whose carrier moves passes its pose to every call.
"""

from __future__ import annotations

import concurrent.futures
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from . import config, kernels, topology
from .material import Material
from .validation import as_index_pairs, as_points, as_unique_indices

__all__ = ["METHODS", "Body", "BodyState", "DeformResult", "RelaxResult"]

METHODS = ("exact", "seed")

_pool_lock = threading.Lock()
_pool: concurrent.futures.ThreadPoolExecutor | None = None


def _worker_pool() -> concurrent.futures.ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = concurrent.futures.ThreadPoolExecutor(
                max_workers=max(1, config.AXIS_THREADS), thread_name_prefix="chainmail")
        return _pool


@dataclass(frozen=True)
class DeformResult:
    """What one :meth:`Body.deform` did."""

    method: str
    sponsors: int
    """Number of sponsors applied."""
    visited: int
    """Distinct elements examined."""
    moved: int
    """Distinct elements whose position changed, sponsors included."""
    conflicts: int
    """Distinct elements whose bounds cross, contradicted sponsors included (always 0 for ``"seed"``,
    which cannot detect them)."""
    conflict_elements: np.ndarray = field(repr=False)
    """Sorted ids of those elements."""
    conflicting_sponsors: np.ndarray = field(repr=False)
    """Sorted ids of sponsors whose target another sponsor contradicts."""
    sponsor_miss: float = 0.0
    """Largest distance between a sponsor's target and where it ended, in model units: 0 unless sponsors
    contradicted each other and yielded."""


@dataclass(frozen=True)
class RelaxResult:
    """What one :meth:`Body.relax` did."""

    sweeps: int
    largest_move: float
    """Largest coordinate change in the last sweep, in model units."""
    converged: bool
    """True when the last sweep moved nothing measurable."""


@dataclass(frozen=True, eq=False)
class BodyState:
    """Everything a :class:`Body` changes as it moves, captured by :meth:`Body.state` (private copies, in
    the body's internal numbering: only :meth:`Body.restore` of a body with the same elements reads it)."""

    elements: int
    displacements: np.ndarray = field(repr=False)
    base: np.ndarray = field(repr=False)
    held: np.ndarray = field(repr=False)


class _PassWork:
    """Preallocated scratch of one bound pass."""

    def __init__(self, n: int) -> None:
        self.bound = np.empty((n, 3))
        self.stamp = np.zeros(n, dtype=np.int64)
        self.queued = np.zeros(n, dtype=np.uint8)
        self.queue = np.empty(n, dtype=np.int32)
        self.touched = np.empty(n, dtype=np.int32)
        self.count = 0


class Body:
    """Elements (vertices) joined by links, deformed with ChainMail.

    Build one with :meth:`from_mesh` (links along polygon edges) or :meth:`from_edges` (any link graph).
    """

    def __init__(self, vertices, edges, material: Material | None = None) -> None:
        rest = as_points("vertices", vertices)
        n = rest.shape[0]
        if n == 0:
            raise ValueError("vertices must hold at least one element, got shape (0, 3)")
        edges = as_index_pairs("edges", edges, n, 2)
        if edges.shape[0] and (edges[:, 0] == edges[:, 1]).any():
            bad = int(np.flatnonzero(edges[:, 0] == edges[:, 1])[0])
            raise ValueError(f"edges row {bad} links element {int(edges[bad, 0])} to itself")
        material = Material(0.7, 1.1, 0.1) if material is None else material
        if not isinstance(material, Material):
            raise TypeError(f"material must be a chainmail.Material, got {type(material).__name__}")
        # Internally the elements are renumbered in breadth-first waves (see topology.locality_order); every
        # public array and index is in the caller's numbering.
        self._order = topology.locality_order(n, edges)
        self._inverse = np.empty_like(self._order)
        self._inverse[self._order] = np.arange(n)
        self._rest_external = rest
        self._rest_external.setflags(write=False)
        self._rest = np.ascontiguousarray(rest[self._order])
        self._rest.setflags(write=False)
        self._graph = topology.build_graph(n, self._inverse[edges])
        self._compression = np.full(n, material.compression)
        self._stretch = np.full(n, material.stretch)
        self._shear = np.full(n, material.shear)
        self._update_allowances()

        self._base = self._rest
        self._u = np.zeros((n, 3))
        self._held = np.zeros(n, dtype=np.uint8)
        self._slot = np.full(n, -1, dtype=np.int32)
        diagonal = float(np.linalg.norm(rest.max(axis=0) - rest.min(axis=0)))
        self._tol = config.CONFLICT_RELATIVE_TOL * (diagonal if diagonal > 0 else 1.0)

        # Passes: lower and upper bound against the previous state, then (only when sponsors contradict
        # each other) each bound again against the state the other one produced.
        self._passes = [_PassWork(n) for _ in range(4)]
        self._last_touched = n
        self._never = np.zeros(n, dtype=np.int64)  # a stamp array no epoch ever matches
        self._proposal = np.empty((n, 3))
        self._mark = np.zeros(n, dtype=np.int64)
        self._unique = np.empty(n, dtype=np.int32)
        self._crossings = np.empty(n, dtype=np.int32)
        self._epoch = 0
        self._seed_work: dict[str, np.ndarray] | None = None

    # ---------------------------------------------------------------------------------------------
    # Construction

    @classmethod
    def from_mesh(cls, vertices, faces, material: Material | None = None) -> Body:
        """A body whose links are the edges of a polygon mesh (``faces`` (F, 3) or (F, 4) indices)."""
        points = as_points("vertices", vertices)
        if points.shape[0] == 0:
            raise ValueError("vertices must hold at least one element, got shape (0, 3)")
        array = np.asarray(faces)
        width = array.shape[1] if array.ndim == 2 and array.shape[1] in (3, 4) else 3
        faces = as_index_pairs("faces", faces, points.shape[0], width)
        if faces.shape[0] == 0:
            raise ValueError("faces must hold at least one face, got shape (0, 3)")
        degenerate = np.zeros(faces.shape[0], dtype=bool)
        for a in range(width):
            for b in range(a + 1, width):
                degenerate |= faces[:, a] == faces[:, b]
        if degenerate.any():
            bad = int(np.flatnonzero(degenerate)[0])
            raise ValueError(f"faces row {bad} repeats a vertex: {faces[bad].tolist()}")
        return cls(points, topology.edges_from_faces(faces), material)

    @classmethod
    def from_edges(cls, vertices, edges, material: Material | None = None) -> Body:
        """A body with an arbitrary link graph: tetrahedra edges, lattices, extra struts."""
        return cls(vertices, edges, material)

    # ---------------------------------------------------------------------------------------------
    # Read-only views

    @property
    def n_elements(self) -> int:
        return self._rest.shape[0]

    @property
    def n_links(self) -> int:
        return self._graph.n_links

    @property
    def rest(self) -> np.ndarray:
        """(N, 3) float64 rest positions (read-only)."""
        return self._rest_external

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) float64 current positions (a copy)."""
        return _rows(self._base + self._u, self._inverse)

    @property
    def base(self) -> np.ndarray:
        """(N, 3) float64 pose the link limits are measured from (a copy)."""
        return _rows(self._base, self._inverse)

    @property
    def displacements(self) -> np.ndarray:
        """(N, 3) float64 positions minus base (a copy)."""
        return _rows(self._u, self._inverse)

    @property
    def largest_displacement(self) -> float:
        """Largest |coordinate| of positions minus base: 0 when the body sits exactly on its base pose."""
        return float(np.abs(self._u).max(initial=0.0))

    @property
    def held(self) -> np.ndarray:
        """Sorted ids of the sponsors that relaxation holds until :meth:`release`."""
        return np.sort(self._order[np.flatnonzero(self._held)])

    @property
    def graph(self) -> topology.LinkGraph:
        """The link graph in the internal (breadth-first) numbering; ``element_order`` maps it back."""
        return self._graph

    @property
    def element_order(self) -> np.ndarray:
        """(N,) original index of each internal element (a copy)."""
        return self._order.copy()

    @property
    def links(self) -> np.ndarray:
        """(L, 2) directed links (i, j) in the caller's numbering, one row per row of ``link_limits()``."""
        return np.column_stack([self._order[self._graph.source], self._order[self._graph.neighbour]])

    def link_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-link allowances ``(lo, hi)``, each (L, 3): ``lo <= u_j - u_i <= hi`` for link (i, j) of ``links``."""
        return self._lo.copy(), self._hi.copy()

    def material_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-element (compression, stretch, shear), each (N,) float64 (copies)."""
        inverse = self._inverse
        return self._compression[inverse], self._stretch[inverse], self._shear[inverse]

    # ---------------------------------------------------------------------------------------------
    # Materials

    def set_material(self, indices, material: Material) -> None:
        """Give ``material`` to the elements ``indices``; links take their stiffer endpoint.

        Nothing moves. If the current shape breaks the new limits, :meth:`max_violation` shows it and
        :meth:`relax` (or :meth:`reset`) brings it back inside before the next exact deform relies on it.
        """
        if not isinstance(material, Material):
            raise TypeError(f"material must be a chainmail.Material, got {type(material).__name__}")
        idx = self._inverse[as_unique_indices("indices", indices, self.n_elements)]
        self._compression[idx] = material.compression
        self._stretch[idx] = material.stretch
        self._shear[idx] = material.shear
        self._update_allowances()

    def _update_allowances(self) -> None:
        args = (self._graph, self._rest, self._compression, self._stretch, self._shear)
        self._lo, self._hi = topology.link_allowances(*args)
        self._lo_src, self._hi_src = topology.source_allowances(*args)
        self._weight_lower = np.ascontiguousarray(-self._lo)

    # ---------------------------------------------------------------------------------------------
    # Deformation

    def deform(self, indices, targets, method: str = "exact", base=None) -> DeformResult:
        """Move the sponsors ``indices`` to absolute ``targets`` (k, 3) and let the links carry the rest.

        ``method="exact"`` applies all sponsors in one pass: every element is clamped into the bounds its
        links and the sponsors imply, the unique minimal movement after which every link is inside its
        limits. When sponsors contradict each other (for example two of them pulling a rigid region apart),
        the body does not tear: every link still ends inside its limits, the contradicted sponsors yield
        and stop short of their targets, and the result reports them, the elements whose bounds cross and
        how far the sponsors missed. ``method="seed"`` is the 2008 thesis's algorithm, kept as a baseline.
        The sponsors are held by :meth:`relax` until :meth:`release`.
        """
        if not isinstance(method, str) or method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        idx = as_unique_indices("indices", indices, self.n_elements)
        goal = as_points("targets", targets, idx.shape[0])
        self._set_base(base)
        sponsors = self._inverse[idx].astype(np.int32)
        displacement = goal - _rows(self._base, sponsors)

        self._held[:] = 0
        self._held[sponsors] = 1
        if sponsors.shape[0] == 0:
            empty = np.empty(0, dtype=np.int64)
            return DeformResult(method, 0, 0, 0, 0, empty, empty, 0.0)
        if method == "exact":
            if not displacement.any() and not self._u.any():
                # The body sits on its base and so do the sponsors: every link is at its base offset, inside
                # its limits, so the unique minimal movement is none (the usual breathing frame of a body
                # carried by its base, which would otherwise pay for two full passes).
                empty = np.empty(0, dtype=np.int64)
                return DeformResult(method, int(sponsors.shape[0]), 0, 0, 0, empty, empty, 0.0)
            return self._deform_exact(sponsors, displacement)
        return self._deform_seed(sponsors, displacement)

    def _deform_exact(self, sponsors: np.ndarray, displacement: np.ndarray) -> DeformResult:
        k = sponsors.shape[0]
        epoch = self._next_epoch()
        contradicted = np.zeros((4, k), dtype=np.uint8)
        self._slot[sponsors] = np.arange(k, dtype=np.int32)
        try:
            lower0, upper0, upper1, lower2 = self._passes
            self._run_pair((-1.0, lower0, None), (1.0, upper0, None), sponsors, displacement, epoch,
                           contradicted[:2])
            consistent = self._propose_median(displacement, lower0, upper0, epoch) and not contradicted[:2].any()
            if consistent:
                n_crossings = 0
                visited, moved = self._commit_pair(lower0, upper0, epoch)
            else:
                # Some sponsors contradict others: finish both one-sided projections and average them.
                self._run_pair((1.0, upper1, lower0), (-1.0, lower2, upper0), sponsors, displacement, epoch,
                               contradicted[2:])
                mark = self._next_epoch()
                n_unique = n_crossings = 0
                for work in (lower0, upper0, upper1, lower2):
                    n_unique, n_crossings = kernels.propose_yielding(
                        self._u, self._tol, lower0.bound, lower0.stamp, upper0.bound, upper0.stamp,
                        upper1.bound, upper1.stamp, lower2.bound, lower2.stamp, epoch, work.touched, work.count,
                        self._mark, mark, self._proposal, self._unique, n_unique, self._crossings, n_crossings)
                visited, moved = kernels.commit(self._u, self._proposal, self._unique, 0, n_unique, self._never,
                                                epoch)
        finally:
            self._slot[sponsors] = -1
        against = np.sort(self._order[sponsors[contradicted.any(axis=0)]])
        conflict_elements = np.union1d(self._order[self._crossings[:n_crossings]], against)
        miss = float(np.linalg.norm(self._u[sponsors] - displacement, axis=1).max())
        return DeformResult("exact", k, int(visited), int(moved), int(conflict_elements.shape[0]),
                            conflict_elements, against, miss)

    def _run_pair(self, first, second, sponsors, displacement, epoch, contradicted) -> None:
        """Run two independent bound passes."""
        graph = self._graph

        def run(job, flags):
            sign, work, other = job
            weight = self._hi if sign > 0 else self._weight_lower
            other_bound = self._proposal if other is None else other.bound
            other_stamp = self._never if other is None else other.stamp
            work.count, _, clash = kernels.bound_pass(
                sign, self._u, graph.indptr, graph.neighbour, weight, self._slot, sponsors, displacement,
                self._tol, work.bound, work.stamp, epoch, work.queued, work.queue, work.touched,
                other is not None, other_bound, other_stamp, flags)
            return clash

        # A pass's size is unknown before it runs; the last call's is a good guess, frames being alike.
        self._both(lambda: run(first, contradicted[0]), lambda: run(second, contradicted[1]),
                   self._last_touched)
        self._last_touched = first[1].count + second[1].count

    def _propose_median(self, displacement, lower, upper, epoch) -> bool:
        """Fill the median proposal for both touched lists; True if it proves the sponsors consistent."""
        graph = self._graph

        def propose(work, skip):
            kernels.propose_median(self._u, self._slot, displacement, lower.bound, lower.stamp, upper.bound,
                                   upper.stamp, epoch, work.touched, work.count, skip, self._proposal)

        def check(start, stop):
            return kernels.wave_front_violation(graph.indptr, graph.neighbour, self._lo, self._hi,
                                                self._proposal, lower.bound, upper.bound, upper.stamp, epoch,
                                                self._tol, lower.touched, start, stop)

        size = lower.count + upper.count
        # The upper list skips elements it shares with the lower one, so the two write disjoint rows.
        self._both(lambda: propose(lower, self._never), lambda: propose(upper, lower.stamp), size)
        half = lower.count // 2
        worst = self._both(lambda: check(0, half), lambda: check(half, lower.count), size)
        return max(worst) <= self._tol

    def _commit_pair(self, lower, upper, epoch) -> tuple[int, int]:
        def write(work, skip):
            return kernels.commit(self._u, self._proposal, work.touched, 0, work.count, skip, epoch)

        counts = self._both(lambda: write(lower, self._never), lambda: write(upper, lower.stamp),
                            lower.count + upper.count)
        return counts[0][0] + counts[1][0], counts[0][1] + counts[1][1]

    @staticmethod
    def _both(first, second, size: int):
        """Run two independent kernel calls, on two threads when there is enough work to pay for it."""
        if config.AXIS_THREADS > 1 and size >= config.PARALLEL_MIN_ELEMENTS:
            future = _worker_pool().submit(second)
            return first(), future.result()
        return first(), second()

    def _deform_seed(self, sponsors: np.ndarray, displacement: np.ndarray) -> DeformResult:
        n = self.n_elements
        k = sponsors.shape[0]
        chunks = max(1, min(config.AXIS_THREADS, k))
        if self._seed_work is None:
            workers = max(1, config.AXIS_THREADS)
            self._seed_work = {
                "run_stamp": np.zeros((workers, n), dtype=np.int64), "scratch": np.empty((workers, n, 3)),
                "queue": np.empty((workers, n), dtype=np.int32), "acc": np.empty((workers, n, 3)),
                "acc_stamp": np.zeros((workers, n), dtype=np.int64),
                "acc_list": np.empty((workers, n), dtype=np.int32),
                "visit_stamp": np.zeros((workers, n), dtype=np.int64),
                "visit_list": np.empty((workers, n), dtype=np.int32),
            }
        w = self._seed_work
        # Each call claims a fresh block of stamps: one for the call, one per run.
        epoch = self._epoch + 1
        self._epoch += k + 2
        bounds = np.linspace(0, k, chunks + 1).astype(np.int64)
        graph = self._graph

        def run(c: int):
            # Runs only read self._u, so every run starts from the unmodified state.
            return kernels.seed_runs(
                self._u, graph.indptr, graph.neighbour, self._lo_src, self._hi_src, sponsors, displacement,
                bounds[c], bounds[c + 1], epoch, w["run_stamp"][c], w["scratch"][c], w["queue"][c],
                w["acc"][c], w["acc_stamp"][c], w["acc_list"][c], w["visit_stamp"][c], w["visit_list"][c])

        if chunks > 1:
            pool = _worker_pool()
            futures = [pool.submit(run, c) for c in range(1, chunks)]
            counts = [run(0)] + [f.result() for f in futures]
        else:
            counts = [run(0)]

        self._slot[sponsors] = np.arange(k, dtype=np.int32)
        try:
            moved = kernels.seed_apply(
                self._u, k, self._slot, sponsors, displacement, w["acc"][:chunks], w["acc_stamp"][:chunks],
                w["acc_list"][:chunks], np.array([c[0] for c in counts], dtype=np.int64),
                np.full(chunks, epoch, dtype=np.int64), self._mark, self._next_epoch())
        finally:
            self._slot[sponsors] = -1
        visited = kernels.count_distinct(w["visit_list"][:chunks], np.array([c[1] for c in counts], dtype=np.int64),
                                         self._mark, self._next_epoch())
        empty = np.empty(0, dtype=np.int64)
        return DeformResult("seed", k, int(visited), int(moved), 0, empty, empty, 0.0)

    def _next_epoch(self) -> int:
        self._epoch += 1
        return self._epoch

    # ---------------------------------------------------------------------------------------------
    # Relaxation

    def relax(self, iterations: int | None = 10, time_budget_s: float | None = None, base=None,
              rest_pull: float | None = None) -> RelaxResult:
        """Sweep elements toward their rest shape (or ``base``) without ever leaving the link limits.

        Held sponsors stay where the last :meth:`deform` put them. Stops after ``iterations`` sweeps, when
        ``time_budget_s`` is spent (checked between sweeps), or when a sweep moves nothing measurable.
        ``rest_pull`` in [0, 1] is the share of each step that pulls toward the rest shape rather than
        toward the neighbours (default ``config.RELAX_REST_PULL``): a body held all round can use a small
        one, so held motion spreads far; an unheld body needs some to come back to rest at all.
        """
        if iterations is not None:
            if isinstance(iterations, bool) or not isinstance(iterations, int):
                raise TypeError(f"iterations must be an int or None, got {type(iterations).__name__}")
            if iterations < 0:
                raise ValueError(f"iterations must be >= 0, got {iterations}")
        if time_budget_s is not None:
            if isinstance(time_budget_s, bool) or not isinstance(time_budget_s, (int, float)):
                raise TypeError(f"time_budget_s must be a number or None, got {type(time_budget_s).__name__}")
            if not math.isfinite(time_budget_s) or time_budget_s <= 0:
                raise ValueError(f"time_budget_s must be a finite number > 0, got {time_budget_s!r}")
        if iterations is None and time_budget_s is None:
            raise ValueError("relax needs iterations or time_budget_s (or both)")
        pull = config.RELAX_REST_PULL if rest_pull is None else rest_pull
        if isinstance(pull, bool) or not isinstance(pull, (int, float)) or not 0.0 <= pull <= 1.0:
            raise ValueError(f"rest_pull must be a number in [0, 1], got {rest_pull!r}")
        self._set_base(base)
        deadline = None if time_budget_s is None else time.perf_counter() + time_budget_s
        graph = self._graph
        still = self._tol
        sweeps = 0
        largest = 0.0
        while iterations is None or sweeps < iterations:
            largest = kernels.relax_sweep(self._u, graph.indptr, graph.neighbour, self._lo, self._hi,
                                          graph.colour_order, self._held, config.RELAX_OMEGA, float(pull))
            sweeps += 1
            if largest <= still:
                break
            if deadline is not None and time.perf_counter() >= deadline:
                break
        return RelaxResult(sweeps, float(largest), sweeps > 0 and largest <= still)

    def release(self) -> None:
        """Stop holding the last sponsors: relaxation may now move them back toward rest."""
        self._held[:] = 0

    def reset(self) -> None:
        """Return to the rest shape with the rest pose as base, holding nothing."""
        self._u[:] = 0.0
        self._held[:] = 0
        self._base = self._rest

    def state(self) -> BodyState:
        """A copy of the shape, base and held sponsors, for :meth:`restore`: a caller that finds a step
        went wrong (its inputs were not finite, its sponsors kept contradicting each other) can go back to
        the last state it trusted. Materials and links are not part of it; they do not move."""
        return BodyState(self.n_elements, self._u.copy(), self._base.copy(), self._held.copy())

    def restore(self, state: BodyState) -> None:
        """Return exactly to a state :meth:`state` captured from a body with the same elements."""
        if not isinstance(state, BodyState):
            raise TypeError(f"state must be a chainmail.BodyState from Body.state(), got {type(state).__name__}")
        if state.elements != self.n_elements:
            raise ValueError(f"state holds {state.elements} elements; this body has {self.n_elements}")
        # Copied again, so the same state can be restored more than once (a caller holding one organ's
        # last good state for several frames restores it each frame).
        self._u[:] = state.displacements
        self._held[:] = state.held
        self._base = state.base.copy()

    def max_violation(self) -> float:
        """Worst link-limit violation of the current shape, in model units (0 when every link is valid)."""
        graph = self._graph
        return float(kernels.max_violation(self._u, graph.indptr, graph.neighbour, self._lo, self._hi))

    def _set_base(self, base) -> None:
        if base is None:
            self._base = self._rest
        else:
            self._base = _rows(as_points("base", base, self.n_elements, copy=False), self._order)


def _rows(array: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """``array[indices]`` for an (N, 3) array: ``np.take`` gathers rows about 3.5 times faster than fancy
    indexing (30 against 105 microseconds for 8,400 rows, numpy 2.4), and a frame renumbers every body's
    positions twice."""
    return np.take(array, indices, axis=0)
