"""Fitting a soft organ's triangulation to the motion it makes.

Where a lung's faces meet, each carried by its own surface (the costal face by the chest wall, the base by
the dome, the face on the heart by the heart), the triangles across the seam are sheared as those surfaces
part, and the blend between them is squeezed where the heart rises against a sinking chest wall. A
triangle whose diagonal runs across that shear turns over, though the four corners of its quad, split by
the other diagonal, stay on their side of the surface. The carriers' motion is known only once the thorax
is built, so the thorax poses itself at the states it breathes through and flips, best first, the edges
whose flips leave fewer triangles turned over across all of those poses. Flips never cross a region
border (a lobe's fissure) and never make a sliver or a reversed triangle at rest; a flip keeps the mesh
closed and its vertex count, so everything bound to the vertices is unchanged.
"""

from __future__ import annotations

import hashlib
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix

from .geometry.cache import add_sources, cache_directory, write_atomically
from .geometry.meshing import vertex_normals

__all__ = ["EdgeFlip", "apply_flips", "cached_fit", "facing", "fit_flips", "fit_key", "mesh_key", "read_shipped_flips",
           "store_fit", "turned_over", "write_shipped_flips"]

#: A flip may not make a triangle thinner than this (area over the longest edge squared; 0.43 is
#: equilateral), so the fitted mesh shades as smoothly at rest as the generated one.
MIN_REST_SHAPE = 0.05


@dataclass(frozen=True)
class EdgeFlip:
    """Replace the edge ``(a, b)`` shared by two triangles with the edge ``(c, d)`` across their quad."""

    a: int
    b: int
    c: int
    d: int


def turned_over(rest: np.ndarray, poses: np.ndarray, faces: np.ndarray,
                which: np.ndarray | None = None) -> np.ndarray:
    """(K, len(which)) true where face ``which[j]`` is turned over in pose k: a fold, not a bend.

    A face's rest normal is carried by the best rotation (Kabsch) of the edges around its corners; the face
    is turned over when its normal in the pose points against that. A bending surface turns its normals with
    its neighbourhood and passes; a fold turns a strip of triangles against the surface beside it.
    ``poses`` is (K, N, 3) or (N, 3); ``which`` defaults to every face."""
    return facing(rest, poses, faces, which) <= 0.0


def facing(rest: np.ndarray, poses: np.ndarray, faces: np.ndarray,
           which: np.ndarray | None = None) -> np.ndarray:
    """The cosine between each face's normal in each pose and its carried rest normal (see
    :func:`turned_over`, which is this at most 0); shaped like :func:`turned_over`'s answer."""
    rest = np.asarray(rest, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    poses = np.asarray(poses, dtype=float)
    single = poses.ndim == 2
    if single:
        poses = poses[None]
    if rest.ndim != 2 or rest.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"rest and faces: expected (N, 3) and (F, 3), got {rest.shape} and {faces.shape}")
    if poses.shape[1:] != rest.shape:
        raise ValueError(f"poses: expected (K, {len(rest)}, 3) like rest, got {poses.shape}")
    which = np.arange(len(faces)) if which is None else np.asarray(which, dtype=np.int64)
    corners = np.unique(faces[which])
    out = _facing(rest, poses, faces, which, faces[np.isin(faces, corners).any(axis=1)])
    return out[0] if single else out


def _facing(rest, poses, faces, which, around) -> np.ndarray:
    """:func:`facing` for faces ``which``, given ``around``: at least every face on their corners."""
    chosen = faces[which]
    corners, local = np.unique(chosen, return_inverse=True)
    local = local.reshape(chosen.shape)
    edges = np.vstack([around[:, [0, 1]], around[:, [1, 2]], around[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    both = np.vstack([edges, edges[:, ::-1]])
    both = both[np.isin(both[:, 0], corners)]
    owner = np.searchsorted(corners, both[:, 0])
    # Each corner's covariance, summed over its edges: one sparse product for every pose at once.
    d_rest = rest[both[:, 1]] - rest[both[:, 0]]
    d_now = poses[:, both[:, 1]] - poses[:, both[:, 0]]
    outer = np.einsum("ei,kej->eikj", d_rest, d_now).reshape(len(both), -1)
    gather = coo_matrix((np.ones(len(both)), (owner, np.arange(len(both)))), shape=(len(corners), len(both)))
    per_corner = (gather.tocsr() @ outer).reshape(len(corners), 3, len(poses), 3).transpose(2, 0, 1, 3)
    covariance = per_corner[:, local].sum(axis=2)
    u, _, vt = np.linalg.svd(covariance)
    reflection = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= reflection[..., None]
    rotation = np.swapaxes(u @ vt, -1, -2)
    tri = rest[chosen]
    rest_normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    now = poses[:, chosen]
    now_normal = np.cross(now[:, :, 1] - now[:, :, 0], now[:, :, 2] - now[:, :, 0])
    carried = np.einsum("kfij,fj->kfi", rotation, rest_normal)
    lengths = np.linalg.norm(carried, axis=-1) * np.linalg.norm(now_normal, axis=-1)
    # A face shrunk to nothing has no normal: cosine 0, turned over, as the plain dot product said.
    return np.einsum("kfi,kfi->kf", carried, now_normal) / np.where(lengths > 0.0, lengths, np.inf)


def apply_flips(faces: np.ndarray, flips) -> np.ndarray:
    """``faces`` with each flip made in turn; a flip whose edge or quad is not there is an error."""
    faces = np.array(faces, dtype=np.int64)
    incident = _incident(faces, faces.max(initial=-1) + 1)
    for flip in flips:
        found = _quad(faces, incident, flip.a, flip.b)
        if found is None or found[2:] != (flip.c, flip.d):
            raise ValueError(f"flip {flip}: the mesh has no edge ({flip.a}, {flip.b}) between triangles "
                             f"with corners {flip.c} and {flip.d}")
        _flip(faces, incident, *found)
    return faces


def fit_flips(rest: np.ndarray, faces: np.ndarray, poses: np.ndarray, regions: np.ndarray | None = None,
              over: np.ndarray | None = None, max_flips: int = 200) -> tuple[np.ndarray, list[EdgeFlip], int, int]:
    """Greedy edge flips that turn fewer triangles over across ``poses`` (K, N, 3).

    Each pass looks at the edges of the turned-over faces and of the faces around them and makes every flip
    that removes turned-over (pose, face) pairs, judged on the faces on the flip's corners in every pose;
    it stops when a pass makes none. ``over`` is :func:`turned_over` for these faces and poses, if known.
    Returns the new faces, the flips in order, and the turned-over count before and after."""
    rest = np.asarray(rest, dtype=float)
    faces = np.array(faces, dtype=np.int64)
    poses = np.asarray(poses, dtype=float)
    regions = np.zeros(len(faces), dtype=np.int64) if regions is None else np.asarray(regions)
    if len(regions) != len(faces):
        raise ValueError(f"regions: expected one per face ({len(faces)}), got {len(regions)}")
    normals = vertex_normals(rest, faces)
    incident = _incident(faces, len(rest))
    over = turned_over(rest, poses, faces) if over is None else np.array(over, dtype=bool)
    if over.shape != (len(poses), len(faces)):
        raise ValueError(f"over: expected shape {(len(poses), len(faces))}, got {over.shape}")
    before = int(over.sum())
    flips: list[EdgeFlip] = []
    while over.any() and len(flips) < max_flips:
        folded = np.flatnonzero(over.any(axis=0))
        around = np.unique(np.concatenate([incident[v] for v in np.unique(faces[folded])]))
        edges = {tuple(sorted((int(faces[f, k]), int(faces[f, (k + 1) % 3])))) for f in around for k in range(3)}
        gains = []
        for a, b in sorted(edges):
            quad = _quad(faces, incident, a, b)
            if quad is None or not _acceptable(rest, faces, incident, normals, regions, quad):
                continue
            # A flip changes the edges at its four corners, so only the faces on those corners can turn.
            touched = np.unique(np.concatenate([incident[v] for v in quad]))
            now = _facing(rest, poses, *_trial(faces, incident, quad, touched)) <= 0.0
            gain = int(over[:, touched].sum() - now.sum())
            if gain > 0:
                gains.append((-gain, quad, touched))
        # The best flips first, each only where no better one changed the faces it judged.
        changed = np.zeros(len(faces), dtype=bool)
        made = 0
        for _, quad, touched in sorted(gains):
            if changed[touched].any() or len(flips) >= max_flips:
                continue
            _flip(faces, incident, *quad)
            over[:, touched] = _facing(rest, poses, faces, touched, _around(faces, incident, touched)) <= 0.0
            changed[np.unique(np.concatenate([incident[u] for u in np.unique(faces[touched])]))] = True
            flips.append(EdgeFlip(*map(int, quad)))
            made += 1
        if not made:
            break
    return faces, flips, before, int(over.sum())


def _trial(faces, incident, quad, touched):
    """The faces with ``quad`` flipped, the ``touched`` faces, and every face on their corners after the
    flip (the arguments of :func:`_facing` after ``rest`` and ``poses``)."""
    trial = faces.copy()
    moved = {v: list(incident[v]) for v in quad}
    _flip(trial, moved, *quad)
    ring = np.unique(np.concatenate([moved[u] if u in moved else incident[u] for u in np.unique(trial[touched])]))
    return trial, touched, trial[ring]


def _around(faces, incident, touched) -> np.ndarray:
    """Every face on the corners of the ``touched`` faces."""
    return faces[np.unique(np.concatenate([incident[u] for u in np.unique(faces[touched])]))]


def _incident(faces: np.ndarray, n_vertices: int) -> list[list[int]]:
    incident: list[list[int]] = [[] for _ in range(n_vertices)]
    for index, face in enumerate(faces.tolist()):
        for vertex in face:
            incident[vertex].append(index)
    return incident


def _quad(faces, incident, a: int, b: int):
    """(a, b, c, d) for the edge a->b of one face (a, b, c) and b->a of another (b, a, d), or None."""
    a, b = int(a), int(b)
    sharing = [f for f in incident[a] if b in faces[f]]
    if len(sharing) != 2:
        return None
    c = d = None
    for f in sharing:
        row = faces[f].tolist()
        i = row.index(a)
        if row[(i + 1) % 3] == b:
            c = row[(i + 2) % 3]
        elif row[(i + 2) % 3] == b:
            d = row[(i + 1) % 3]
    if c is None or d is None:  # both faces turn the same way along the edge: not a consistent quad
        return None
    if any(d in faces[f] for f in incident[c]):  # the new edge exists already: a flip would pinch the mesh
        return None
    return a, b, c, d


def _flip(faces, incident, a, b, c, d) -> None:
    """Turn the triangles (a, b, c) and (b, a, d) into (a, d, c) and (d, b, c), in place; ``incident``
    (lists of face indices per vertex, or a mapping holding at least a, b, c and d) follows."""
    first = next(f for f in incident[a] if _is(faces[f], (a, b, c)))
    second = next(f for f in incident[a] if _is(faces[f], (b, a, d)))
    faces[first] = (a, d, c)
    faces[second] = (d, b, c)
    incident[a].remove(second)
    incident[b].remove(first)
    incident[c].append(second)
    incident[d].append(first)


def _is(face, corners) -> bool:
    """Whether ``face`` is the triangle ``corners`` in the same turning order."""
    row = list(face)
    if corners[0] not in row:
        return False
    i = row.index(corners[0])
    return row[(i + 1) % 3] == corners[1] and row[(i + 2) % 3] == corners[2]


def _acceptable(rest, faces, incident, normals, regions, quad) -> bool:
    """A flip keeps one region's triangles together and leaves no reversed or sliver triangle at rest."""
    a, b, c, d = quad
    pair = [f for f in incident[a] if b in faces[f]]
    if regions[pair[0]] != regions[pair[1]]:
        return False
    for triangle in ((a, d, c), (d, b, c)):
        corners = rest[list(triangle)]
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        if normal @ normals[list(triangle)].sum(axis=0) <= 0:
            return False
        longest = max(np.sum((corners[k] - corners[(k + 1) % 3]) ** 2) for k in range(3))
        if 0.5 * np.linalg.norm(normal) / longest < MIN_REST_SHAPE:
            return False
    return True


# ----------------------------------------------------------------------------- the fitted flips, cached

_memory: dict[str, tuple[list[EdgeFlip], dict[str, np.ndarray]]] = {}


def fit_key(arrays, context: str) -> str:
    """A hash of everything a fit depends on: the organs' rest meshes (``arrays``), the materials and
    settings (``context``) and the source of the modules that move the tissue."""
    digest = hashlib.sha256(f"{context} numpy {np.__version__}".encode())
    root = Path(__file__).resolve().parent
    add_sources(digest, sorted(root.glob("*.py")) + sorted(root.glob("geometry/*.py"))
                + sorted(root.parent.glob("chainmail/*.py")))
    return _with_arrays(digest, arrays)


def mesh_key(arrays, context: str) -> str:
    """A hash of the rest meshes (``arrays``) and the settings (``context``) a fit was made for, but not of the
    code that moves them: the flips a file ships (:func:`read_shipped_flips`) stay valid, and stay the same
    on every machine, while the motion is tuned. (Refitted after every such change, the greedy fit turned out
    a new set of flips each time, and each set left other triangles turned over.)"""
    return _with_arrays(hashlib.sha256(context.encode()), arrays)


def _with_arrays(digest, arrays) -> str:
    for array in arrays:
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype} {array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()[:20]


_SHIPPED_HEADER = "mesh"


def read_shipped_flips(path: Path, key: str) -> list[EdgeFlip] | None:
    """The flips in the text file ``path`` (:func:`write_shipped_flips`) if it was written for ``key``
    (:func:`mesh_key`); None if it was written for other meshes. A file that is there but unreadable is an
    error naming it and the line."""
    path = Path(path)
    if not path.exists():
        return None
    lines = [line.split("#", 1)[0].strip() for line in path.read_text(encoding="utf-8").splitlines()]
    numbered = [(n, line) for n, line in enumerate(lines, start=1) if line]
    header = numbered[0][1].split() if numbered else []
    if len(header) != 2 or header[0] != _SHIPPED_HEADER:
        raise ValueError(f"{path}: expected a first line '{_SHIPPED_HEADER} <key>' before the flips")
    if header[1] != key:
        return None
    flips = []
    for n, line in numbered[1:]:
        fields = line.split()
        if len(fields) != 4 or not all(field.isdigit() for field in fields):
            raise ValueError(f"{path}, line {n}: expected four vertex ids 'a b c d', got {line!r}")
        flips.append(EdgeFlip(*map(int, fields)))
    return flips


def write_shipped_flips(path: Path, key: str, flips, note: str) -> None:
    """Write ``flips`` for meshes ``key`` to ``path`` as text, after the comment lines of ``note``."""
    comments = "".join(f"# {line}".rstrip() + "\n" for line in note.splitlines())
    rows = "".join(f"{f.a} {f.b} {f.c} {f.d}\n" for f in flips)
    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(f"{comments}{_SHIPPED_HEADER} {key}\n{rows}", encoding="utf-8")
    partial.replace(path)


def cached_fit(key: str) -> tuple[list[EdgeFlip], dict[str, np.ndarray]] | None:
    """The flips fitted for ``key`` earlier in this process or on this machine, and per soft body the faces
    the fit found could still turn over (``anatomy.fold_guard.watched_faces``), or None."""
    if key in _memory:
        flips, watches = _memory[key]
        return list(flips), {name: faces.copy() for name, faces in watches.items()}
    path = _path(key)
    if path is None or not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as stored:
            table = stored["flips"]
            watches = {name[len("watch_"):]: stored[name] for name in stored.files if name.startswith("watch_")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if table.ndim != 2 or table.shape[1] != 4 or any(
            faces.ndim != 1 or not np.issubdtype(faces.dtype, np.integer) for faces in watches.values()):
        return None
    flips = [EdgeFlip(*map(int, row)) for row in table]
    watches = {name: faces.astype(np.int64) for name, faces in watches.items()}
    _memory[key] = (flips, watches)
    return list(flips), {name: faces.copy() for name, faces in watches.items()}


def store_fit(key: str, flips, watches: Mapping[str, np.ndarray]) -> None:
    """Keep ``flips`` and the ``watches`` (per soft body, face ids) for ``key`` in memory and, where the
    geometry cache lives, on disk (a cache that cannot be written only costs the next process the fit)."""
    flips = list(flips)
    watches = {name: np.asarray(faces, dtype=np.int64).copy() for name, faces in watches.items()}
    _memory[key] = (flips, watches)
    path = _path(key)
    if path is None:
        return
    table = np.array([(f.a, f.b, f.c, f.d) for f in flips], dtype=np.int64).reshape(-1, 4)
    arrays = {f"watch_{name}": faces for name, faces in watches.items()}
    write_atomically(path, lambda handle: np.savez(handle, flips=table, **arrays))


def _path(key: str) -> Path | None:
    directory = cache_directory()
    return directory / f"lung-fit-{key}.npz" if directory is not None else None
