"""The breathing thorax: patterns drive the rib cage and the diaphragm, soft tissue follows, readouts are
measured on the deformed meshes.

One frame (``advance``):

1. The pattern gives the lung volume above FRC; the breathing style splits it into a rib-cage part and a
   diaphragm part (left and right domes).
2. The rib-cage part sets the fraction of every rib's FRC -> TLC hinge rotation (Table 3-1 at TLC); the
   sternum's pose is fitted to the true ribs' ends.
3. Cartilages (one ChainMail body), then intercostal sheets (skinned between their ribs).
4. The central tendon descends (tilting when one dome lags) by what the diaphragm must add to the rib
   cage's volume; the costal margin rides on the ribs and cartilages, the crura stay on T12; one
   ChainMail deform moves the muscle between (bent about the margin, but for a stretch of a deep breath
   in which the dome descends as a piston into the recesses). The heart takes the motion of the
   diaphragm beneath it, fully at its underside and less with height (``anatomy.heart_motion``).
5. The lungs follow the inner chest wall, the diaphragm and the heart over their whole contact area; the
   heart takes their imprint where they reach into it, and below FRC the chest wall's and the bronchi's
   (``anatomy.heart_dent``).
6. The lung meshes' volume is measured; the difference from the pattern corrects the next frame's
   tendon descent (the diaphragm contracts until the lungs hold what the pattern asks, as in life).

A numerical failure in one soft organ (a non-finite value, a conflict storm) is contained
(``anatomy.containment``): that organ holds its last good state, the organs riding on it use that state,
the event is logged once per burst on this module's logger, and ``readouts()["faults"]`` names the organ
groups held until they recover.

Readouts are absolute volumes; the display exaggeration never touches them.
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import math
import threading
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from . import kinematics, patterns, physiology, triangulation_fit
from .binding import CarrierSpace
from .cage import IDENTITY, RibCage, RigidPose
from .containment import OrganGuard
from .fold_guard import ROTATION_TOLERANCE, SETTLING_ROTATION_TOLERANCE, FoldGuard, watched_faces
from .geometry.meshing import longest_edges, surface_samples
from .geometry.spatial import TriangleIndex
from .heart_dent import SEARCH_CELL_M, HeartDent
from .heart_motion import HeartCarrier
from .ids import rib_id
from .measure import enclosed_volume
from .organ import Organ
from .rigid_rows import RigidRows
from .rotations import rotation_matrix_from_vector, rotation_vector
from .rows import put_rows
from .soft import (
    DEFAULT_MATERIALS,
    CartilageCoupler,
    Combined,
    DiaphragmCoupler,
    LungCoupler,
    Press,
    SheetSkins,
)

__all__ = ["SHIPPED_LUNG_FLIPS", "Thorax", "build_thorax", "load_thorax", "refit_shipped_lung_flips"]

Progress = Callable[[str, float], None]

log = logging.getLogger(__name__)

#: Share of the volume error corrected per frame by the tendon (an integral controller).
VOLUME_FEEDBACK_GAIN = 0.5
#: Extra solves when the pose is set directly (set_inspiration), so a held pose is settled at once.
SETTLE_ITERATIONS = 12
#: set_inspiration walks the volume to the held one in steps of at most this share of the inspiratory
#: capacity, one frame each, as a breath would, and settles the last. The soft bodies' ChainMail states
#: remember a little of the path to a pose, and the fold guards mend what breathing brings; jumped in one
#: step from f = 0.23 with the right side paralysed to residual volume with all of the breath on the
#: diaphragm, five right-lung triangles were left turned over, and none when walked there. A walk from TLC
#: to RV takes about 0.13 s (settling every step took 0.76 s).
HOLD_STEP = 0.05
#: A held pose is left as it is by ``advance`` once the volume feedback would move the domes by less than
#: ``HELD_STEADY_M`` (or they sit at their limit), nothing is pressed, no organ is held after a fault and
#: every soft body lies within ``HELD_STEADY_M`` of its breathing pose (no dent still relaxing): the frame
#: would recompute it unchanged, 60 times a second (22 ms each at f = -0.274 with all of a breath on the
#: diaphragm, where the fold guards smooth wide). The feedback settles that far within about half a
#: second. Relaxation stops when a sweep moves nothing measurable, so a relaxed dent may keep a trace.
HELD_STEADY_M = 1e-7
#: Binding reach: lung vertices farther than this from the chest wall or diaphragm are a geometry bug.
BINDING_REACH_M = 0.02
#: Lung vertices within this of the heart at rest are kept out of it (``anatomy.heart_dent``): at residual
#: volume the heart's front rises about 30 mm past the lungs' anterior borders.
HEART_DENT_REACH_M = 0.04
#: The imprint fades out toward the heart's underside, which rides the diaphragm and never moves: a vertex
#: takes all of it where it takes less than 1 - IMPRINT_TAPER_SHARE of the diaphragm's motion, none where it
#: takes all. Too steep a fade turns triangles over beside the held underside (sunk 6 mm there, one did with
#: all of the breath on the diaphragm at f = -0.25); with the imprint's fold guard none is left at 0.1, in
#: a sweep every 0.02 from FRC to residual volume in six styles. Faded over 0.2, the heart's lower front,
#: which takes 0.8-0.9 of the motion there, stayed 3.2 mm inside the second right costal cartilage at
#: residual volume upright (2.1 mm at 0.1; 3.1 and 2.7 reached after other poses, as the imprint depends a
#: little on the path), the trachea 2.9 mm inside the heart (1.6), and the heart 0.85 mm inside the sternum
#: supine (none).
IMPRINT_TAPER_SHARE = 0.1
#: Organ groups whose surfaces near the heart at rest imprint it too, as the lungs do: where no lung lies
#: between them, the rising heart went into the chest wall and the main bronchi below FRC.
HEART_OBSTACLE_GROUPS = ("ribs", "cartilages", "sternum", "intercostals", "airway")
#: The bones press with points this far apart on their surfaces, not only their vertices: the heart's front
#: rose 5 mm into the sternum's body through a triangle 8 mm across whose corners all cleared it.
HEART_OBSTACLE_SPACING_M = 0.002
EXAGGERATION_RANGE = (1.0, 10.0)
#: Largest dome descent (or rise) the model commands, m: deep breaths reach 6-10 cm in life (Wade 1954);
#: past it the lungs fall short of the pattern's volume, and the readouts show it.
MAX_DOME_DESCENT_M = 0.10
#: Per soft body, the cosine below which a face that came near turning over in the fit's probes is watched
#: by its fold guard (``anatomy.fold_guard``). The heart's shape follows the diaphragm's ChainMail state,
#: which depends a little on the path to a pose, so the probes see its folds less well: a face that never
#: went below 0.73 in them turned over at f = -0.11 with the left side paralysed. It has a wider net.
WATCH_COS = {"lungs": 0.5, "diaphragm": 0.5, "heart": 0.8}

#: Organs a stylus can dent: the soft ChainMail bodies. Bone, the heart (carried by the diaphragm, see
#: anatomy.heart_motion) and the stiff cartilages are felt but do not visibly give.
DENTABLE_IDS = ("lung_L", "lung_R", "diaphragm")
#: The lungs in the order of their coupler's combined mesh (``soft.LungCoupler``).
LUNG_IDS = ("lung_L", "lung_R")
#: The lungs' triangulation is fitted (``anatomy.triangulation_fit``) to the poses held from RV to TLC,
#: this fraction of the inspiratory capacity apart, in each of these breathing styles (the extremes a
#: pattern's style parameters reach), over at most FIT_ROUNDS rounds of probing and flipping.
FIT_STYLES = ({}, {"posture": "supine"}, {"paralysis": "left"}, {"paralysis": "right"},
              {"ribcage_share": 0.0}, {"ribcage_share": 1.0})
FIT_FRACTION_STEP = 0.05
FIT_ROUNDS = 4
#: The lungs' flips for the built-in thorax, written by ``ribcage fit-lungs``. Shipped rather than fitted on
#: each machine, so every machine breathes the same triangulation, and tuning the motion keeps it: refitted
#: after each such change, the greedy fit found a new set of flips, and each left some triangle turned over
#: that the fold guards could not turn back (upright at residual volume, after the paralysed domes' feedback
#: stopped winding up). Rewrite it with that command when the procedural geometry changes (the thorax then
#: fits its own meanwhile, and a test fails) or when the motion has moved far from what it was fitted to.
SHIPPED_LUNG_FLIPS = Path(__file__).with_name("lung_flips.txt")
#: Radius of the stylus tip's flat end, which presses the surface vertices under it.
PRESS_RADIUS_M = 0.004
#: Deepest dent the model takes; a stylus pushed further is felt (the force is clamped) but not followed.
MAX_DENT_M = 0.03


class Thorax:
    """A thorax breathing under a respiration pattern. See the module docstring for one frame's flow.

    ``fit_triangulation`` (the default) fits the lungs' edges to the motion before the first frame
    (``anatomy.triangulation_fit``): the built-in thorax takes the flips shipped in ``SHIPPED_LUNG_FLIPS``
    (unless ``use_shipped_flips`` is false), other geometry is fitted, a few minutes the first time, then
    cached. The thorax then probes the poses it breathes through, and the faces that came near turning over
    in them are watched every frame and mended (``anatomy.fold_guard``). Without it the lungs keep their
    generated faces, have no fold guard, and some of their triangles turn over beyond quiet breathing."""

    def __init__(self, organs: Mapping[str, Organ], materials: Mapping | None = None,
                 progress: Progress | None = None, fit_triangulation: bool = True,
                 use_shipped_flips: bool = True) -> None:
        report = progress or (lambda message, fraction: None)
        self.organs: dict[str, Organ] = dict(organs)
        chosen = {**DEFAULT_MATERIALS, **(materials or {})}
        unknown = set(chosen) - set(DEFAULT_MATERIALS)
        if unknown:
            raise ValueError(f"materials: unknown tissue {min(unknown)!r}; known: {sorted(DEFAULT_MATERIALS)}")
        self._lock = threading.RLock()
        report("rib hinges", 0.0)
        self.cage = RibCage(self.organs)
        self.rigid_ids = tuple(i for i, o in self.organs.items()
                               if o.group in ("ribs", "sternum", "spine", "airway"))
        self.deformable_ids = tuple(i for i in self.organs if i not in self.rigid_ids)

        report("cartilages", 0.1)
        self.cartilages = CartilageCoupler(self.organs, chosen["cartilages"])
        self.sheets = SheetSkins(self.organs)
        report("diaphragm", 0.3)
        self.diaphragm = DiaphragmCoupler(self.organs["diaphragm"], self.organs, chosen["diaphragm"])
        report("lungs", 0.5)
        wall_ids = [i for i, o in self.organs.items() if o.group in ("ribs", "cartilages", "intercostals", "sternum")]
        rest = {i: o.vertices for i, o in self.organs.items()}
        faces = {i: o.faces for i, o in self.organs.items()}
        self._wall = CarrierSpace.of(wall_ids, rest, faces)
        self.heart = _heart_on(self.organs["heart"], self.organs["diaphragm"])
        self._xiphoid_centre = self.organs["xiphoid"].vertices.mean(axis=0)
        # The lungs rest on the diaphragm and on the heart: one carrier space holds both.
        self._floor = CarrierSpace.of(["diaphragm", "heart"], rest, faces)
        self._lung_material = chosen["lungs"]
        self._gather_heart_obstacles()
        self._guards = {organ: OrganGuard(organ, coupler, log) for organ, coupler in
                        (("cartilages", self.cartilages), ("diaphragm", self.diaphragm))}
        fit_key = self._lung_fit_key(chosen, use_shipped_flips) if fit_triangulation else None
        # Of the generated meshes, before any flip: the key ``SHIPPED_LUNG_FLIPS`` must carry to be used.
        self.lung_mesh_key = triangulation_fit.mesh_key(self._rest_arrays(), self._fit_context(chosen))
        cached = triangulation_fit.cached_fit(fit_key) if fit_key else None
        shipped = (triangulation_fit.read_shipped_flips(SHIPPED_LUNG_FLIPS, self.lung_mesh_key)
                   if fit_key and use_shipped_flips and cached is None else None)
        self.heart_fold_guard: FoldGuard | None = None
        self.imprint_fold_guard: FoldGuard | None = None
        flips = cached[0] if cached else shipped
        if flips:
            self._set_lung_faces(triangulation_fit.apply_flips(Combined.of(self.organs, LUNG_IDS).faces, flips))
        self.lung_flips: tuple[triangulation_fit.EdgeFlip, ...] = tuple(flips or ())
        self._build_lungs()
        self._exaggeration = 1.0
        self.time = 0.0
        self._held_fraction: float | None = None
        self._held_steady = False
        self._descents_m = (0.0, 0.0)
        self._presses: dict[str, Press] = {}
        self._feedback_ml = 0.0
        self.pattern = patterns.make_pattern("quiet")
        self._positions: dict[str, np.ndarray] = {}
        self._poses: dict[str, RigidPose] = {}
        report("calibrating the diaphragm", 0.6)
        self._roll_per_descent = self.diaphragm.roll_per_descent()
        self._calibrate()
        if fit_key and cached is None:
            if shipped is None:
                flips, poses = self._fitted_lung_flips(report)
            else:
                flips, poses = shipped, self._probe_poses(report, 0)
            self.lung_flips = tuple(flips)
            meshes = {"lungs": (self.lungs.mesh.vertices, self.lungs.mesh.faces),
                      **{i: (self.organs[i].vertices, self.organs[i].faces) for i in ("diaphragm", "heart")}}
            cached = (flips, {name: watched_faces(*meshes[name], poses[name], WATCH_COS[name]) for name in meshes})
            triangulation_fit.store_fit(fit_key, self.lung_flips, cached[1])
        if cached:
            self._watch_folds(cached[1])
        self._solve(self.pattern.volume_above_frc_ml(0.0), settle=True)
        if self.faults:
            # A model that cannot hold its rest shape is broken, not having a bad moment: refuse it.
            raise RuntimeError(f"the thorax failed numerically while calibrating: {', '.join(self.faults)} "
                               f"(see the warnings logged by {log.name})")
        report("ready", 1.0)

    def _build_lungs(self) -> None:
        """The lungs' coupler, the wall rows it reads, its guard and the lungs' rest volumes, from the
        lungs' current faces (rebuilt when the triangulation is fitted)."""
        rest = {i: o.vertices for i, o in self.organs.items()}
        self.lungs = LungCoupler(self.organs, self._wall, self._wall.stack(rest), self._floor,
                                 self._floor.stack(rest), self.organs["heart"], self._lung_material, BINDING_REACH_M)
        self.diaphragm.hold_piston_near(self.lungs.held_costal_points(self.diaphragm.PISTON_DESCENT_M))
        # The lungs read only the wall vertices their bindings and glide paths touch; posing just those
        # spares most of the ribs' vertices every frame, and the rest stay NaN so a stray read fails loudly.
        needed = self.lungs.wall_rows
        bone_rows, bone_points = [], []
        self._wall_soft_rows = {}
        for k, organ_id in enumerate(self._wall.ids):
            start, stop = self._wall.offsets[k], self._wall.offsets[k + 1]
            rows = needed[(needed >= start) & (needed < stop)]
            if organ_id in self.rigid_ids:
                bone_rows.append(rows)
                bone_points.append((organ_id, self.organs[organ_id].vertices[rows - start]))
            else:
                self._wall_soft_rows[organ_id] = (rows, rows - start)
        self._wall_bones = RigidRows.of(bone_points)
        self._wall_bone_rows = np.concatenate(bone_rows) if bone_rows else np.zeros(0, dtype=np.int64)
        self._wall_positions = np.full((int(self._wall.offsets[-1]), 3), np.nan)
        # Every lung vertex near the heart that is not bound to it or anchored may press into it, and so may
        # the chest wall and the airway (after the lungs in ``_pressing``, the points it is given).
        heart = self.organs["heart"]
        lung_count = len(self.lungs.mesh.vertices)
        loose = np.setdiff1d(np.arange(lung_count), np.concatenate([self.lungs.on_heart, self.lungs.fixed]))
        self._pressing = np.vstack([self.lungs.mesh.vertices, self._heart_obstacles_rest])
        give = np.clip((1.0 - self.heart.share) / IMPRINT_TAPER_SHARE, 0.0, 1.0)
        self.heart_dent = HeartDent.build(self._pressing, np.concatenate([loose, lung_count + np.arange(
            len(self._heart_obstacles_rest))]), heart.vertices, heart.faces, give, HEART_DENT_REACH_M)
        # Each soft body's step is guarded: a failure in one holds that organ and the rest breathes on.
        self._guards["lungs"] = OrganGuard("lungs", self.lungs, log)
        self._lung_faces = {side: np.ascontiguousarray(self.organs[f"lung_{side}"].faces, dtype=np.int64)
                            for side in "LR"}
        self._rest_volume_ml = {side: self._lung_volume_ml(side, self.organs[f"lung_{side}"].vertices) for side in "LR"}

    def _gather_heart_obstacles(self) -> None:
        """The chest-wall and airway points that may come within ``HEART_DENT_REACH_M`` of the heart: the
        bones' surfaces near it sampled every ``HEART_OBSTACLE_SPACING_M`` (posed together each frame), then
        the soft organs' vertices near it (rows of their deformed positions). ``HeartDent.build`` keeps
        those that lie within reach at rest."""
        heart = self.organs["heart"]
        index = TriangleIndex(heart.vertices, heart.faces, cell=SEARCH_CELL_M)
        bones, soft = [], {}
        for organ_id, organ in self.organs.items():
            if organ.group not in HEART_OBSTACLE_GROUPS:
                continue
            if organ_id not in self.rigid_ids:
                near = np.flatnonzero(index.closest_far(organ.vertices, HEART_DENT_REACH_M)[2] >= 0)
                if len(near):
                    soft[organ_id] = near
                continue
            # A triangle with a point within reach has a corner within reach and an edge of it.
            faces = np.asarray(organ.faces, dtype=np.int64)
            longest = float(longest_edges(organ.vertices, faces).max())
            found = index.closest_far(organ.vertices, HEART_DENT_REACH_M + longest)[2] >= 0
            faces = faces[found[faces].any(axis=1)]
            if not len(faces):
                continue
            used, local = np.unique(faces, return_inverse=True)
            bones.append((organ_id, surface_samples(organ.vertices[used], local.reshape(-1, 3),
                                                    HEART_OBSTACLE_SPACING_M)))
        self._heart_obstacle_bones = RigidRows.of(bones)
        self._heart_obstacle_soft_rows = soft
        soft_rest = [self.organs[organ_id].vertices[rows] for organ_id, rows in soft.items()]
        self._heart_obstacles_rest = np.vstack([self._heart_obstacle_bones.points, *soft_rest])

    def _lung_fit_key(self, materials: Mapping, use_shipped_flips: bool) -> str:
        """What the lungs' flips and the fold guards' watch lists depend on (``triangulation_fit.fit_key``)."""
        return triangulation_fit.fit_key(self._rest_arrays(), f"{self._fit_context(materials)} {use_shipped_flips}")

    def _rest_arrays(self) -> list[np.ndarray]:
        return [a for i in sorted(self.organs) for a in (self.organs[i].vertices, self.organs[i].faces)]

    @staticmethod
    def _fit_context(materials: Mapping) -> str:
        return f"{sorted(materials.items())} {FIT_STYLES} {FIT_FRACTION_STEP} {FIT_ROUNDS}"

    def _fitted_lung_flips(self, report: Progress) -> tuple[list, dict[str, np.ndarray]]:
        """Rounds of probing and flipping. A round's flips change the blend that carries the lungs' free
        vertices, so each round is judged by the next round's probe, and the best triangulation seen is kept.
        Returns its flips and the probed poses with it (:meth:`_probe_poses`)."""
        # Region ids made distinct per lung, so no flip could ever join the two.
        regions = np.concatenate([_face_regions(self.organs[i]) + 1000 * k for k, i in enumerate(LUNG_IDS)])
        original = self.lungs.mesh.faces.copy()
        flips: list = []
        best = (None, [], None)
        for round_ in range(FIT_ROUNDS + 1):
            poses = self._probe_poses(report, round_)
            over = triangulation_fit.turned_over(self.lungs.mesh.vertices, poses["lungs"], self.lungs.mesh.faces)
            count = int(over.sum())
            if best[0] is None or count < best[0]:
                best = (count, list(flips), poses)
            log.info("lung triangulation fit: %d flips, %d turned-over (pose, face) pairs", len(flips), count)
            if count == 0 or round_ == FIT_ROUNDS:
                break
            report(f"flipping the lungs' edges where {count} triangle poses turn over (round {round_ + 1})",
                   0.65 + 0.3 * min(1.0, (round_ + 1) / (FIT_ROUNDS + 1)))
            faces, new, _, _ = triangulation_fit.fit_flips(self.lungs.mesh.vertices, self.lungs.mesh.faces,
                                                          poses["lungs"], regions, over)
            if not new:
                break
            flips += new
            self._use_lung_faces(faces)
        # Rebuilt even when the last round was the best: the probes left their walk starts in the heart's
        # imprint tracker, and a thorax built from the cached fit, which has none, then breathed differently
        # (two heart vertices 0.18 mm apart after a sigh with the left side paralysed).
        self._use_lung_faces(triangulation_fit.apply_flips(original, best[1]))
        return best[1], best[2]

    def _probe_poses(self, report: Progress, round_: int) -> dict[str, np.ndarray]:
        """(K, N, 3) the lungs' (combined), the diaphragm's and the heart's vertices (as carried, before the
        lungs' imprint), held at fractions from RV to TLC in each of ``FIT_STYLES``."""
        poses: dict[str, list] = {"lungs": [], "diaphragm": [], "heart": []}
        for k, style in enumerate(FIT_STYLES):
            report(f"fitting the lungs' triangulation (round {round_ + 1}, style {k + 1} of {len(FIT_STYLES)})",
                   0.65 + 0.3 * min(1.0, (round_ * len(FIT_STYLES) + k) / ((FIT_ROUNDS + 1) * len(FIT_STYLES))))
            self.pattern = patterns.make_pattern("quiet", **style)
            volumes = self.pattern.volumes
            self._reset_bodies()
            self._feedback_ml = 0.0
            low = -volumes.erv_ml / volumes.ic_ml
            for fraction in np.append(np.arange(low, 1.0, FIT_FRACTION_STEP), 1.0):
                self._solve(float(fraction) * volumes.ic_ml, settle=True)
                poses["lungs"].append(self.lungs.body.positions.copy())
                poses["diaphragm"].append(self._deformable["diaphragm"].copy())
                poses["heart"].append(self._carried_heart.copy())
        self.pattern = patterns.make_pattern("quiet")
        self._reset_bodies()
        self._feedback_ml = 0.0
        return {name: np.stack(each) for name, each in poses.items()}

    def _watch_folds(self, watches: Mapping[str, np.ndarray]) -> None:
        """Guard the lungs, the diaphragm and the heart (as carried, and with the lungs' imprint) against folds
        at the ``watches`` faces (``anatomy.fold_guard``; a body missing from ``watches`` is not guarded)."""
        if "lungs" in watches:
            self.lungs.watch_folds(watches["lungs"])
        if "diaphragm" in watches:
            self.diaphragm.watch_folds(watches["diaphragm"])
        if "heart" in watches:
            heart = self.organs["heart"]
            # Its underside rides the diaphragm and stays there, so the diaphragm never enters it.
            movable, free = self.heart.share < 1.0, np.full(len(heart.vertices), np.inf)
            self.heart_fold_guard = FoldGuard.build(heart.vertices, heart.faces, watches["heart"], movable, free)
            # The lungs' imprint is mended where it moved the heart (each frame's ``HeartDent.last_faces``),
            # the probes' poses being no guide to it: they depend on the path to a pose, and a face they
            # never saw below 0.65 turned over at residual volume. The carried heart's fragile faces stay
            # watched: a sliver among them (one edge 0.85 mm) turned over, sunk unevenly by under 1 mm. A guard
            # of its own, as each guard's rotation tracker starts from its last pose: carried, or imprinted.
            self.imprint_fold_guard = FoldGuard.build(heart.vertices, heart.faces, watches["heart"], movable, free)

    def _set_lung_faces(self, faces: np.ndarray) -> None:
        """Give the lungs ``faces``: the combined mesh's (``soft.Combined`` of ``LUNG_IDS``), same vertices."""
        first = 0
        offset = 0
        for organ_id in LUNG_IDS:
            organ = self.organs[organ_id]
            own = faces[first:first + len(organ.faces)] - offset
            self.organs[organ_id] = dataclasses.replace(organ, faces=own.astype(organ.faces.dtype))
            first += len(organ.faces)
            offset += len(organ.vertices)

    def _use_lung_faces(self, faces: np.ndarray) -> None:
        """:meth:`_set_lung_faces`, then rebuild and recalibrate what depends on them."""
        self._set_lung_faces(faces)
        self._build_lungs()
        self._calibrate()

    # ---------------------------------------------------------------------------------------------
    # Driving

    def set_pattern(self, name: str, **params) -> None:
        """Breathe with pattern ``name`` (``anatomy.patterns.PATTERN_IDS``); resumes after set_inspiration."""
        pattern = patterns.make_pattern(name, **params)
        with self._lock:
            if _style(pattern) != _style(self.pattern):
                # The feedback is the model's volume error in the old style, wound to its limit where a
                # paralysed side cannot make its share. Carried from the right side paralysed at f = -0.174
                # to all of a breath on the diaphragm, it held both domes 100 mm up at residual volume and
                # four right-lung triangles folded.
                self._feedback_ml = 0.0
            self.pattern = pattern
            self._held_fraction = None
            self._held_steady = False

    @property
    def holding(self) -> bool:
        return self._held_fraction is not None

    @property
    def held_steady(self) -> bool:
        """Whether the held pose has settled, so that ``advance`` leaves it as it is (``HELD_STEADY_M``)."""
        return self._held_steady

    def set_inspiration(self, fraction: float) -> None:
        """Hold the breath at ``fraction`` of the inspiratory capacity: 0 is FRC, 1 is TLC, and negative
        values go below FRC down to residual volume at -ERV/IC."""
        volumes = self.pattern.volumes
        if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not math.isfinite(fraction):
            raise ValueError(f"set_inspiration: fraction must be a finite number, got {fraction!r}")
        low = -volumes.erv_ml / volumes.ic_ml
        if not low - 1e-12 <= fraction <= 1.0 + 1e-12:
            raise ValueError(f"set_inspiration: fraction {fraction!r} is out of range; allowed {low:.3f} (RV) to 1 (TLC)")
        with self._lock:
            self._held_fraction = float(fraction)
            self._held_steady = False
            # From the last volume, within this pattern's range (the last pattern's may have been wider).
            start = float(np.clip(self._target_above_frc_ml, -volumes.erv_ml, volumes.ic_ml))
            target = float(fraction) * volumes.ic_ml
            steps = max(1, math.ceil(abs(target - start) / (HOLD_STEP * volumes.ic_ml) - 1e-9))
            walk = np.linspace(start, target, steps + 1)[1:]
            # A frame per step on the way, as breathing takes them; the held volume itself is settled.
            for volume in walk[:-1]:
                self._solve(float(volume), settle=False)
            self._solve(float(walk[-1]), settle=True)

    def advance(self, dt: float) -> None:
        """Step the breathing by ``dt`` seconds (held poses stay put)."""
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt < 0:
            raise ValueError(f"advance: dt must be a finite number >= 0, got {dt!r}")
        with self._lock:
            if self._held_fraction is None:
                self.time += dt
                target = self.pattern.volume_above_frc_ml(self.time)
            elif self._held_steady:
                self._flow_ml_s = 0.0
                return
            else:
                target = self._held_fraction * self.pattern.volumes.ic_ml
            self._solve(target, settle=False, dt=dt)
            self._held_steady = self._held_fraction is not None and self._settled_at(target)

    def _settled_at(self, volume_above_frc_ml: float) -> bool:
        """Whether the next frame at this volume would change nothing worth showing (``HELD_STEADY_M``)."""
        descents = self._dome_descents_m(volume_above_frc_ml, self._rib_fraction_now)
        return (not self._presses and not self.faults
                and max(abs(a - b) for a, b in zip(descents, self._descents_m)) <= HELD_STEADY_M
                and all(guard.coupler.body.largest_displacement <= HELD_STEADY_M for guard in self._guards.values()))

    def _dome_descents_m(self, volume_above_frc_ml: float, rib_fraction: float) -> tuple[float, float]:
        """The left and right domes' descents for this volume: the diaphragm's part of it, with the volume
        feedback, over each side's calibrated areas (:meth:`_descent_m`), within ``MAX_DOME_DESCENT_M``."""
        needed = volume_above_frc_ml - self._rib_volume_ml(rib_fraction) + self._feedback_ml
        left, right = patterns.split_diaphragm_volume(self.pattern, needed)
        return self._descent_m("left", left), self._descent_m("right", right)

    def _dome_volume_ml(self, side: str, descent_m: float) -> float:
        """What a dome's descent adds to its side's lung (negative when it rises), by the calibrated areas."""
        if descent_m <= 0.0:
            return descent_m * self._tendon_area_ml_per_m[side]
        descents, volumes = self._dome_curves[side]
        return float(np.interp(descent_m, descents, volumes))

    def _descent_m(self, side: str, volume_ml: float) -> float:
        """The dome descent that adds ``volume_ml`` to its side's lung (:meth:`_dome_volume_ml` inverted),
        within ``MAX_DOME_DESCENT_M``."""
        if volume_ml <= 0.0:
            return float(max(volume_ml / self._tendon_area_ml_per_m[side], -MAX_DOME_DESCENT_M))
        descents, volumes = self._dome_curves[side]
        return float(np.interp(volume_ml, volumes, descents))

    def _diaphragm_reach_ml(self, sign: float) -> float:
        """The most diaphragmatic volume, of ``sign`` (+1 above FRC, -1 below), that still moves a dome the
        way it asks: past it every dome that moves with the diaphragm's part sits at ``MAX_DOME_DESCENT_M``,
        and only a paralysed one, which moves against it, would go on; or the tendon has tilted its most
        (``DiaphragmCoupler.MAX_ROLL_RAD``), past which the paralysed summit, rising on, drags the healthy one
        up with it (from 45.5 to 43.6 mm down between f = 0.143 and 0.2 with the left side paralysed).
        Found once per pattern: with one side paralysed the search took 0.65 ms of every frame."""
        pattern, reach = self._reach_ml.get(sign, (None, 0.0))
        if pattern is not self.pattern:
            reach = self._search_reach_ml(sign)
            self._reach_ml[sign] = (self.pattern, reach)
        return reach

    def _search_reach_ml(self, sign: float) -> float:
        shares = patterns.split_diaphragm_volume(self.pattern, sign)
        reach = max(abs(self._dome_volume_ml(side, sign * MAX_DOME_DESCENT_M)) / (sign * share)
                    for side, share in zip(("left", "right"), shares) if sign * share > 0)

        def roll(volume_ml: float) -> float:
            descents = [self._descent_m(side, sign * share * volume_ml)
                        for side, share in zip(("left", "right"), shares)]
            return abs(float(self._roll_per_descent @ np.array(descents)))

        if roll(reach) <= self.diaphragm.MAX_ROLL_RAD:
            return reach
        # The roll grows with the volume wherever it can reach the cap (the domes go opposite ways), and the
        # descents are piecewise linear in it: bisected to well under a millilitre.
        low, high = 0.0, reach
        for _ in range(40):
            middle = 0.5 * (low + high)
            low, high = (middle, high) if roll(middle) <= self.diaphragm.MAX_ROLL_RAD else (low, middle)
        return low

    # ---------------------------------------------------------------------------------------------
    # Touch: a stylus denting the soft organs

    def press(self, organ_id: str, point, displacement, key: str = "stylus",
              radius_m: float = PRESS_RADIUS_M) -> None:
        """Push the surface of a soft organ (``DENTABLE_IDS``) near ``point`` by ``displacement`` (m), from
        the next frame on, until :meth:`lift` with the same ``key``; a new press with that key replaces it.

        Both are in the displayed space (what :meth:`touch_surfaces` returns, exaggeration applied), as a
        stylus touches what the student sees; the dent is made in the model and shown exaggerated with the
        rest of the motion. A dent deeper than ``MAX_DENT_M`` is cut to it."""
        if organ_id not in DENTABLE_IDS:
            self._check_id(organ_id)
            raise ValueError(f"press: {organ_id!r} does not dent; dentable organs: {', '.join(DENTABLE_IDS)}")
        point = _vector3("point", point)
        displacement = _vector3("displacement", displacement)
        if isinstance(radius_m, bool) or not isinstance(radius_m, (int, float)) or not 0.0 < radius_m <= 0.05:
            raise ValueError(f"press: radius_m must be a number in (0, 0.05], got {radius_m!r}")
        depth = float(np.linalg.norm(displacement))
        with self._lock:
            e = self._exaggeration
            displacement = displacement / e
            if depth / e > MAX_DENT_M:
                displacement *= MAX_DENT_M / (depth / e)
            base = self._undented(organ_id)
            rest = self.organs[organ_id].vertices
            nearest = int(np.argmin(np.linalg.norm(rest + e * (base - rest) - point, axis=1)))
            # Back from the displayed space to the model's: remove the exaggerated part of the motion there.
            point = point - (e - 1.0) * (base[nearest] - rest[nearest])
            self._presses[str(key)] = Press(str(key), organ_id, point, displacement, float(radius_m))
            self._held_steady = False

    def lift(self, key: str = "stylus") -> None:
        """End the press made with ``key`` (nothing if there is none); relaxation then removes the dent."""
        with self._lock:
            self._presses.pop(str(key), None)
            self._held_steady = False

    @property
    def pressing(self) -> tuple[str, ...]:
        """Keys of the presses in force."""
        with self._lock:
            return tuple(self._presses)

    def touch_surfaces(self, organ_ids=None) -> dict[str, np.ndarray]:
        """Displayed vertices of organs as a stylus should feel them: the soft organs without any dent (a
        surface that fled the pressing tip would take the force away with it), the others as shown."""
        with self._lock:
            ids = self.organs if organ_ids is None else [self._check_id(i) for i in organ_ids]
            e = self._exaggeration
            surfaces = {}
            for organ_id in ids:
                rest = self.organs[organ_id].vertices
                now = self._undented(organ_id) if organ_id in DENTABLE_IDS else self._current(organ_id)
                surfaces[organ_id] = rest + e * (now - rest) if e != 1.0 else now.copy()
            return surfaces

    def _undented(self, organ_id: str) -> np.ndarray:
        if organ_id == "diaphragm":
            return self.diaphragm.base
        return self.lungs.base[self.lungs.mesh.slice(organ_id)]

    # ---------------------------------------------------------------------------------------------
    # The frame

    def _rib_fraction(self, volume_above_frc_ml: float) -> float:
        ribcage, _ = patterns.split_volume(self.pattern, volume_above_frc_ml)
        return kinematics.rib_angle_fraction(ribcage, self.pattern.volumes)

    def _pose_frame(self, rib_fraction: float, descent_left_m: float, descent_right_m: float) -> None:
        poses = self.cage.rib_poses(rib_fraction)
        sternum = self.cage.sternum_pose(poses)
        for organ_id in ("sternum_manubrium", "sternum_body", "xiphoid"):
            poses[organ_id] = sternum
        guards = self._guards
        guards["cartilages"].step(poses)
        deformable = dict(guards["cartilages"].positions())
        deformable.update(self.sheets.positions(poses, deformable))
        xiphoid = self._xiphoid_centre
        tendon, cone = self.diaphragm.carrier_poses(descent_left_m, descent_right_m,
                                                    float(sternum.apply(xiphoid[None])[0, 1] - xiphoid[1]))
        presses = list(self._presses.values())
        guards["diaphragm"].step(tendon, poses, deformable, [p for p in presses if p.organ_id == "diaphragm"],
                                 cone)
        deformable["diaphragm"] = guards["diaphragm"].positions()
        deformable["heart"] = self.heart.pose(self.organs["diaphragm"].vertices, deformable["diaphragm"])
        if self.heart_fold_guard is not None:
            self.heart_fold_guard.mend(deformable["heart"])
        # One buffer, rewritten in the same rows every frame; the rows no binding reads stay NaN.
        wall = self._wall_positions
        put_rows(wall, self._wall_bone_rows, self._wall_bones.pose(poses))
        for organ_id, (rows, local) in self._wall_soft_rows.items():
            wall[rows] = deformable[organ_id][local]
        floor = np.vstack([deformable["diaphragm"], deformable["heart"]])
        drop = None
        if cone is not tendon:
            # The floor space holds the diaphragm and then the heart, which takes no piston of its own.
            drop = np.concatenate([self.diaphragm.piston_drop(tendon, cone), np.zeros(len(deformable["heart"]))])
        guards["lungs"].step(wall, floor, [p for p in presses if p.organ_id != "diaphragm"], drop)
        deformable.update(guards["lungs"].positions())
        self._carried_heart = deformable["heart"]
        pressing, below = self._pressing_points(rib_fraction, descent_left_m, descent_right_m, poses, deformable)
        heart = self.heart_dent.imprint(pressing, self._carried_heart, below)
        if heart is not self._carried_heart and self.imprint_fold_guard is not None:
            self.imprint_fold_guard.mend(heart, also=self.heart_dent.last_faces)
        deformable["heart"] = heart
        self._poses = poses
        self._deformable = deformable
        self._tendon = tendon

    def _pressing_points(self, rib_fraction: float, descent_left_m: float, descent_right_m: float,
                         poses: Mapping[str, RigidPose],
                         deformable: Mapping[str, np.ndarray]) -> tuple[np.ndarray, int]:
        """The points that may press into the heart this frame (the lungs, then the chest wall and airway) and
        the row below which they do (past the lungs only when the wall may reach the heart)."""
        pressing = self._pressing
        start = 0
        for organ_id in LUNG_IDS:
            stop = start + len(deformable[organ_id])
            pressing[start:stop] = deformable[organ_id]
            start = stop
        # Only a dome risen above its FRC place, or ribs turned past it toward expiration, bring the heart and
        # the wall together: at FRC and above none of the wall is inside the carried heart, which sinks away
        # from it. Tracking its 50,000 points as the heart slid past them took the imprint from 0.4 to 2.1 ms
        # a frame of a quiet breath.
        if min(rib_fraction, descent_left_m, descent_right_m) >= 0.0:
            return pressing, start
        bones = self._heart_obstacle_bones
        stop = start + len(bones.points)
        pressing[start:stop] = bones.pose({carrier: poses.get(carrier, IDENTITY) for carrier in bones.carriers})
        for organ_id, rows in self._heart_obstacle_soft_rows.items():
            start, stop = stop, stop + len(rows)
            pressing[start:stop] = deformable[organ_id][rows]
        return pressing, len(pressing)

    def _solve(self, volume_above_frc_ml: float, settle: bool, dt: float = 0.0) -> None:
        fraction = self._rib_fraction(volume_above_frc_ml)
        previous = self._measured_above_frc_ml() if self._positions else 0.0
        fold_guards = [g for g in (self.lungs.fold_guard, self.diaphragm.fold_guard, self.heart_fold_guard,
                                   self.imprint_fold_guard) if g is not None]
        for guard in fold_guards:
            guard.rotation_tolerance = SETTLING_ROTATION_TOLERANCE if settle else ROTATION_TOLERANCE
        for _ in range(SETTLE_ITERATIONS if settle else 1):
            self._descents_m = self._dome_descents_m(volume_above_frc_ml, fraction)
            self._pose_frame(fraction, *self._descents_m)
            self._refresh_positions()
            error = volume_above_frc_ml - self._measured_above_frc_ml()
            # A stylus dent takes volume from a lung; the diaphragm must not descend to win it back (the
            # other lung and the whole cage would move for a press), so the correction waits while pressed.
            if not self._presses:
                self._feedback_ml += (1.0 if settle else VOLUME_FEEDBACK_GAIN) * error
            # No wind-up past the domes' reach: the shortfall cannot be made up there, and with one side
            # paralysed more of it only moved the paralysed dome the wrong way. Wound up to both domes' full
            # descent, it drove that dome to its own 100 mm limit, and the left-paralysed lungs held 651 ml
            # above FRC at f = 0.286 against 823 ml at f = 0.236 (now 646 against 602 ml, and 1,197 at TLC
            # against 895).
            asked = volume_above_frc_ml - self._rib_volume_ml(fraction)
            self._feedback_ml = min(max(self._feedback_ml, -self._diaphragm_reach_ml(-1.0) - asked),
                                    self._diaphragm_reach_ml(1.0) - asked)
            if settle and abs(error) < 2.0:
                break
        self._target_above_frc_ml = volume_above_frc_ml
        self._rib_fraction_now = fraction
        measured = self._measured_above_frc_ml()
        self._flow_ml_s = (measured - previous) / dt if dt > 0 else 0.0

    def _refresh_positions(self) -> None:
        # Rigid organs' vertices (62,000 on bone and airway) are computed only when asked for.
        self._positions = dict(self._deformable)
        self._volumes_ml = {side: self._lung_volume_ml(side, self._deformable[f"lung_{side}"]) for side in "LR"}

    def _current(self, organ_id: str) -> np.ndarray:
        if organ_id not in self._positions:
            self._positions[organ_id] = self._poses.get(organ_id, IDENTITY).apply(self.organs[organ_id].vertices)
        return self._positions[organ_id]

    # ---------------------------------------------------------------------------------------------
    # Calibration: what the rib cage alone adds to the lungs, and what a tendon descent adds.

    def _calibrate(self) -> None:
        self._rib_volume_per_fraction = 0.0
        self._tendon_area_ml_per_m = {"left": 1.0, "right": 1.0}
        self._piston_area_ml_per_m = {"left": 1.0, "right": 1.0}
        fraction_probe = 0.5
        self._pose_frame(fraction_probe, 0.0, 0.0)
        self._refresh_positions()
        self._rib_volume_per_fraction = self._measured_above_frc_ml() / fraction_probe
        # Each dome's area as a cone (a small descent from FRC) and as a piston (its whole stretch, beside the
        # other dome held where the piston starts).
        cone_m, piston_m = self.diaphragm.CONE_DESCENT_M, self.diaphragm.PISTON_DESCENT_M
        for side, start_m, probe_m, areas in (("left", 0.0, 0.01, self._tendon_area_ml_per_m),
                                               ("right", 0.0, 0.01, self._tendon_area_ml_per_m),
                                               ("left", cone_m, piston_m, self._piston_area_ml_per_m),
                                               ("right", cone_m, piston_m, self._piston_area_ml_per_m)):
            letter = "L" if side == "left" else "R"
            volumes = []
            for descent in (start_m, start_m + probe_m):
                if descent == 0.0:
                    volumes.append(self._rest_volume_ml[letter])
                    continue
                self._reset_bodies()
                self._pose_frame(0.0, descent if side == "left" else start_m,
                                 descent if side == "right" else start_m)
                self._refresh_positions()
                volumes.append(self._volumes_ml[letter])
            areas[side] = max((volumes[1] - volumes[0]) / probe_m, 1e3)
        self._reset_bodies()
        # Above FRC each dome's volume is piecewise linear in its descent: a cone, the piston, a cone again,
        # up to MAX_DOME_DESCENT_M.
        self._dome_curves = {}
        for side in ("left", "right"):
            cone, piston = self._tendon_area_ml_per_m[side], self._piston_area_ml_per_m[side]
            descents = np.minimum([0.0, cone_m, cone_m + piston_m, MAX_DOME_DESCENT_M], MAX_DOME_DESCENT_M)
            slopes = np.array([cone, piston, cone])
            self._dome_curves[side] = (descents, np.concatenate([[0.0], np.cumsum(slopes * np.diff(descents))]))
        self._reach_ml = {}

    def _reset_bodies(self) -> None:
        for guard in self._guards.values():
            guard.coupler.body.reset()
            guard.remember()

    def _rib_volume_ml(self, fraction: float) -> float:
        return self._rib_volume_per_fraction * fraction

    # ---------------------------------------------------------------------------------------------
    # Reading the model

    def positions(self, organ_id: str) -> np.ndarray:
        """(N, 3) current vertices of an organ (a copy)."""
        with self._lock:
            return self._current(self._check_id(organ_id)).copy()

    def pose(self, organ_id: str) -> tuple[np.ndarray, np.ndarray]:
        """(wxyz, position) of a rigid organ: current = R(wxyz) @ rest + position."""
        with self._lock:
            if self._check_id(organ_id) not in self.rigid_ids:
                raise ValueError(f"pose: {organ_id!r} is deformable; use positions()")
            pose = self._poses.get(organ_id, IDENTITY)
            return pose.wxyz(), pose.translation.copy()

    @property
    def exaggeration(self) -> float:
        return self._exaggeration

    @exaggeration.setter
    def exaggeration(self, value: float) -> None:
        low, high = EXAGGERATION_RANGE
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
            raise ValueError(f"exaggeration must be a number in [{low:g}, {high:g}], got {value!r}")
        self._exaggeration = float(value)

    def display_positions(self, organ_id: str) -> np.ndarray:
        """Positions with the display exaggeration applied to the motion from FRC (readouts never use it)."""
        with self._lock:
            rest = self.organs[self._check_id(organ_id)].vertices
            return rest + self._exaggeration * (self._current(organ_id) - rest)

    def display_pose(self, organ_id: str) -> tuple[np.ndarray, np.ndarray]:
        """(wxyz, position) of a rigid organ with its rotation angle and translation exaggerated."""
        with self._lock:
            if self._check_id(organ_id) not in self.rigid_ids:
                raise ValueError(f"display_pose: {organ_id!r} is deformable; use display_positions()")
            pose = self._poses.get(organ_id, IDENTITY)
            e = self._exaggeration
            rotation = rotation_matrix_from_vector(rotation_vector(pose.rotation) * e)
            # Keep the point that the true pose fixes (a rib's head) fixed under the exaggerated one too.
            pivot = _fixed_point(pose)
            translation = pivot - rotation @ pivot if pivot is not None else pose.translation * e
            return RigidPose(rotation, translation).wxyz(), translation

    def rib_rotation(self, side: str, number: int) -> tuple[float, float]:
        """(pump_deg, bucket_deg) of a rib relative to FRC, positive for inspiration (see ``kinematics``)."""
        if side not in kinematics.SIDES:
            raise ValueError(f"rib_rotation: side must be 'left' or 'right', got {side!r}")
        with self._lock:
            pose = self._poses.get(rib_id(side, number), IDENTITY)
            return kinematics.rib_rotation_components(side, pose.rotation)

    def readouts(self) -> dict:
        """What a physiology teacher would measure, from the deformed meshes (see the module docstring)."""
        with self._lock:
            volumes = self.pattern.volumes
            left, right = self._volumes_ml["L"], self._volumes_ml["R"]
            above = left + right - self._rest_volume_ml["L"] - self._rest_volume_ml["R"]
            excursion = self._excursions_mm()
            params = self.pattern.params
            rate = float(params.get("rate_bpm", 0.0) or 0.0)
            tidal = float(params.get("tidal_volume_ml", 0.0) or 0.0)
            return {
                "time_s": self.time,
                "pattern": self.pattern.name,
                "phase": "held" if self.holding else self.pattern.phase(self.time),
                "lung_volume_ml": left + right,
                "lung_volume_left_ml": left,
                "lung_volume_right_ml": right,
                "lung_volume_above_frc_ml": above,
                "target_volume_ml": volumes.frc_ml + self._target_above_frc_ml,
                "target_volume_above_frc_ml": self._target_above_frc_ml,
                "model_frc_volume_ml": self._rest_volume_ml["L"] + self._rest_volume_ml["R"],
                "flow_ml_s": self._flow_ml_s,
                "target_flow_ml_s": 0.0 if self.holding else self.pattern.flow_ml_s(self.time),
                "diaphragm_excursion_mm": excursion["tendon"],
                "diaphragm_excursion_left_mm": excursion["left"],
                "diaphragm_excursion_right_mm": excursion["right"],
                "pleural_pressure_cmh2o": physiology.pleural_pressure_cmh2o(above, self._flow_ml_s),
                "rib_fraction": self._rib_fraction_now,
                "rate_bpm": rate,
                "tidal_volume_ml": tidal,
                "minute_ventilation_l_min": rate * tidal / 1000.0,
                "exaggeration": self._exaggeration,
                "faults": self.faults,
            }

    @property
    def faults(self) -> tuple[str, ...]:
        """Organ groups in a burst of numerical failures (``anatomy.containment``): held at their last good
        state while they fail, and listed until they have recovered."""
        with self._lock:
            return tuple(organ for organ, guard in self._guards.items() if guard.faulted)

    def _excursions_mm(self) -> dict[str, float]:
        organ = self.organs["diaphragm"]
        now = self._positions["diaphragm"]

        def descent(indices) -> float:
            indices = np.asarray(indices)
            return float(1000.0 * (organ.vertices[indices, 2] - now[indices, 2]).mean())

        return {"tendon": descent(organ.vertex_sets["central_tendon"]),
                "left": descent(organ.vertex_sets["dome_left_apex"]),
                "right": descent(organ.vertex_sets["dome_right_apex"])}

    def _measured_above_frc_ml(self) -> float:
        return sum(self._volumes_ml[s] - self._rest_volume_ml[s] for s in "LR")

    def _lung_volume_ml(self, side: str, vertices: np.ndarray) -> float:
        return 1e6 * enclosed_volume(vertices, self._lung_faces[side])

    def _check_id(self, organ_id: str) -> str:
        if organ_id not in self.organs:
            close = difflib.get_close_matches(str(organ_id), list(self.organs), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"unknown organ id {organ_id!r}{hint}")
        return organ_id


def _face_regions(organ: Organ) -> np.ndarray:
    return np.zeros(len(organ.faces), dtype=np.int64) if organ.face_regions is None else organ.face_regions.astype(np.int64)


def _style(pattern: patterns.Pattern) -> tuple:
    """What of a pattern decides how the rib cage and the domes share a volume."""
    return pattern.ribcage_share, pattern.posture, pattern.paralysis, pattern.sex


def _heart_on(heart: Organ, diaphragm: Organ) -> HeartCarrier:
    """The heart carried by the diaphragm's thoracic surface (or, for a mesh without that vertex set, by
    its upward-facing triangles)."""
    faces = np.asarray(diaphragm.faces, dtype=np.int64)
    if "thoracic_surface" in diaphragm.vertex_sets:
        upper = np.zeros(len(diaphragm.vertices), dtype=bool)
        upper[np.asarray(diaphragm.vertex_sets["thoracic_surface"], dtype=np.int64)] = True
        faces = faces[upper[faces].all(axis=1)]
    else:
        tri = diaphragm.vertices[faces]
        faces = faces[np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0.0]
    try:
        return HeartCarrier.build(heart.vertices, heart.faces, diaphragm.vertices, faces)
    except ValueError as error:
        raise ValueError(f"organ {heart.id!r} cannot rest on organ {diaphragm.id!r}: {error}") from None


def _vector3(name: str, value) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise ValueError(f"press: {name} must be 3 finite numbers (m), got {value!r}")
    return array


def _fixed_point(pose: RigidPose) -> np.ndarray | None:
    """A point the pose leaves in place (on its rotation axis), or None for a pure translation."""
    vector = rotation_vector(pose.rotation)
    if np.linalg.norm(vector) < 1e-12:
        return None
    # Solve (I - R) p = t in the least-squares sense: exact for a rotation about a fixed axis.
    p, *_ = np.linalg.lstsq(np.eye(3) - pose.rotation, pose.translation, rcond=None)
    return p


def build_thorax(sex: str = "male", scale: float = 1.0, *, materials: Mapping | None = None,
                 progress: Progress | None = None) -> Thorax:
    """The procedural thorax, breathing quietly. ``progress(message, fraction)`` hears about long steps."""
    from .geometry import build_geometry

    report = progress or (lambda message, fraction: None)
    organs = build_geometry(sex=sex, scale=scale)
    return Thorax(organs, materials=materials, progress=report)


def refit_shipped_lung_flips(progress: Progress | None = None) -> Path:
    """Fit the built-in thorax's lungs to the present motion, with no shipped flips, and write the flips to
    ``SHIPPED_LUNG_FLIPS`` (``ribcage fit-lungs``). Returns the file's path."""
    from .geometry import build_geometry

    thorax = Thorax(build_geometry(), progress=progress, use_shipped_flips=False)
    note = (f"The lungs' edge flips for the built-in thorax ({len(thorax.lung_flips)}), fitted by `ribcage fit-lungs`\n"
            "(anatomy.triangulation_fit): each line 'a b c d' replaces the edge (a, b) of the lungs' combined\n"
            "mesh with (c, d). The key names the rest meshes and settings they were fitted for.")
    triangulation_fit.write_shipped_flips(SHIPPED_LUNG_FLIPS, thorax.lung_mesh_key, thorax.lung_flips, note)
    return SHIPPED_LUNG_FLIPS


def load_thorax(manifest_path, sex: str = "male", scale: float = 1.0, *, materials: Mapping | None = None,
                progress: Progress | None = None) -> Thorax:
    """A thorax whose organs come from the meshes a TOML manifest names (the rest stay procedural)."""
    from .manifest import load_geometry

    organs = load_geometry(manifest_path, sex=sex, scale=scale)
    return Thorax(organs, materials=materials, progress=progress)
