"""Runs the organ builders in dependency order (all in mm) and collects their results.

Order: spine layout -> ribs -> sternum -> cartilages -> vertebrae and discs -> intercostal
sheets and chest wall -> diaphragm -> heart -> airway -> lungs. Each later organ is shaped against
the earlier ones (cartilages end on rib ends and notches, the diaphragm on the costal margin, the
heart on the diaphragm, the lungs in whatever space is left).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..ids import ORGAN_IDS, cartilage_id, disc_id, rib_id, vertebra_id
from .airway import AirwayLayout, airway_layout, build_airway
from .cartilages import build_cartilage
from .diaphragm import REGION_NAMES as DIAPHRAGM_REGIONS
from .diaphragm import DiaphragmGeometry, build_diaphragm
from .heart import build_heart
from .intercostals import Chain, build_intercostal, side_axis
from .lungs import DIAPHRAGM, MEDIASTINUM, WALL, LungEnvironment, build_lung
from .mediastinum import anterior_mediastinum_capsules, mediastinal_capsules, parasternal_capsules
from .meshing import check_mesh
from .pleura import ChestWall
from .relabel import fissure_parameters
from .ribs import SweptPart, build_rib
from .skeleton import BodyPlan, body_plan, check_sex
from .spatial import HeightMap, TriangleIndex
from .spine import build_disc, build_vertebra
from .sternum import SternumGeometry, build_sternum

__all__ = ["OrganRecord", "ThoraxBuild", "build_thorax_mm"]

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class OrganRecord:
    """Geometry of one organ in mm, before it becomes an `Organ`."""

    id: str
    vertices: np.ndarray
    faces: np.ndarray
    closed: bool
    landmarks: dict[str, np.ndarray] = field(default_factory=dict)
    vertex_sets: dict[str, np.ndarray] = field(default_factory=dict)
    attachments: dict[str, np.ndarray] = field(default_factory=dict)
    face_regions: np.ndarray | None = None
    face_region_names: tuple[str, ...] = ()


@dataclass
class ThoraxBuild:
    sex: str
    records: dict[str, OrganRecord]
    wall_vertices: np.ndarray
    wall_faces: np.ndarray
    _wall: ChestWall | None = None

    @property
    def chest_wall(self) -> ChestWall:
        if self._wall is None:
            self._wall = ChestWall.from_mesh(self.wall_vertices, self.wall_faces)
        return self._wall


def _record(organ_id: str, vertices, faces, *, closed: bool | None = None, **extra) -> OrganRecord:
    faces = np.asarray(faces, dtype=np.int64)
    if closed is None:
        closed = check_mesh(vertices, faces).closed
    return OrganRecord(organ_id, np.asarray(vertices, dtype=np.float64), faces, bool(closed), **extra)


@dataclass
class _Build:
    """What the stages of one build share (mm)."""

    sex: str
    plan: BodyPlan
    report: Progress
    records: dict[str, OrganRecord] = field(default_factory=dict)
    ribs: dict[str, SweptPart] = field(default_factory=dict)
    rib_marks: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    cartilages: dict[str, SweptPart] = field(default_factory=dict)
    sternum: SternumGeometry | None = None
    notches: dict[str, np.ndarray] = field(default_factory=dict)
    y_centre: float = 0.0
    wall: ChestWall | None = None
    diaphragm: DiaphragmGeometry | None = None
    heart_base: np.ndarray | None = None
    airway: AirwayLayout | None = None

    @property
    def s(self) -> float:
        return self.plan.body_scale


def build_thorax_mm(sex: str, progress: Progress | None = None) -> ThoraxBuild:
    check_sex(sex)
    build = _Build(sex, body_plan(sex), progress or (lambda stage, fraction: None))
    for stage, fraction, step in (
        ("ribs", 0.0, _ribs),
        ("sternum and cartilages", 0.1, _sternum_and_cartilages),
        ("spine", 0.2, _spine),
        ("intercostals and chest wall", 0.4, _sheets_and_wall),
        ("diaphragm", 0.5, _diaphragm),
        ("heart and airway", 0.6, _heart_and_airway),
        ("lungs", 0.7, _lungs),
    ):
        build.report(stage, fraction)
        step(build)
    build.report("done", 1.0)
    ordered = {organ_id: build.records[organ_id] for organ_id in ORGAN_IDS}
    return ThoraxBuild(sex, ordered, build.wall.vertices, build.wall.faces, build.wall)


def _ribs(b: _Build) -> None:
    for side in ("L", "R"):
        for n in range(1, 13):
            part, landmarks, vertex_sets = build_rib(b.sex, side, n)
            b.ribs[part.organ_id] = part
            b.rib_marks[part.organ_id] = landmarks
            b.records[part.organ_id] = _record(part.organ_id, part.vertices, part.faces, landmarks=landmarks,
                                               vertex_sets=vertex_sets)


def _sternum_and_cartilages(b: _Build) -> None:
    b.sternum = build_sternum(b.plan, b.sex, b.ribs[rib_id("R", 7)].centres[-1])
    for name, (vertices, faces) in b.sternum.parts.items():
        b.records[name] = _record(name, vertices, faces, landmarks=b.sternum.landmarks[name])
    b.notches = {**b.sternum.landmarks["sternum_manubrium"], **b.sternum.landmarks["sternum_body"]}
    for side in ("L", "R"):
        for n in range(1, 13):       # in order: 8–10 end on the one above
            carrier = b.cartilages.get(cartilage_id(side, n - 1)) if 8 <= n <= 10 else None
            part, attachments = build_cartilage(b.ribs[rib_id(side, n)], n, side, b.notches.get(f"notch_{side}{n:02d}"),
                                                carrier, b.s)
            b.cartilages[part.organ_id] = part
            b.records[part.organ_id] = _record(part.organ_id, part.vertices, part.faces, attachments=attachments)


def _spine(b: _Build) -> None:
    levels = b.plan.levels
    for i, level in enumerate(levels):
        tubercles = {side: b.rib_marks[rib_id(side, level.number)]["tubercle"] for side in ("L", "R")}
        vertices, faces, landmarks = build_vertebra(b.plan, level, tubercles)
        b.records[vertebra_id(level.number)] = _record(vertebra_id(level.number), vertices, faces, landmarks=landmarks)
        vertices, faces, landmarks = build_disc(b.plan, level, levels[i + 1] if i + 1 < len(levels) else None)
        b.records[disc_id(level.number)] = _record(disc_id(level.number), vertices, faces, landmarks=landmarks)


def _sheets_and_wall(b: _Build) -> None:
    rib_y = np.concatenate([p.centres[:, 1] for p in b.ribs.values()])
    b.y_centre = 0.5 * (rib_y.min() + rib_y.max())
    axes = {side: side_axis(side, b.s, b.y_centre) for side in ("L", "R")}
    chains = {}
    for side in ("L", "R"):
        chains[side] = {}
        for n in range(1, 13):
            tail = None
            if n <= 6:
                # The cartilage ends on its notch; the sheet below also closes along the
                # sternum's border down to the next notch.
                end = b.cartilages[cartilage_id(side, n)].centres[-1]
                tail = b.sternum.lateral_border(side, end, b.notches[f"notch_{side}{n + 1:02d}"], 3.0 * b.s)
            chains[side][n] = Chain.of(b.ribs[rib_id(side, n)], b.cartilages[cartilage_id(side, n)], tail)
    sheets = {}
    for side in ("L", "R"):
        for n in range(1, 12):
            sheet = build_intercostal(side, n, chains[side][n], chains[side][n + 1], axes[side])
            sheets[sheet.organ_id] = sheet
            b.records[sheet.organ_id] = _record(sheet.organ_id, sheet.vertices, sheet.faces, closed=False,
                                                vertex_sets=sheet.vertex_sets, attachments=sheet.attachments)
    extra = [_facing(*b.sternum.parts[name], lambda c, n: n[:, 1] < -0.5) for name in b.sternum.parts]
    for level in b.plan.levels:
        # The costal pleura also covers the sides of the vertebral bodies (and discs).
        for organ_id in (vertebra_id(level.number), disc_id(level.number)):
            extra.append(_facing(b.records[organ_id].vertices, b.records[organ_id].faces, _body_side_test(level)))
    b.wall = ChestWall.build({**b.ribs, **b.cartilages}, sheets, chains, axes, extra)


def _diaphragm(b: _Build) -> None:
    carrier_ids = ["xiphoid", "vertebra_T12"] + [f(side, n) for side in ("L", "R") for n in range(7, 13)
                                                  for f in (rib_id, cartilage_id)]
    carriers = {name: (b.records[name].vertices, b.records[name].faces) for name in carrier_ids}
    rib5_upper_border_z = b.ribs[rib_id("R", 5)].border("upper")[-1, 2]
    dia = build_diaphragm(b.plan, b.wall, b.ribs, b.cartilages, b.sternum, rib5_upper_border_z, carriers)
    b.diaphragm = dia
    b.records["diaphragm"] = _record(
        "diaphragm", dia.vertices, dia.faces, vertex_sets=dia.vertex_sets, attachments=dia.attachments,
        face_regions=dia.face_regions, face_region_names=DIAPHRAGM_REGIONS,
        landmarks={"dome_right_apex": dia.dome_apex["R"], "dome_left_apex": dia.dome_apex["L"],
                   "tendon_centre": dia.tendon_centre},
    )


def _heart_and_airway(b: _Build) -> None:
    s, dia = b.s, b.diaphragm
    diaphragm_top = HeightMap(dia.vertices, dia.upper_faces, 1.0)
    sternum_back_y = b.sternum.landmarks["sternum_body"]["xiphisternal_joint"][1]
    t6 = b.plan.levels[5]
    # Base: just right of the midline at the T5/T6 level, in front of the oesophagus and aorta;
    # apex: toward the left 5th interspace, behind the anterior chest wall, low on the left dome
    # [textbook surface anatomy]; ≈0.7 L with the pericardium.
    base = np.array([4.0 * s, t6.centre[1] + 0.5 * t6.depth + 52.0 * s, b.plan.levels[4].lower_endplate_centre[2]])
    apex = np.array([-78.0 * s, sternum_back_y - 26.0 * s, dia.tendon_centre[2] + 16.0 * s])
    radii = (56.0 * s, 45.0 * s)
    shift = _rest_on(diaphragm_top, base, apex, radii, 14.0 * s)
    b.airway = airway_layout(b.plan, {"R": 40.0 * s, "L": 46.0 * s})
    airway_vertices, airway_faces, carina = build_airway(b.plan, b.airway)
    solids = (list(b.sternum.parts.values()) + [(c.vertices, c.faces) for c in b.cartilages.values()]
              + [(airway_vertices, airway_faces)])
    vertices, faces, on_tendon = build_heart(base + shift, apex + shift, radii, diaphragm_top,
                                             [(b.wall.vertices, b.wall.faces)], solids, s)
    b.heart_base = base + shift
    b.records["heart"] = _record("heart", vertices, faces, vertex_sets={"on_tendon": on_tendon},
                                 attachments={"diaphragm": on_tendon},
                                 landmarks={"base": base + shift, "apex": apex + shift})
    b.records["trachea"] = _record("trachea", airway_vertices, airway_faces, vertex_sets={"carina": carina},
                                   landmarks={"carina": b.airway.carina, "hilum_L": b.airway.hilum["L"],
                                              "hilum_R": b.airway.hilum["R"]})


def _lungs(b: _Build) -> None:
    s, dia = b.s, b.diaphragm
    sternum_back_y = b.sternum.landmarks["sternum_body"]["xiphisternal_joint"][1]
    capsules = np.vstack([
        mediastinal_capsules(b.plan, b.airway, b.heart_base, sternum_back_y),
        parasternal_capsules(b.notches, b.sternum.landmarks["xiphoid"]["tip"], s),
        anterior_mediastinum_capsules(b.sternum, s),
    ])
    obstacle_ids = [i for i in b.records if not i.startswith("lung")]
    wall_prefixes = ("rib_", "cartilage_", "intercostal_", "sternum_", "xiphoid")
    kind_of = {i: WALL if i.startswith(wall_prefixes) else DIAPHRAGM if i == "diaphragm" else MEDIASTINUM
               for i in obstacle_ids}
    rib1 = {side: b.ribs[rib_id(side, 1)] for side in ("L", "R")}
    rib1_front_top = max(rib1["R"].border("upper")[int(0.85 * len(rib1["R"].centres)):, 2])
    env = LungEnvironment(
        meshes={i: (b.records[i].vertices, b.records[i].faces) for i in obstacle_ids},
        kind_of=kind_of,
        capsules=capsules,
        apex_ring={side: rib1[side].border("inner") for side in ("L", "R")},
        apex_height=rib1_front_top + 25.0 * s,           # 2–3 cm above the first rib's front, §4.5
        floor_ring=dia.vertices[dia.vertex_sets["rim"]],
        floor_axis=dia.axis_xy,
        hilum=b.airway.hilum,
        fissures={side: _fissures(b.ribs, b.cartilages, side) for side in ("L", "R")},
        guards=[b.wall.index, TriangleIndex(dia.vertices, dia.upper_faces, cell=8.0)],
    )
    everything = np.vstack([r.vertices for r in b.records.values()])
    for k, side in enumerate(("L", "R")):
        sign = 1.0 if side == "R" else -1.0
        x_far = sign * (np.abs(everything[:, 0]).max() + 4.0)
        lo = np.array([min(0.0, x_far), everything[:, 1].min() - 4.0, dia.vertices[:, 2].min() - 4.0])
        hi = np.array([max(0.0, x_far), everything[:, 1].max() + 4.0, env.apex_height + 8.0])
        seed = np.array([sign * 60.0 * s, b.y_centre, b.plan.ribs[3].head[2] - 10.0 * s])
        lung = build_lung(env, side, lo, hi, seed)
        b.records[f"lung_{side}"] = _record(f"lung_{side}", lung.vertices, lung.faces, vertex_sets=lung.vertex_sets,
                                            face_regions=lung.face_regions, face_region_names=lung.region_names)
        b.report("lungs", 0.7 + 0.15 * (k + 1))


def _facing(vertices: np.ndarray, faces: np.ndarray, keep) -> tuple[np.ndarray, np.ndarray]:
    """The faces of a mesh for which ``keep(centroids, unit normals)`` holds."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return vertices, faces[keep(tri.mean(axis=1), normal)]


def _body_side_test(level):
    def keep(centre: np.ndarray, normal: np.ndarray) -> np.ndarray:
        local = centre - level.centre
        along = local @ level.up
        forward = local @ level.anterior
        near_axis = (np.abs(along) < 0.5 * level.height + level.disc_below + 1.0) & (np.abs(forward) < 0.5 * level.depth + 1.0)
        return near_axis & (np.abs(local[:, 0]) < 0.5 * level.width + 2.0) & (np.abs(normal[:, 0]) > 0.4)
    return keep


def _rest_on(floor: HeightMap, base: np.ndarray, apex: np.ndarray, radii: tuple[float, float], sink: float) -> np.ndarray:
    """Vertical shift that sinks the heart's egg ``sink`` mm into the diaphragm, so that its
    flattened underside makes a contact patch of a few centimetres."""
    axis = apex - base
    e1 = axis / np.linalg.norm(axis)
    e2 = np.cross(e1, [0.0, 0.0, 1.0])
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(e1, e2)
    u, v = np.meshgrid(np.linspace(0, np.pi, 40), np.linspace(0, 2 * np.pi, 80), indexing="ij")
    half = 0.5 * np.linalg.norm(axis)
    shrink = 1.0 - 0.25 * np.cos(u)
    points = (base + 0.45 * axis + (half * np.cos(u))[..., None] * e1
              + (radii[0] * shrink * np.sin(u) * np.cos(v))[..., None] * e2
              + (radii[1] * shrink * np.sin(u) * np.sin(v))[..., None] * e3).reshape(-1, 3)
    height = floor(points[:, :2])
    clearance = points[:, 2] - height
    return np.array([0.0, 0.0, -(np.nanmin(clearance) + sink)])


def _fissures(ribs, cartilages, side: str) -> dict[str, float]:
    r4, r5, r6 = (ribs[rib_id(side, n)] for n in (4, 5, 6))
    return fissure_parameters(r4.centres[0], r5.centres[0], r6.centres[-1], cartilages[cartilage_id(side, 4)].vertices)
