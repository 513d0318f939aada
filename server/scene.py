"""The thorax as viser scene nodes: readable paths, anatomical materials, poses and deformation.

:class:`SceneModel` precomputes everything that does not change while the server runs (paths,
lobe splits, node anchors, coarse meshes and fitted skins per level of detail) once, shared by
every browser. A :class:`SceneTier` is one copy of the thorax in one viser scope:

* the *broadcast* tier lives in ``server.scene`` at the bounded level of detail; every browser
  receives it, and it is all a follower needs;
* a *full* tier lives in one presenter's ``client.scene``. viser shows a client-scoped node in
  place of the broadcast node of the same name, for that browser only, so the presenter sees full
  meshes at the full rate while followers are not sent a byte of it.

Rigid organs are moved by poses (``wxyz``/``position``, about 40 bytes each inside a frame) and
deformable organs by vertex updates or, in the bounded tier, by bones fitted to the deformation
(``server/lod.py``). Where a fit drifts from the true shape (soft tissue does not deform like a
lattice), the part's current shape is sent as a new bind shape, a *keyframe*, within a byte budget,
and the bones carry on from there. Each node's local
origin is a rest point that the rigid motion nearly fixes (a rib's head, its hinge): its position
then hardly changes and only its orientation is sent. Setters are called only for values that
changed, because each costs tens of microseconds of server CPU even when viser drops it.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass

import numpy as np
from viser import _messages

from .lod import Decimation, SkinFit, bone_count, cluster_decimate
from .view_state import Appearance, ViewState, appearance

__all__ = ["DETAIL_LEVELS", "OrganSpec", "PartSpec", "SceneModel", "SceneTier", "organ_path", "rotate"]

# Levels of detail a tier can use.
#   full:    the model's meshes, vertex updates (presenter);
#   bounded: coarser big meshes driven by fitted bones (followers, by default);
#   coarse:  coarser big meshes, vertex updates (measured by the benchmark as the alternative).
DETAIL_LEVELS = ("full", "bounded", "coarse")
# The bounded/coarse tiers keep this share of a big mesh's vertices.
COARSE_VERTEX_SHARE = 0.35
# Send a rigid pose again only when it moved more than this (quaternion units / metres).
POSE_TOLERANCE = 1e-7
# Send a bone again only when it moved more than this since it was last sent (metres): a tenth
# of a millimetre is invisible at any zoom a lecture uses, and skips bones that barely move.
BONE_TOLERANCE = 1e-4
# Keyframes: when a skinned part's fit misses its true shape by more than this root-mean-square
# distance (metres), its current shape is sent as the new bind shape and the bones start again from
# rest. Bounded by a byte budget per tier, largest errors first, and at most one keyframe per part
# per interval. RMS, not the maximum: a soft-tissue solver leaves a few vertices off the smooth
# field, and chasing them would spend the whole budget on a handful of points.
KEYFRAME_ERROR = 1.0e-3
KEYFRAME_BYTES_PER_S = 80_000
KEYFRAME_MIN_INTERVAL_S = 1.0
# The fewest bones a fitted skin gets per group: the diaphragm's domes and the lungs' bases
# deform unevenly and need a lattice with interior nodes; elsewhere the vertex count decides.
MIN_BONES_BY_GROUP = {"diaphragm": 16, "lungs": 16, "heart": 8}

log = logging.getLogger(__name__)

_INDEXED = re.compile(r"(rib|cartilage|intercostal)_([LR])(\d+)")
_SPINE = re.compile(r"(vertebra|disc)_T(\d+)")
_FIXED_PATHS = {
    "sternum_manubrium": "/thorax/sternum/manubrium",
    "sternum_body": "/thorax/sternum/body",
    "xiphoid": "/thorax/sternum/xiphoid",
    "lung_L": "/thorax/lungs/left",
    "lung_R": "/thorax/lungs/right",
    "diaphragm": "/thorax/diaphragm",
    "heart": "/thorax/heart",
    "trachea": "/thorax/airway/trachea",
}
# Rest points a rigid organ's motion leaves (nearly) in place, best first.
_ANCHOR_LANDMARKS = ("head", "hinge", "pivot", "body_centre", "centre", "center")


def organ_path(organ_id: str, group: str) -> str:
    """Scene-tree path of an organ, e.g. ``rib_L03`` -> ``/thorax/ribs/left/03``."""
    if organ_id in _FIXED_PATHS:
        return _FIXED_PATHS[organ_id]
    match = _INDEXED.fullmatch(organ_id)
    if match:
        side = "left" if match.group(2) == "L" else "right"
        return f"/thorax/{group}/{side}/{int(match.group(3)):02d}"
    match = _SPINE.fullmatch(organ_id)
    if match:
        kind = "vertebrae" if match.group(1) == "vertebra" else "discs"
        return f"/thorax/spine/{kind}/T{int(match.group(2)):02d}"
    safe = re.sub(r"[^A-Za-z0-9_-]+", "_", organ_id)
    return f"/thorax/{group}/{safe}"


def region_short_name(organ_id: str, region: str) -> str:
    """``lung_R_middle`` under ``lung_R`` -> ``middle``."""
    prefix = organ_id + "_"
    short = region.removeprefix(prefix)
    return re.sub(r"[^A-Za-z0-9_-]+", "_", short) or "region"


def rotate(wxyz: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Rotate ``points`` (N, 3) by unit quaternions ``wxyz`` (N, 4), row by row."""
    w = wxyz[:, :1]
    u = wxyz[:, 1:]
    cross = np.cross(u, points)
    return points + 2.0 * w * cross + 2.0 * np.cross(u, cross)


@dataclass(frozen=True)
class PartSpec:
    """One mesh node: an organ, or one face region (a lobe) of it."""

    path: str
    region: str | None
    vertex_index: np.ndarray
    """(V,) int32 organ vertices this part uses."""
    faces: np.ndarray
    """(F, 3) int32 into ``vertex_index``."""


@dataclass(frozen=True)
class OrganSpec:
    organ: object
    path: str
    kind: str
    """"rigid", "deformable" or "static" (in neither of the thorax's lists)."""
    index: int
    """Row in the frame's rigid arrays (rigid organs) or -1."""
    anchor: np.ndarray
    """(3,) rest point at the node's local origin (zeros unless rigid)."""
    parts: tuple[PartSpec, ...]
    label_point: np.ndarray
    """(3,) rest point a label sits on."""
    label_vertex: int
    """Organ vertex nearest to ``label_point``, followed when the organ deforms."""

    @property
    def grouped(self) -> bool:
        """True when the organ node is a frame holding one mesh per region."""
        return len(self.parts) > 1


@dataclass(frozen=True)
class PartLod:
    keep: np.ndarray
    """(K,) int32 organ vertex indices sent for this part."""
    faces: np.ndarray
    skin: SkinFit | None


def _label_point(organ) -> np.ndarray:
    for name in ("label", "centre", "center", "centroid", "hilum", "body_centre", "apex", "distal_end"):
        if name in organ.landmarks:
            return np.asarray(organ.landmarks[name], dtype=float)
    vertices = organ.vertices
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    return vertices[int(np.argmin(np.linalg.norm(vertices - centre, axis=1)))]


def _parts(organ, path: str) -> tuple[PartSpec, ...]:
    faces = np.asarray(organ.faces, dtype=np.int32)
    if organ.face_regions is None or len(organ.face_region_names) < 2:
        return (PartSpec(path, None, np.arange(organ.n_vertices, dtype=np.int32), faces),)
    parts = []
    for region_id, region in enumerate(organ.face_region_names):
        selected = faces[np.asarray(organ.face_regions) == region_id]
        if len(selected) == 0:
            continue
        used, local = np.unique(selected, return_inverse=True)
        parts.append(
            PartSpec(
                f"{path}/{region_short_name(organ.id, region)}",
                region,
                used.astype(np.int32),
                local.reshape(-1, 3).astype(np.int32),
            )
        )
    return tuple(parts)


class SceneModel:
    """Everything about the scene that is fixed for the server's lifetime, computed once."""

    def __init__(self, organs: dict, rigid_ids, deformable_ids) -> None:
        self.organs = dict(organs)
        self.rigid_ids = tuple(rigid_ids)
        self.deformable_ids = tuple(deformable_ids)
        rigid_index = {organ_id: i for i, organ_id in enumerate(self.rigid_ids)}
        deformable = set(self.deformable_ids)
        specs = {}
        for organ_id, organ in self.organs.items():
            path = organ_path(organ_id, organ.group)
            if organ_id in rigid_index:
                kind, index = "rigid", rigid_index[organ_id]
                anchor = next(
                    (
                        np.asarray(organ.landmarks[name], dtype=float)
                        for name in _ANCHOR_LANDMARKS
                        if name in organ.landmarks
                    ),
                    organ.vertices.mean(axis=0),
                )
            else:
                kind, index, anchor = ("deformable" if organ_id in deformable else "static"), -1, np.zeros(3)
            point = _label_point(organ)
            specs[organ_id] = OrganSpec(
                organ=organ,
                path=path,
                kind=kind,
                index=index,
                anchor=np.asarray(anchor, dtype=float),
                parts=_parts(organ, path),
                label_point=point,
                label_vertex=int(np.argmin(np.linalg.norm(organ.vertices - point, axis=1))),
            )
        paths = [spec.path for spec in specs.values()]
        if len(set(paths)) != len(paths):
            raise ValueError(
                f"organ ids map to clashing scene paths: {sorted(p for p in paths if paths.count(p) > 1)}"
            )
        self.specs: dict[str, OrganSpec] = specs
        self.groups: tuple[str, ...] = tuple(dict.fromkeys(organ.group for organ in self.organs.values()))
        self.rigid_anchors = np.array([specs[i].anchor for i in self.rigid_ids]).reshape(-1, 3)
        self._lods: dict[str, dict[str, PartLod]] = {}
        self._lock = threading.Lock()

    def lod(self, detail: str) -> dict[str, PartLod]:
        """Part path -> what a tier at ``detail`` sends for it (computed on first use)."""
        if detail not in DETAIL_LEVELS:
            raise ValueError(f"detail={detail!r} is not one of {DETAIL_LEVELS}")
        with self._lock:
            if detail not in self._lods:
                self._lods[detail] = self._build_lod(detail)
            return self._lods[detail]

    def _build_lod(self, detail: str) -> dict[str, PartLod]:
        out = {}
        for spec in self.specs.values():
            rest = spec.organ.vertices
            for part in spec.parts:
                if detail == "full":
                    out[part.path] = PartLod(part.vertex_index, part.faces, None)
                    continue
                points = rest[part.vertex_index]
                target = max(int(COARSE_VERTEX_SHARE * len(points)), 4)
                decimation: Decimation = cluster_decimate(points, part.faces, target)
                keep = part.vertex_index[decimation.keep]
                skin = None
                if detail == "bounded" and spec.kind == "deformable":
                    minimum = MIN_BONES_BY_GROUP.get(spec.organ.group, 0)
                    skin = SkinFit(rest[keep], max(bone_count(len(keep)), minimum))
                out[part.path] = PartLod(keep.astype(np.int32), decimation.faces, skin)
        return out

    def vertex_count(self, detail: str) -> int:
        return int(sum(len(lod.keep) for lod in self.lod(detail).values()))


@dataclass
class _SkinState:
    """What the browser holds for one skinned part: its bind shape and the bone translations sent."""

    base: np.ndarray
    sent: np.ndarray
    keyframed_at: float = -1e9


class _PoseWriter:
    """Queues pose and bone messages without viser's per-call change test.

    viser's pose setters run ``np.allclose`` on every call (about 40 µs, most of a setter's cost);
    :meth:`SceneTier.apply_frame` has already found what moved with one vectorised comparison per
    frame, so this writes the handle's stored pose as the setter would and queues the same message
    through the scope's owner-stamping queue. ``tests/test_server_scene.py`` checks that the wire
    carries exactly what the public setters would send.
    """

    def __init__(self, api) -> None:
        self._queue = api._queue_scene_message

    def orientation(self, handle, wxyz: np.ndarray) -> None:
        value = (float(wxyz[0]), float(wxyz[1]), float(wxyz[2]), float(wxyz[3]))
        handle._impl.wxyz[:] = value
        self._queue(_messages.SetOrientationMessage(handle.name, value))

    def position(self, handle, position: np.ndarray) -> None:
        value = (float(position[0]), float(position[1]), float(position[2]))
        handle._impl.position[:] = value
        self._queue(_messages.SetPositionMessage(handle.name, value))

    def bone_position(self, handle, bone, index: int, position: np.ndarray) -> None:
        value = (float(position[0]), float(position[1]), float(position[2]))
        bone._impl.position[:] = value
        self._queue(_messages.SetBonePositionMessage(handle.name, index, value))


class SceneTier:
    """One copy of the thorax in one viser scene scope (``server.scene`` or ``client.scene``).

    Not thread-safe: one streamer thread owns a tier (viser's handles are not locked either).

    ``clock`` paces the keyframe byte budget; an offline export passes its recording time, so what
    it writes does not depend on how fast the exporting machine is.
    """

    def __init__(
        self, api, model: SceneModel, detail: str, *, shadows: bool = True, clock=time.monotonic
    ) -> None:
        self.api = api
        self._clock = clock
        self.model = model
        self.detail = detail
        self.shadows = shadows
        self._lod = model.lod(detail)
        self._writer = _PoseWriter(api)
        self._deforming: list[tuple[str, object, PartLod, tuple]] = []
        self._organ_nodes: dict[str, object] = {}
        self._part_nodes: dict[str, object] = {}
        self._last_wxyz = np.full((len(model.rigid_ids), 4), np.nan)
        self._last_position = np.full((len(model.rigid_ids), 3), np.nan)
        self._skins: dict[str, _SkinState] = {}
        self._keyframe_tokens = float(KEYFRAME_BYTES_PER_S)
        self._keyframe_clock = clock()
        self.keyframes = 0
        self.keyframe_bytes = 0
        self.fit_rms_max = 0.0
        """Worst RMS fit error (m) of a skinned part after the last frame's keyframes."""
        self._last_seq = -1
        self._view: dict[str, tuple] = {}
        self._view_version = -1
        self.built = False

    # --- building ----------------------------------------------------------------------------

    def build(self, state: ViewState, frame) -> None:
        """Create every node, showing ``frame`` under ``state``."""
        model = self.model
        for spec in model.specs.values():
            organ = spec.organ
            look = appearance(state, organ.id, organ.group, organ.tissue, organ.color)
            node_wxyz, node_position = self._initial_pose(spec, frame)
            if spec.grouped:
                self._organ_nodes[organ.id] = self.api.add_frame(
                    spec.path, show_axes=False, wxyz=node_wxyz, position=node_position
                )
            for part in spec.parts:
                lod = self._lod[part.path]
                local = self._initial_vertices(spec, lod, frame)
                pose = ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) if spec.grouped else (node_wxyz, node_position)
                handle = self._add_mesh(part.path, spec, lod, local, look, pose)
                self._part_nodes[part.path] = handle
                if not spec.grouped:
                    self._organ_nodes[organ.id] = handle
                if spec.kind == "deformable":
                    bones = tuple(handle.bones) if lod.skin is not None else ()
                    self._deforming.append((organ.id, handle, lod, bones))
        self.built = True
        self._last_seq = -1
        self.apply_view(state)
        if frame is not None:
            self.apply_frame(frame)

    def _initial_pose(self, spec: OrganSpec, frame):
        if spec.kind != "rigid":
            return (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if frame is None:
            return (1.0, 0.0, 0.0, 0.0), tuple(spec.anchor)
        wxyz = frame.rigid_wxyz[spec.index]
        position = rotate(wxyz[None], spec.anchor[None])[0] + frame.rigid_position[spec.index]
        return tuple(wxyz), tuple(position)

    def _initial_vertices(self, spec: OrganSpec, lod: PartLod, frame) -> np.ndarray:
        rest = spec.organ.vertices[lod.keep]
        if spec.kind == "rigid":
            return (rest - spec.anchor).astype(np.float32)
        if spec.kind == "deformable" and frame is not None and lod.skin is None:
            return frame.deformed[spec.organ.id][lod.keep]
        return rest.astype(np.float32)

    def _add_mesh(self, path: str, spec: OrganSpec, lod: PartLod, vertices, look: Appearance, pose):
        organ = spec.organ
        # Open sheets (diaphragm, intercostals) and the translucent lungs are seen from both sides.
        side = "double" if (not organ.closed or organ.group == "lungs") else "front"
        common = {
            "color": look.color,
            "opacity": None if look.opacity >= 1.0 else look.opacity,
            "side": side,
            "cast_shadow": self.shadows and look.cast_shadow,
            "receive_shadow": self.shadows,
            "wxyz": pose[0],
            "position": pose[1],
        }
        if lod.skin is not None:
            skin = lod.skin
            return self.api.add_mesh_skinned(
                path,
                vertices=np.asarray(vertices, dtype=np.float32),
                faces=lod.faces,
                bone_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (skin.n_bones, 1)),
                bone_positions=skin.bone_rest,
                skin_weights=skin.weights,
                **common,
            )
        return self.api.add_mesh_simple(
            path, vertices=np.asarray(vertices, dtype=np.float32), faces=lod.faces, **common
        )

    def part_handles(self):
        """(handle, organ id, face-region name or None) of every mesh node, for pointer bindings."""
        for spec in self.model.specs.values():
            for part in spec.parts:
                handle = self._part_nodes.get(part.path)
                if handle is not None:
                    yield handle, spec.organ.id, part.region

    def remove(self) -> None:
        for handle in self._organ_nodes.values():
            try:
                handle.remove()
            except Exception:  # the browser may have gone; nothing to undo
                log.debug("removing %s failed", handle.name, exc_info=True)
        self._organ_nodes.clear()
        self._part_nodes.clear()
        self._deforming.clear()
        self.built = False

    # --- per frame ---------------------------------------------------------------------------

    def apply_frame(self, frame) -> int:
        """Push what changed since the last applied frame; returns the number of setters called."""
        if not self.built or frame is None or frame.seq == self._last_seq:
            return 0
        self._last_seq = frame.seq
        model = self.model
        calls = 0
        if len(model.rigid_ids):
            wxyz = frame.rigid_wxyz
            position = rotate(wxyz, model.rigid_anchors) + frame.rigid_position
            moved_q = ~(np.abs(wxyz - self._last_wxyz) <= POSE_TOLERANCE).all(axis=1)
            moved_t = ~(np.abs(position - self._last_position) <= POSE_TOLERANCE).all(axis=1)
            writer = self._writer
            for i in np.nonzero(moved_q | moved_t)[0]:
                handle = self._organ_nodes[model.rigid_ids[i]]
                if moved_q[i]:
                    writer.orientation(handle, wxyz[i])
                    self._last_wxyz[i] = wxyz[i]
                    calls += 1
                if moved_t[i]:
                    writer.position(handle, position[i])
                    self._last_position[i] = position[i]
                    calls += 1
        deformed = frame.deformed
        skinned = []
        for organ_id, handle, lod, bones in self._deforming:
            current = deformed[organ_id][lod.keep]
            if lod.skin is None:
                handle.vertices = current
                calls += 1
            else:
                skinned.append((handle, lod.skin, bones, current))
        if skinned:
            calls += self._push_skins(skinned)
        return calls

    def _push_skins(self, skinned: list) -> int:
        """Fit every skinned part, keyframe the worst ones the byte budget allows, send moved bones."""
        now = self._clock()
        self._keyframe_tokens = min(
            float(KEYFRAME_BYTES_PER_S),
            self._keyframe_tokens + (now - self._keyframe_clock) * KEYFRAME_BYTES_PER_S,
        )
        self._keyframe_clock = now
        fits = []
        for handle, skin, bones, current in skinned:
            state = self._skins.get(handle.name)
            if state is None:
                state = self._skins[handle.name] = _SkinState(skin.rest.copy(), np.zeros((skin.n_bones, 3)))
            displacement = np.asarray(current, dtype=np.float64) - state.base
            translations = skin.translations(displacement)
            residual = skin.skinned_displacement(translations) - displacement
            miss = float(np.sqrt(np.einsum("ij,ij->", residual, residual) / len(residual)))
            fits.append((miss, handle, skin, bones, current, state, translations))
        calls = 0
        worst = 0.0
        for miss, handle, skin, bones, current, state, translations in sorted(fits, key=lambda f: -f[0]):
            cost = current.nbytes
            if (
                miss > KEYFRAME_ERROR
                and now - state.keyframed_at >= KEYFRAME_MIN_INTERVAL_S
                and self._keyframe_tokens >= cost
            ):
                self._keyframe_tokens -= cost
                handle.vertices = current
                state.base = np.asarray(current, dtype=np.float64).copy()
                state.keyframed_at = now
                translations = np.zeros_like(translations)
                moved = np.arange(skin.n_bones)  # every bone back to its bind position
                self.keyframes += 1
                self.keyframe_bytes += cost
                calls += 1
            else:
                worst = max(worst, miss)
                moved = np.nonzero(np.abs(translations - state.sent).max(axis=1) > BONE_TOLERANCE)[0]
            positions = skin.bone_rest + translations
            for j in moved:
                self._writer.bone_position(handle, bones[j], int(j), positions[j])
            state.sent[moved] = translations[moved]
            calls += len(moved)
        self.fit_rms_max = worst
        return calls

    # --- appearance --------------------------------------------------------------------------

    def apply_view(self, state: ViewState) -> int:
        """Push visibility, colour and opacity changes of ``state``; returns the setters called."""
        if not self.built or state.version == self._view_version:
            return 0
        self._view_version = state.version
        calls = 0
        for spec in self.model.specs.values():
            organ = spec.organ
            visible = state.group_visible(organ.group) and state.organ_visible(organ.id)
            calls += self._set(spec.path, "visible", self._organ_nodes[organ.id], visible)
            look = appearance(state, organ.id, organ.group, organ.tissue, organ.color)
            for part in spec.parts:
                handle = self._part_nodes[part.path]
                if spec.grouped:
                    calls += self._set(
                        part.path, "visible", handle, part.region is None or state.region_visible(part.region)
                    )
                calls += self._set(part.path, "color", handle, look.color)
                calls += self._set(
                    part.path, "opacity", handle, None if look.opacity >= 1.0 else look.opacity
                )
                calls += self._set(part.path, "cast_shadow", handle, self.shadows and look.cast_shadow)
        return calls

    def _set(self, path: str, prop: str, handle, value) -> int:
        key = f"{path}:{prop}"
        if key in self._view and self._view[key] == value:
            return 0
        setattr(handle, prop, value)
        self._view[key] = value
        return 1

    def set_shadows(self, shadows: bool) -> None:
        """Shadows off for a weak GPU: every mesh stops casting and receiving."""
        if shadows == self.shadows:
            return
        self.shadows = shadows
        for handle in self._part_nodes.values():
            handle.receive_shadow = shadows
        self._view = {k: v for k, v in self._view.items() if not k.endswith(":cast_shadow")}
        self._view_version = -1
