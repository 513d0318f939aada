"""Harmonic carriers: free vertices moved by the smoothest field that meets their sponsors' motion.

Between the vertices a coupler drives (sponsors) lie vertices nothing drives. Each is moved by the
solution of the graph Laplace equation over the mesh (edge weights 1 / rest length) with the sponsors'
motion as boundary values: the smoothest field that meets them, with no overshoot (the discrete
maximum principle), so a region squeezed between carriers that part or close shares the squeeze over
its whole extent instead of folding where the nearest sponsor changes.

The equation is linear, so it is solved once at rest for weights and a frame costs small matrix
products. Two forms:

- :class:`HarmonicBlend` keeps weights on the sponsors bordering the free region, for sponsors that
  move independently (the lungs' bindings on the chest wall and the dome).
- :class:`RigidGroupBlend` serves sponsors that come in rigid groups (the diaphragm's tendon, its
  attachments on ribs, xiphoid and spine; the cartilages' bony ends): a group's motion is affine in
  the rest position, so its whole contribution to a free vertex folds into four numbers, and a frame
  costs a product with the groups' poses. Sponsors on deforming carriers (the diaphragm's margin on
  the cartilages) keep plain weights.

Each solved map is a :class:`LinearMap`, sparse when mostly zeros (separate meshes solved together).

The sparse solve is SciPy's SuperLU factorisation: a few tens of milliseconds for the diaphragm's
4500 free vertices, where a dense solve takes seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.linalg import splu

from .cage import RigidPose
from .geometry.meshing import edges_of
from .rows import put_rows, take_rows

__all__ = ["HarmonicBlend", "LinearMap", "RigidGroupBlend", "harmonic_solve"]

#: A solved map with fewer nonzeros than this share is kept sparse (separate meshes in one solve, such as
#: the 24 cartilages, leave most weights exactly zero).
SPARSE_BELOW = 0.5


@dataclass(frozen=True)
class LinearMap:
    """``values (K, 3) -> (F, 3)`` through a fixed (F, K) matrix, solved once.

    Kept sparse (only exact zeros dropped) when mostly zeros, otherwise dense and transposed: BLAS
    handles an (F, K) @ (K, 3) product poorly, and (3, K) @ (K, F) is one well-shaped product
    (measured 1.5x faster than three matrix-vector products)."""

    matrix: object
    """scipy CSR (F, K), or a dense (K, F) array."""

    @staticmethod
    def of(dense: np.ndarray) -> LinearMap:
        dense = np.asarray(dense, dtype=float)
        if np.count_nonzero(dense) < SPARSE_BELOW * dense.size:
            return LinearMap(csr_matrix(dense))
        return LinearMap(np.ascontiguousarray(dense.T))

    @property
    def shape(self) -> tuple[int, int]:
        """(F, K)."""
        return self.matrix.shape if isinstance(self.matrix, csr_matrix) else self.matrix.shape[::-1]

    def __call__(self, values: np.ndarray) -> np.ndarray:
        if isinstance(self.matrix, csr_matrix):
            return self.matrix @ values
        return (np.ascontiguousarray(np.asarray(values).T) @ self.matrix).T

    def toarray(self) -> np.ndarray:
        """The (F, K) matrix, dense."""
        return self.matrix.toarray() if isinstance(self.matrix, csr_matrix) else self.matrix.T.copy()


def harmonic_solve(rest: np.ndarray, faces: np.ndarray, free: np.ndarray, fixed: np.ndarray,
                   values: np.ndarray, extra_edges: np.ndarray | None = None,
                   vertical_gain: float = 0.0) -> np.ndarray:
    """(len(free), k) harmonic values at ``free`` given ``values`` (len(fixed), k) at ``fixed``.

    ``free`` and ``fixed`` are disjoint vertex indices; ``extra_edges`` (E, 2) join vertices no face joins
    (struts between separate meshes). A free vertex joined to no fixed vertex through free ones (an island)
    has no defined value; it is an error, not a silent zero. ``vertical_gain`` g makes an edge conduct
    ``1 + g cos²`` times more, cos the cosine of its angle with the vertical, so values spread further up
    and down than sideways."""
    if not np.isfinite(vertical_gain) or vertical_gain < 0:
        raise ValueError(f"vertical_gain: expected a finite number >= 0, got {vertical_gain}")
    rest = np.asarray(rest, dtype=float)
    free = np.asarray(free, dtype=np.int64)
    fixed = np.asarray(fixed, dtype=np.int64)
    values = np.asarray(values, dtype=float)
    if values.ndim != 2 or len(values) != len(fixed):
        raise ValueError(f"values: expected shape ({len(fixed)}, k), got {values.shape}")
    if np.intersect1d(free, fixed).size:
        raise ValueError("free and fixed vertices overlap")
    edges = _edges(faces, extra_edges)
    span = rest[edges[:, 1]] - rest[edges[:, 0]]
    length = np.maximum(np.linalg.norm(span, axis=1), 1e-9)
    conductance = (1.0 + vertical_gain * (span[:, 2] / length) ** 2) / length
    a = np.concatenate([edges[:, 0], edges[:, 1]])
    b = np.concatenate([edges[:, 1], edges[:, 0]])
    g = np.concatenate([conductance, conductance])
    local = np.full(len(rest), -1, dtype=np.int64)
    local[free] = np.arange(len(free))
    fixed_row = np.full(len(rest), -1, dtype=np.int64)
    fixed_row[fixed] = np.arange(len(fixed))
    from_free = local[a] >= 0
    stray = from_free & (local[b] < 0) & (fixed_row[b] < 0)
    if stray.any():
        raise ValueError(f"vertex {int(b[stray][0])} borders the free region but is neither free nor fixed")
    degree = np.bincount(local[a[from_free]], weights=g[from_free], minlength=len(free))
    inner = from_free & (local[b] >= 0)
    rows = np.concatenate([np.arange(len(free)), local[a[inner]]])
    cols = np.concatenate([np.arange(len(free)), local[b[inner]]])
    data = np.concatenate([degree, -g[inner]])
    laplacian = coo_matrix((data, (rows, cols)), shape=(len(free), len(free))).tocsc()
    border = from_free & (fixed_row[b] >= 0)
    right = np.zeros((len(free), values.shape[1]))
    np.add.at(right, local[a[border]], g[border, None] * values[fixed_row[b[border]]])
    grounded = np.zeros(len(free), dtype=bool)
    grounded[local[a[border]]] = True
    _check_grounded(free, local, a, b, inner, grounded)
    return splu(laplacian).solve(right)


def _check_grounded(free, local, a, b, inner, grounded) -> None:
    """Every free vertex must reach a fixed one through free vertices, or its value is undefined."""
    reached = grounded.copy()
    frontier = reached.copy()
    src, dst = local[a[inner]], local[b[inner]]
    while frontier.any():
        step = np.zeros(len(free), dtype=bool)
        step[dst[frontier[src]]] = True
        frontier = step & ~reached
        reached |= step
    if not reached.all():
        raise ValueError(f"{int((~reached).sum())} free vertices (first: vertex {int(free[~reached][0])}) are "
                         f"joined to no sponsor")


@dataclass(frozen=True)
class HarmonicBlend:
    """Free vertices carried by the harmonic interpolation of their organ's sponsors' motion.

    Each free vertex moves by the weighted mean of the motion of the sponsors bordering the free region.
    Solved once at rest, per organ of a combined mesh, as dense weights on the bordering sponsors only
    (a few hundred), so a frame costs one small matrix product per organ."""

    free_rows: tuple[np.ndarray, ...]
    """Per organ: rows into the free set."""
    sponsor_rows: tuple[np.ndarray, ...]
    """Per organ: rows into the sponsor set of the sponsors bordering the free region."""
    weights: tuple[LinearMap, ...]
    """Per organ: the (free, bordering) weights; each row sums to 1."""

    @staticmethod
    def solve(rest: np.ndarray, faces: np.ndarray, free: np.ndarray, sponsors: np.ndarray,
              parts: Sequence[slice], vertical_gain: float = 0.0) -> HarmonicBlend:
        """``parts``: each organ's slice of the vertex rows (no edge crosses from one to another);
        ``vertical_gain`` as in :func:`harmonic_solve`."""
        bordering_all = _bordering(faces, free, sponsors)
        sponsor_row = np.full(len(rest), -1, dtype=np.int64)
        sponsor_row[sponsors] = np.arange(len(sponsors))
        free_rows, sponsor_rows, weights = [], [], []
        for part in parts:
            here = np.flatnonzero((free >= part.start) & (free < part.stop))
            bordering = bordering_all[(bordering_all >= part.start) & (bordering_all < part.stop)]
            free_rows.append(here)
            sponsor_rows.append(sponsor_row[bordering])
            identity = np.eye(len(bordering))
            weights.append(LinearMap.of(harmonic_solve(rest, faces, free[here], bordering, identity,
                                                       vertical_gain=vertical_gain)))
        return HarmonicBlend(tuple(free_rows), tuple(sponsor_rows), tuple(weights))

    def motion(self, sponsor_motion: np.ndarray, n_free: int) -> np.ndarray:
        """(n_free, 3) motion of the free vertices given the sponsors' motion (k, 3)."""
        out = np.zeros((n_free, 3))
        for rows, bordering, weights in zip(self.free_rows, self.sponsor_rows, self.weights):
            put_rows(out, rows, weights(take_rows(sponsor_motion, bordering)))
        return out


def _edges(faces: np.ndarray, extra_edges: np.ndarray | None) -> np.ndarray:
    edges = edges_of(np.asarray(faces, dtype=np.int64))
    if extra_edges is None or not len(extra_edges):
        return edges
    extra = np.sort(np.asarray(extra_edges, dtype=np.int64).reshape(-1, 2), axis=1)
    return np.unique(np.vstack([edges, extra[extra[:, 0] != extra[:, 1]]]), axis=0)


def _bordering(faces: np.ndarray, free: np.ndarray, sponsors: np.ndarray,
               extra_edges: np.ndarray | None = None) -> np.ndarray:
    """Sponsors joined by an edge to a free vertex (the only ones the free region's values depend on)."""
    edges = _edges(faces, extra_edges)
    is_free = np.zeros(int(edges.max()) + 1, dtype=bool)
    is_free[free] = True
    is_sponsor = np.zeros_like(is_free)
    is_sponsor[sponsors] = True
    touching = np.concatenate([edges[is_free[edges[:, 0]] & is_sponsor[edges[:, 1]], 1],
                               edges[is_free[edges[:, 1]] & is_sponsor[edges[:, 0]], 0]])
    return np.unique(touching)


@dataclass(frozen=True)
class RigidGroupBlend:
    """The harmonic carrier for sponsors in rigid groups plus loose ones (see the module docstring).

    For a group moving by ``x -> R x + t`` its sponsors' motion is ``(R - I) r + t``, so its share of free
    vertex i is ``(R - I) M_i + t m_i`` with ``M_i`` the weighted sum of the group's rest positions and
    ``m_i`` the sum of its weights: four numbers per vertex and group, solved once."""

    moments: LinearMap
    """(free, groups * 4): per group, the weighted rest positions (3) and the weight sum (1) of each free
    vertex."""
    loose_rows: np.ndarray
    """Rows into the loose sponsors of those bordering the free region."""
    loose_weights: LinearMap
    """(free, bordering loose) weights."""

    @staticmethod
    def solve(rest: np.ndarray, faces: np.ndarray, free: np.ndarray, groups: Sequence[np.ndarray],
              loose: np.ndarray, extra_edges: np.ndarray | None = None) -> RigidGroupBlend:
        rest = np.asarray(rest, dtype=float)
        loose = np.asarray(loose, dtype=np.int64)
        sponsors = np.concatenate([*groups, loose]).astype(np.int64)
        if len(np.unique(sponsors)) != len(sponsors):
            raise ValueError("a sponsor is in two groups (or a group and the loose set)")
        bordering = _bordering(faces, free, sponsors, extra_edges)
        loose_bordering = np.intersect1d(loose, bordering)
        columns = []
        for group in groups:
            member = np.isin(sponsors, group).astype(float)[:, None]
            columns.append(np.hstack([member * rest[sponsors], member]))
        is_loose = np.isin(sponsors, loose_bordering)
        loose_columns = np.zeros((len(sponsors), len(loose_bordering)))
        loose_columns[np.flatnonzero(is_loose), np.searchsorted(loose_bordering, sponsors[is_loose])] = 1.0
        values = np.hstack(columns + [loose_columns])
        solved = harmonic_solve(rest, faces, free, sponsors, values, extra_edges)
        loose_position = {int(v): k for k, v in enumerate(loose)}
        loose_rows = np.array([loose_position[int(v)] for v in loose_bordering], dtype=np.int64)
        return RigidGroupBlend(LinearMap.of(solved[:, :4 * len(groups)]), loose_rows,
                               LinearMap.of(solved[:, 4 * len(groups):]))

    def motion(self, poses: Sequence[RigidPose], loose_motion: np.ndarray) -> np.ndarray:
        """(free, 3) motion given each group's pose (in the order solved) and the loose sponsors' motion."""
        groups = self.moments.shape[1] // 4
        if len(poses) != groups:
            raise ValueError(f"poses: expected {groups}, got {len(poses)}")
        affine = np.empty((3, groups, 4))
        affine[:, :, :3] = (np.stack([pose.rotation for pose in poses]) - np.eye(3)).transpose(1, 0, 2)
        affine[:, :, 3] = np.stack([pose.translation for pose in poses]).T
        out = self.moments(affine.reshape(3, -1).T)
        if len(self.loose_rows):
            out = out + self.loose_weights(loose_motion[self.loose_rows])
        return out

    def group_weight(self, group: int) -> np.ndarray:
        """(free,) each free vertex's weight on one group (in the order solved): the harmonic field that is 1
        on that group's sponsors and 0 on every other sponsor."""
        groups = self.moments.shape[1] // 4
        if not 0 <= group < groups:
            raise ValueError(f"group: expected 0..{groups - 1}, got {group}")
        return self.moments.toarray()[:, 4 * group + 3]
