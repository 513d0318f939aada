"""External meshes in place of procedural organs, listed in a TOML manifest.

Example (paths are relative to the manifest's folder and may not leave it)::

    [manifest]
    units = "mm"                 # "m", "cm" or "mm"
    axes = "LPS"                 # "RAS", "LPS" (BodyParts3D), "glTF", or a 3x3 matrix
    offset = [0.0, 0.0, -1.36]   # metres, added after the axis change and unit conversion
    attribution = "BodyParts3D, © The Database Center for Life Science, CC BY-SA 2.1 JP"

    [organs.heart]
    file = "heart.obj"           # OBJ, STL, PLY or GLB (read with trimesh)
    attribution = "..."          # optional; appended to the manifest-wide text
    # units, axes, offset may be overridden per organ

A point p of the file becomes ``R_axes @ (p * unit) + offset`` in the RAS frame (metres), then the
whole organ is scaled by ``scale`` about the origin like the procedural thorax. Organs not listed
keep their procedural mesh.

What an external organ keeps of the procedural one: names, codes, colour and tissue always.
Landmarks are kept only where the external surface passes within `LANDMARK_TOLERANCE_M` of them
(a joint centre far from the new bone is meaningless) and dropped otherwise. Vertex sets,
attachments and face regions are re-derived by proximity: each external vertex (face) takes
the memberships of the nearest procedural vertex (face) within `TRANSFER_TOLERANCE_M`; for the
lungs the contact sets (costal, diaphragmatic, mediastinal) are recomputed against the procedural
chest wall, diaphragm and mediastinal organs, the apex from height, the hilum from the airway, and
the lobes from the procedural fissure planes. Attachments of an external organ therefore bind it
to procedural carriers' positions; if a carrier is external too, its vertices may not lie exactly
on the attached surface.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from .ids import ORGAN_IDENTITIES
from .organ import Organ

__all__ = ["ManifestError", "load_geometry", "AXIS_PRESETS", "UNITS", "DEFORMABLE_ORGANS",
           "LANDMARK_TOLERANCE_M", "TRANSFER_TOLERANCE_M"]

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
AXIS_PRESETS = {
    "RAS": np.eye(3),
    # BodyParts3D / DICOM LPS: +x left, +y posterior, +z superior (thorax-data §1).
    "LPS": np.diag([-1.0, -1.0, 1.0]),
    # glTF: +x model's left, +y up, +z forward (anterior).
    "glTF": np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]),
}
DEFORMABLE_ORGANS = ("lung_L", "lung_R", "diaphragm")
"""Organs the simulation deforms; they must be watertight."""

LANDMARK_TOLERANCE_M = 0.015
TRANSFER_TOLERANCE_M = 0.02
_MANIFEST_KEYS = {"units", "axes", "offset", "attribution"}
_ORGAN_KEYS = {"file", "units", "axes", "offset", "attribution", "color"}
_FORMATS = (".obj", ".stl", ".ply", ".glb", ".gltf")


class ManifestError(ValueError):
    """A manifest or one of its meshes is unusable; the message names the file and the key."""


def load_geometry(manifest_path, sex: str = "male", scale: float = 1.0) -> dict[str, Organ]:
    """The procedural thorax with the manifest's meshes in place of the organs it lists.

    Raises:
        ManifestError: unreadable or invalid manifest, unknown key or organ id (with a
            suggestion), bad units or axes, a path outside the manifest's folder, a missing or
            unreadable mesh, non-finite or degenerate geometry, or a deformable organ (lungs,
            diaphragm) that is not watertight.
    """
    from .geometry import build_geometry

    path = Path(manifest_path)
    where = str(path)
    try:
        with open(path, "rb") as handle:
            document = tomllib.load(handle)
    except FileNotFoundError:
        raise ManifestError(f"{where}: manifest file not found") from None
    except tomllib.TOMLDecodeError as error:
        raise ManifestError(f"{where}: not valid TOML ({error})") from None

    unknown = set(document) - {"manifest", "organs"}
    if unknown:
        raise ManifestError(f"{where}: unknown top-level key(s) {sorted(unknown)}; expected 'manifest' and 'organs'")
    defaults = document.get("manifest", {})
    if not isinstance(defaults, dict):
        raise ManifestError(f"{where}: [manifest] must be a table")
    _check_keys(where, "[manifest]", defaults, _MANIFEST_KEYS)
    organs_table = document.get("organs", {})
    if not isinstance(organs_table, dict):
        raise ManifestError(f"{where}: [organs] must be a table of organ ids")

    procedural = build_geometry(sex, scale)
    result = dict(procedural)
    for organ_id, entry in organs_table.items():
        label = f"organs.{organ_id}"
        if organ_id not in ORGAN_IDENTITIES:
            raise ManifestError(f"{where}: [{label}] unknown organ id {organ_id!r}{_suggest(organ_id)}")
        if not isinstance(entry, dict):
            raise ManifestError(f"{where}: [{label}] must be a table with at least 'file'")
        _check_keys(where, f"[{label}]", entry, _ORGAN_KEYS)
        if "file" not in entry:
            raise ManifestError(f"{where}: [{label}] is missing the required key 'file'")
        settings = {**defaults, **{k: v for k, v in entry.items() if k in _MANIFEST_KEYS}}
        mesh_path = _resolve(path, entry["file"], where, label)
        unit = _units(settings.get("units", "m"), where, label)
        rotation = _axes(settings.get("axes", "RAS"), where, label)
        offset = _offset(settings.get("offset", [0.0, 0.0, 0.0]), where, label)
        vertices, faces = _read_mesh(mesh_path, where, label)
        vertices = (vertices * unit) @ rotation.T + offset
        if np.linalg.det(rotation) < 0:
            faces = faces[:, ::-1]  # a mirroring axis change turns the winding inside out
        vertices = vertices * scale
        _check_geometry(vertices, faces, where, label, mesh_path)
        attribution = " ".join(str(t) for t in (defaults.get("attribution", ""), entry.get("attribution", "")) if t)
        color = entry.get("color")
        result[organ_id] = _external_organ(procedural, organ_id, vertices, faces, attribution, color, where, label,
                                           sex, scale)
    return result


def _suggest(organ_id: str) -> str:
    """'; did you mean ...?' for a mistyped organ id (side words map to the ids' L/R)."""
    normalised = organ_id.lower().replace("left", "L").replace("right", "R")
    for candidate in ORGAN_IDENTITIES:
        if candidate.lower() == normalised.lower() or candidate == normalised:
            return f"; did you mean {candidate!r}?"
    close = difflib.get_close_matches(organ_id, list(ORGAN_IDENTITIES), n=3)
    if not close:
        return ""
    return "; did you mean " + " or ".join(repr(c) for c in close) + "?"


def _check_keys(where: str, label: str, table: dict, allowed: set[str]) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, sorted(allowed), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ManifestError(f"{where}: {label} unknown key {key!r}; expected one of {sorted(allowed)}{hint}")


def _resolve(manifest: Path, name, where: str, label: str) -> Path:
    if not isinstance(name, str) or not name:
        raise ManifestError(f"{where}: [{label}] 'file' must be a non-empty relative path string")
    folder = manifest.resolve().parent
    candidate = Path(name)
    if candidate.is_absolute() or ".." in candidate.parts:
        raise ManifestError(f"{where}: [{label}] file {name!r} must be a path inside the manifest's folder "
                            f"(no absolute paths or '..')")
    try:
        # A NUL byte, an over-long name or a symlink loop fails inside the OS calls; the user must
        # still learn which file of which organ it was.
        resolved = (folder / candidate).resolve()
        inside = folder in resolved.parents
        exists = inside and resolved.is_file()
    except (OSError, ValueError, RuntimeError) as error:
        reason = getattr(error, "strerror", None) or error
        raise ManifestError(f"{where}: [{label}] file {name!r} is not a usable path: {reason}") from None
    if not inside:
        raise ManifestError(f"{where}: [{label}] file {name!r} resolves outside the manifest's folder")
    if resolved.suffix.lower() not in _FORMATS:
        raise ManifestError(f"{where}: [{label}] file {name!r} has an unsupported format; expected one of {_FORMATS}")
    if not exists:
        raise ManifestError(f"{where}: [{label}] mesh file not found: {resolved}")
    return resolved


def _units(value, where: str, label: str) -> float:
    if value not in UNITS:
        raise ManifestError(f"{where}: [{label}] units={value!r}; expected one of {sorted(UNITS)}")
    return UNITS[value]


def _axes(value, where: str, label: str) -> np.ndarray:
    if isinstance(value, str):
        if value not in AXIS_PRESETS:
            raise ManifestError(f"{where}: [{label}] axes={value!r}; expected one of {sorted(AXIS_PRESETS)} "
                                f"or a 3x3 matrix")
        return AXIS_PRESETS[value]
    try:
        matrix = np.array(value, dtype=float)
    except (TypeError, ValueError):
        matrix = None
    if matrix is None or matrix.shape != (3, 3) or not np.isfinite(matrix).all():
        raise ManifestError(f"{where}: [{label}] axes must be a preset name or a 3x3 matrix of finite numbers")
    if abs(np.linalg.det(matrix)) < 1e-9:
        raise ManifestError(f"{where}: [{label}] axes matrix is singular")
    return matrix


def _offset(value, where: str, label: str) -> np.ndarray:
    try:
        offset = np.array(value, dtype=float)
    except (TypeError, ValueError):
        offset = None
    if offset is None or offset.shape != (3,) or not np.isfinite(offset).all():
        raise ManifestError(f"{where}: [{label}] offset must be three finite numbers (metres)")
    return offset


def _read_mesh(path: Path, where: str, label: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        # Unprocessed first, so that non-finite or unreferenced vertices are seen, not dropped.
        raw = trimesh.load(path, force="mesh", process=False)
    except Exception as error:  # trimesh raises many types for malformed files
        raise ManifestError(f"{where}: [{label}] cannot read mesh {path.name}: {error}") from None
    vertices = np.asarray(getattr(raw, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(raw, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if not np.isfinite(vertices).all():
        raise ManifestError(f"{where}: [{label}] mesh {path.name} has non-finite vertex coordinates")
    if len(faces) == 0:
        raise ManifestError(f"{where}: [{label}] mesh {path.name} is degenerate: it has no faces")
    # Merge duplicated vertices (STL stores a triangle soup) so that closure can be checked.
    merged = trimesh.Trimesh(vertices, faces, process=True)
    return np.asarray(merged.vertices, dtype=np.float64), np.asarray(merged.faces, dtype=np.int64)


def _check_geometry(vertices: np.ndarray, faces: np.ndarray, where: str, label: str, path: Path) -> None:
    name = path.name
    if not np.isfinite(vertices).all():
        raise ManifestError(f"{where}: [{label}] mesh {name} has non-finite vertex coordinates")
    if len(faces) == 0:
        raise ManifestError(f"{where}: [{label}] mesh {name} is degenerate: it has no faces")
    if len(vertices) < 4:
        raise ManifestError(f"{where}: [{label}] mesh {name} is degenerate: {len(vertices)} vertices, need at least 4")
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    if not area > 0.0:
        raise ManifestError(f"{where}: [{label}] mesh {name} is degenerate: zero surface area")


def _external_organ(procedural: dict[str, Organ], organ_id: str, vertices: np.ndarray, faces: np.ndarray,
                    attribution: str, color, where: str, label: str, sex: str, scale: float) -> Organ:
    from .geometry.meshing import check_mesh

    base = procedural[organ_id]
    report = check_mesh(vertices, faces)
    closed = report.closed
    if organ_id in DEFORMABLE_ORGANS and not closed:
        raise ManifestError(
            f"{where}: [{label}] {organ_id} is deformed by the simulation and must be watertight with outward "
            f"normals; got {report.boundary_edges} boundary edges, {report.non_manifold_edges} non-manifold "
            f"edges, {report.misoriented_edges} inconsistently wound edges, volume {report.signed_volume:.3g} m³"
        )
    if color is not None:
        if not (isinstance(color, list) and len(color) == 3 and all(isinstance(c, int) and 0 <= c <= 255 for c in color)):
            raise ManifestError(f"{where}: [{label}] color must be three integers 0..255")
        color = tuple(color)
    else:
        color = base.color
    transfer = _Transfer(base, vertices, faces, scale)
    if organ_id.startswith("lung_"):
        from .geometry.relabel import lung_labels

        vertex_sets, face_regions = lung_labels(organ_id, vertices, faces, procedural, sex, scale)
        region_names = base.face_region_names
    else:
        vertex_sets = transfer.vertex_sets(base.vertex_sets)
        face_regions = transfer.face_regions(base.face_regions)
        region_names = base.face_region_names if face_regions is not None else ()
    return replace(
        base,
        vertices=vertices,
        faces=faces.astype(np.int32),
        closed=closed,
        landmarks=transfer.landmarks(base.landmarks),
        vertex_sets=vertex_sets,
        attachments=transfer.vertex_sets(base.attachments),
        face_regions=face_regions,
        face_region_names=region_names,
        attribution=attribution,
        color=color,
    )


class _Transfer:
    """Carries labels from a procedural organ to an external mesh of the same organ by proximity."""

    def __init__(self, base: Organ, vertices: np.ndarray, faces: np.ndarray, scale: float):
        from .geometry.spatial import TriangleIndex

        self.base, self.vertices, self.faces = base, vertices, faces
        self.tolerance = TRANSFER_TOLERANCE_M * scale
        self.landmark_tolerance = LANDMARK_TOLERANCE_M * scale
        self.external = TriangleIndex(vertices, faces, cell=max(self.tolerance, 1e-4))
        nearest, _ = _nearest_points(base.vertices, vertices, self.tolerance)
        self.nearest_vertex = nearest                     # external vertex -> procedural vertex or -1
        centres = base.vertices[base.faces].mean(axis=1)
        self.nearest_face, _ = _nearest_points(centres, vertices[faces].mean(axis=1), self.tolerance)

    def landmarks(self, marks) -> dict[str, np.ndarray]:
        kept = {}
        for key, point in marks.items():
            distance, _, face = self.external.closest(point[None], self.landmark_tolerance)
            if face[0] >= 0:
                kept[key] = point
        return kept

    def vertex_sets(self, sets) -> dict[str, np.ndarray]:
        out = {}
        for key, members in sets.items():
            flag = np.zeros(len(self.base.vertices), dtype=bool)
            flag[members] = True
            mapped = np.nonzero((self.nearest_vertex >= 0) & flag[np.maximum(self.nearest_vertex, 0)])[0]
            if len(mapped):
                out[key] = mapped
        return out

    def face_regions(self, regions):
        if regions is None:
            return None
        found = self.nearest_face >= 0
        if not found.all():
            # Faces far from every procedural face take their region from the nearest one anyway;
            # a region per face is part of the contract.
            self.nearest_face, _ = _nearest_points(self.base.vertices[self.base.faces].mean(axis=1),
                                                   self.vertices[self.faces].mean(axis=1), math.inf)
        return np.asarray(regions)[self.nearest_face]


def _nearest_points(reference: np.ndarray, query: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """For each query point, the index of the nearest reference point within tolerance (or -1)."""
    reference = np.asarray(reference, dtype=np.float64)
    best = np.full(len(query), -1, dtype=np.int64)
    best_d = np.full(len(query), np.inf)
    step = 256
    for start in range(0, len(query), step):
        chunk = query[start:start + step]
        d2 = ((chunk[:, None, :] - reference[None, :, :]) ** 2).sum(axis=2)
        index = np.argmin(d2, axis=1)
        distance = np.sqrt(d2[np.arange(len(chunk)), index])
        ok = distance <= tolerance
        best[start:start + step] = np.where(ok, index, -1)
        best_d[start:start + step] = distance
    return best, best_d
