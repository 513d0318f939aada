"""The touchable surfaces: every organ's triangles in one set, with a grid, re-posed each visual frame.

The force loop renders against a concatenation of organ meshes: vertices (N, 3) float64, faces (F, 3)
int32, and per face its organ index, tissue index (into ``anatomy.ids.TISSUES``) and whether it is
two-sided (open sheets such as the intercostals have no inside, so they stop the proxy from either
side). The simulation moves the organs at 60 Hz; :meth:`SurfaceSet.update` writes the new positions.

What the integrator passes to ``update`` are the organs *without the stylus's own dent*: a proxy
rendered against the dented surface would see the surface flee the tip and the force vanish.

Two buffers, so the 1 kHz loop always reads a consistent snapshot while the next is written:

* The writer fills the buffer the loop is not using, then publishes it (``sync[ACTIVE]``) and bumps
  ``sync[SEQ]``.
* The loop picks the active buffer at the start of each tick and, when a tick is over, writes which
  buffer it used to ``sync[DONE]``. On the tick after a swap it still reads the previous buffer too (to
  carry the proxy with the surface), so the writer, before overwriting that buffer on its next update,
  waits until ``sync[DONE]`` shows a whole tick on the new one. At 60 Hz updates that wait has always
  finished 15 ms earlier; the loop itself never waits and never takes a lock.

Each organ has its own grid, refit rather than rebuilt while it can be: faces are binned with their
boxes grown by a margin, so a binning stays valid until one of the organ's vertices has moved farther
than the margin from where it was binned. Then that organ alone is re-binned (the lungs and diaphragm
every few frames of quiet breathing, the spine never), into the second of its two grid slots, the one
the loop is not reading.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numba as nb
import numpy as np

from anatomy.ids import TISSUES

from .grid import CELLS_TOO_FEW, GRID_INT, GRID_REAL, bin_faces, first_hit
from .shared import ArrayBlock, BlockSpec

__all__ = [
    "SYNC_ACTIVE",
    "SYNC_ATTACHED",
    "SYNC_DONE",
    "SYNC_SEQ",
    "SurfaceSet",
    "TouchableMesh",
    "positions_from_frame",
    "rotation_from_wxyz",
]

SYNC_ACTIVE, SYNC_SEQ, SYNC_DONE, SYNC_ATTACHED = 0, 1, 2, 3
_SYNC_SIZE = 8

#: Grid cell edge, metres: two of the thorax's mean 3 mm edges, so a 1 ms step of the tip touches one to
#: eight cells of about fifteen faces each, and a rebuild bins each face into few cells.
DEFAULT_CELL_M = 0.006
#: How far vertices may move before the grid is rebuilt, metres.
DEFAULT_MARGIN_M = 0.002
#: How long an update waits for the loop to finish its tick on the previous snapshot before giving up.
READER_WAIT_S = 0.1


@dataclass(frozen=True, eq=False)
class TouchableMesh:
    """A mesh that is not an ``anatomy.Organ`` (tests, tools): anything with these four fields works."""

    vertices: np.ndarray
    """(N, 3) float, metres."""
    faces: np.ndarray
    """(F, 3) int, counter-clockwise seen from outside."""
    tissue: str
    """One of ``anatomy.ids.TISSUES``."""
    closed: bool = True
    """False for an open sheet (touchable from both sides)."""


@nb.njit(nogil=True, cache=True)
def _organ_displacements(now, binned, ranges):
    """Per organ, the farthest any of its vertices is from where it was binned."""
    out = np.zeros(ranges.shape[0])
    for organ in range(ranges.shape[0]):
        worst = 0.0
        for i in range(ranges[organ, 2], ranges[organ, 3]):
            d = (now[i, 0] - binned[i, 0]) ** 2 + (now[i, 1] - binned[i, 1]) ** 2 + (now[i, 2] - binned[i, 2]) ** 2
            worst = max(worst, d)
        out[organ] = math.sqrt(worst)
    return out


def _checked_point(value, name: str) -> tuple[float, float, float]:
    point = np.asarray(value, dtype=np.float64)
    if point.shape != (3,) or not np.isfinite(point).all():
        raise ValueError(f"{name} must be a finite point of shape (3,); got shape {point.shape}")
    return float(point[0]), float(point[1]), float(point[2])


def _checked_mesh(organ_id: str, mesh) -> tuple[np.ndarray, np.ndarray, int, bool]:
    where = f"meshes[{organ_id!r}]"
    try:
        vertices, faces, tissue = mesh.vertices, mesh.faces, mesh.tissue
    except AttributeError:
        raise ValueError(f"{where} must have .vertices, .faces and .tissue (an Organ or a TouchableMesh)") from None
    vertices = np.asarray(vertices)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] == 0:
        raise ValueError(f"{where}.vertices must have shape (N, 3) with N > 0; shape is {vertices.shape}")
    if not np.issubdtype(vertices.dtype, np.floating) or not np.isfinite(vertices).all():
        raise ValueError(f"{where}.vertices must be finite floats; dtype is {vertices.dtype}")
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"{where}.faces must be an integer array of shape (F, 3) with F > 0; "
                         f"shape is {faces.shape}, dtype {faces.dtype}")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise ValueError(f"{where}.faces index outside 0..{vertices.shape[0] - 1}")
    if tissue not in TISSUES:
        raise ValueError(f"{where}.tissue {tissue!r} is not one of {TISSUES}")
    return vertices.astype(np.float64), faces.astype(np.int32), TISSUES.index(tissue), bool(getattr(mesh, "closed", True))


class SurfaceSet:
    """Every touchable organ's current surface, double-buffered for the force loop (module docstring).

    Args:
        meshes: organ id -> ``anatomy.Organ`` (or :class:`TouchableMesh`) at its starting pose.
        shared: keep the arrays in shared memory, as a force loop in its own process needs.
        cell_m, margin_m: grid cell edge and refit margin, metres.
    """

    def __init__(self, meshes: Mapping[str, object], *, shared: bool = False, cell_m: float = DEFAULT_CELL_M,
                 margin_m: float = DEFAULT_MARGIN_M) -> None:
        if not meshes:
            raise ValueError("meshes is empty: give at least one organ")
        for name, value in (("cell_m", cell_m), ("margin_m", margin_m)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if cell_m <= 0:
            raise ValueError(f"cell_m must be > 0, got {cell_m!r}")
        self.organ_ids: tuple[str, ...] = tuple(meshes)
        self.organ_index = {organ_id: i for i, organ_id in enumerate(self.organ_ids)}
        parts = [_checked_mesh(organ_id, mesh) for organ_id, mesh in meshes.items()]
        self.organ_tissue = tuple(TISSUES[tissue] for _, _, tissue, _ in parts)
        self._slices: dict[str, slice] = {}
        vertex_start = 0
        faces, face_organ, face_tissue, two_sided, rest = [], [], [], [], []
        for organ, (organ_id, (vertices, organ_faces, tissue, closed)) in enumerate(zip(self.organ_ids, parts)):
            self._slices[organ_id] = slice(vertex_start, vertex_start + vertices.shape[0])
            faces.append(organ_faces + vertex_start)
            face_organ.append(np.full(organ_faces.shape[0], organ, dtype=np.int32))
            face_tissue.append(np.full(organ_faces.shape[0], tissue, dtype=np.int32))
            two_sided.append(np.full(organ_faces.shape[0], 0 if closed else 1, dtype=np.uint8))
            rest.append(vertices)
            vertex_start += vertices.shape[0]
        rest_vertices = np.concatenate(rest)
        all_faces = np.concatenate(faces)
        self.n_vertices = rest_vertices.shape[0]
        self.n_faces = all_faces.shape[0]
        self.cell_m = float(cell_m)
        self.margin_m = float(margin_m)
        n_organs = len(self.organ_ids)
        face_ends = np.cumsum([f.shape[0] for f in faces])
        # Per organ: face range, vertex range (the kernels bin a range, the writer checks one).
        self._ranges = np.array([(end - f.shape[0], end, self._slices[o].start, self._slices[o].stop)
                                 for o, f, end in zip(self.organ_ids, faces, face_ends)], dtype=np.int64)
        capacity = np.array([self._capacity(rest_vertices, all_faces, r) for r in self._ranges], dtype=np.int64)
        self._cell_capacity, self._item_capacity = capacity[:, 0], capacity[:, 1]
        cell_base = np.zeros((n_organs, 2), dtype=np.int64)
        item_base = np.zeros((n_organs, 2), dtype=np.int64)
        cell_base.flat[:] = np.concatenate(([0], np.cumsum(np.repeat(self._cell_capacity + 1, 2))[:-1]))
        item_base.flat[:] = np.concatenate(([0], np.cumsum(np.repeat(self._item_capacity, 2))[:-1]))
        layout = {
            "faces": ((self.n_faces, 3), np.int32),
            "face_organ": ((self.n_faces,), np.int32),
            "face_tissue": ((self.n_faces,), np.int32),
            "two_sided": ((self.n_faces,), np.uint8),
            "vertices": ((2, self.n_vertices, 3), np.float64),
            "grid_of": ((2, n_organs), np.int64),
            "cell_pool": ((int(2 * (self._cell_capacity + 1).sum()),), np.int32),
            "item_pool": ((int(2 * self._item_capacity.sum()),), np.int32),
            "cell_base": ((n_organs, 2), np.int64),
            "item_base": ((n_organs, 2), np.int64),
            "grid_real": ((n_organs, 2, GRID_REAL), np.float64),
            "grid_int": ((n_organs, 2, GRID_INT), np.int64),
            "sync": ((_SYNC_SIZE,), np.int64),
        }
        self._block = ArrayBlock(layout, shared=shared)
        a = self._block.arrays
        a["faces"][:] = all_faces
        a["face_organ"][:] = np.concatenate(face_organ)
        a["face_tissue"][:] = np.concatenate(face_tissue)
        a["two_sided"][:] = np.concatenate(two_sided)
        a["vertices"][0] = rest_vertices
        a["vertices"][1] = rest_vertices
        a["cell_base"][:] = cell_base
        a["item_base"][:] = item_base
        self._binned_at = rest_vertices.copy()
        for organ in range(n_organs):
            self._bin(organ, 0, rest_vertices)
        a["grid_of"][:] = 0
        a["sync"][SYNC_DONE] = -1
        a["sync"][SYNC_SEQ] = 1
        self._write_lock = threading.Lock()
        self.updates = 0
        self.rebuilds = n_organs
        self.skipped = 0

    def _capacity(self, vertices: np.ndarray, faces: np.ndarray, ranges: np.ndarray) -> tuple[int, int]:
        """Cells and item slots for one organ's grid: its rest pose's needs, with room to move."""
        face_start, face_end, vertex_start, vertex_end = (int(r) for r in ranges)
        own = vertices[vertex_start:vertex_end]
        span = own.max(axis=0) - own.min(axis=0) + 2 * self.margin_m
        # Breathing (and the display exaggeration) may grow the bounds; a third per axis, plus cells.
        cells = int(np.prod(np.floor(span * 1.34 / self.cell_m).astype(np.int64) + 3))
        trial_int = np.zeros(GRID_INT, dtype=np.int64)
        trial_start = np.zeros(int(np.prod(np.floor(span / self.cell_m).astype(np.int64) + 3)) + 1, dtype=np.int32)
        counted = bin_faces(vertices, faces, face_start, face_end, vertex_start, vertex_end, self.cell_m,
                            self.margin_m, trial_start, np.zeros(0, dtype=np.int32), np.zeros(GRID_REAL), trial_int)
        if counted == CELLS_TOO_FEW:
            raise AssertionError("grid capacity estimate is inconsistent")
        return cells, 2 * int(trial_int[3]) + 256

    def _bin(self, organ: int, slot: int, vertices: np.ndarray) -> None:
        a = self._block.arrays
        face_start, face_end, vertex_start, vertex_end = (int(r) for r in self._ranges[organ])
        cells = a["cell_pool"][a["cell_base"][organ, slot]:][: self._cell_capacity[organ] + 1]
        items = a["item_pool"][a["item_base"][organ, slot]:][: self._item_capacity[organ]]
        cell = self.cell_m
        for _ in range(16):
            result = bin_faces(vertices, a["faces"], face_start, face_end, vertex_start, vertex_end, cell,
                               self.margin_m, cells, items, a["grid_real"][organ, slot], a["grid_int"][organ, slot])
            if result >= 0:
                return
            # The organ spread beyond its capacity (a huge exaggeration): coarser cells need fewer of both.
            cell *= 1.25
        raise RuntimeError(f"cannot bin {self.organ_ids[organ]!r} into its grid's capacity even with {cell:.3g} m cells")

    # --- the writer ----------------------------------------------------------------------------------

    def update(self, positions: Mapping[str, np.ndarray]) -> bool:
        """Publish new vertex positions for some or all organs (the others keep theirs).

        Call from one thread at a time (others wait on a Python lock the loop never touches). Returns
        False, publishing nothing, if an attached loop did not finish its tick on the previous snapshot
        within ``READER_WAIT_S`` (a stalled loop must not see its snapshot overwritten).
        """
        checked = {}
        for organ_id, vertices in positions.items():
            if organ_id not in self._slices:
                raise ValueError(f"update: unknown organ {organ_id!r}; this surface set has {len(self.organ_ids)} "
                                 f"organs, e.g. {self.organ_ids[:3]}")
            span = self._slices[organ_id]
            vertices = np.asarray(vertices)
            expected = (span.stop - span.start, 3)
            if vertices.shape != expected:
                raise ValueError(f"update: positions[{organ_id!r}] must have shape {expected}; shape is {vertices.shape}")
            if not np.isfinite(vertices).all():
                raise ValueError(f"update: positions[{organ_id!r}] has non-finite values")
            checked[organ_id] = vertices
        a = self._block.arrays
        sync = a["sync"]
        with self._write_lock:
            if not self._wait_for_reader():
                self.skipped += 1
                return False
            active = int(sync[SYNC_ACTIVE])
            target = 1 - active
            written = a["vertices"][target]
            if len(checked) < len(self.organ_ids):
                written[:] = a["vertices"][active]
            for organ_id, vertices in checked.items():
                written[self._slices[organ_id]] = vertices
            slots = a["grid_of"][target]
            slots[:] = a["grid_of"][active]
            moved = _organ_displacements(written, self._binned_at, self._ranges)
            for organ in np.flatnonzero(moved > self.margin_m):
                slots[organ] = 1 - slots[organ]
                self._bin(int(organ), int(slots[organ]), written)
                span = slice(int(self._ranges[organ, 2]), int(self._ranges[organ, 3]))
                self._binned_at[span] = written[span]
                self.rebuilds += 1
            sync[SYNC_SEQ] += 1
            sync[SYNC_ACTIVE] = target
            self.updates += 1
        return True

    def _wait_for_reader(self) -> bool:
        sync = self._block.arrays["sync"]
        deadline = time.monotonic() + READER_WAIT_S
        while sync[SYNC_ATTACHED] and sync[SYNC_DONE] != sync[SYNC_ACTIVE]:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.0002)
        return True

    # --- readers -------------------------------------------------------------------------------------

    @property
    def arrays(self) -> dict[str, np.ndarray]:
        """The raw arrays the kernels read (see the layout in ``__init__``)."""
        return self._block.arrays

    @property
    def index(self) -> tuple:
        """The per-organ grids as the query kernels take them (``server.haptics.grid``)."""
        a = self._block.arrays
        return (a["cell_pool"], a["item_pool"], a["cell_base"], a["item_base"], a["grid_real"], a["grid_int"])

    def slots(self, buffer: int | None = None) -> np.ndarray:
        """(O,) which grid slot each organ uses in snapshot ``buffer`` (default: the active one)."""
        a = self._block.arrays
        return a["grid_of"][int(a["sync"][SYNC_ACTIVE]) if buffer is None else buffer]

    @property
    def active_buffer(self) -> int:
        return int(self._block.arrays["sync"][SYNC_ACTIVE])

    @property
    def shared(self) -> bool:
        return self._block.shared

    @property
    def spec(self) -> BlockSpec:
        """What another process needs to attach these arrays (``ArrayBlock.attach``)."""
        return self._block.spec

    @property
    def sequence(self) -> int:
        """Number of snapshots published so far (the rest pose is 1)."""
        return int(self._block.arrays["sync"][SYNC_SEQ])

    def positions(self, organ_id: str) -> np.ndarray:
        """(N, 3) current vertices of an organ, as the loop sees them (a copy)."""
        if organ_id not in self._slices:
            raise ValueError(f"unknown organ {organ_id!r}")
        a = self._block.arrays
        return a["vertices"][int(a["sync"][SYNC_ACTIVE])][self._slices[organ_id]].copy()

    def organ_mask(self, organ_ids) -> np.ndarray:
        """(O,) int64: 1 for the organs named in ``organ_ids``, 0 for the others (ValueError if unknown)."""
        if isinstance(organ_ids, str):
            raise TypeError(f"organ_ids must be a collection of organ ids, not the string {organ_ids!r}")
        mask = np.zeros(len(self.organ_ids), dtype=np.int64)
        for organ_id in organ_ids:
            index = self.organ_index.get(organ_id)
            if index is None:
                raise ValueError(f"unknown organ {organ_id!r}; this surface set has e.g. {self.organ_ids[:3]}")
            mask[index] = 1
        return mask

    def first_hit(self, start, end, organ_ids=None) -> tuple[float, int, str | None]:
        """Where the segment start -> end first enters a surface of the current snapshot (only the organs in
        ``organ_ids``, default all): (t in [0, 1], global face, organ id), or (inf, -1, None). For picking
        with a ray from the browser; closed organs are entered from outside only."""
        p = _checked_point(start, "start")
        q = _checked_point(end, "end")
        a = self._block.arrays
        buffer = int(a["sync"][SYNC_ACTIVE])
        slots = a["grid_of"][buffer].copy()
        if organ_ids is not None:
            slots[self.organ_mask(organ_ids) == 0] = -1
        t, face, _ = first_hit(p, q, a["vertices"][buffer], a["faces"], a["two_sided"], self.index, slots,
                               (-1, -1, -1), 0, 0.0)
        if face < 0:
            return math.inf, -1, None
        return float(t), int(face), self.organ_ids[int(a["face_organ"][face])]

    def organ_faces(self, organ_id: str) -> np.ndarray:
        """Global face indices of an organ."""
        index = self.organ_index.get(organ_id)
        if index is None:
            raise ValueError(f"unknown organ {organ_id!r}")
        return np.flatnonzero(self._block.arrays["face_organ"] == index)

    def close(self) -> None:
        """Free the arrays (and unlink the shared-memory segment); no loop may be using them."""
        self._block.close()


def rotation_from_wxyz(wxyz) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion (w, x, y, z); it need not be normalised."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def positions_from_frame(frame, organs: Mapping[str, object], rigid_ids, organ_ids=None) -> dict[str, np.ndarray]:
    """Organ id -> (N, 3) float64 vertices of a published simulation frame (``server.sim_loop.Frame``):
    rigid organs posed from their rest vertices, deformable ones as sent. Only ``organ_ids`` (default:
    all in the frame) are computed."""
    wanted = set(organs if organ_ids is None else organ_ids)
    out = {}
    for i, organ_id in enumerate(rigid_ids):
        if organ_id in wanted:
            rotation = rotation_from_wxyz(frame.rigid_wxyz[i])
            out[organ_id] = organs[organ_id].vertices @ rotation.T + frame.rigid_position[i]
    for organ_id, vertices in frame.deformed.items():
        if organ_id in wanted:
            out[organ_id] = np.asarray(vertices, dtype=np.float64)
    return out
