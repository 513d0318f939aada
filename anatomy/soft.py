"""The thorax's soft tissue: ChainMail bodies for the cartilages, the diaphragm and the lungs, and the
skinned intercostal sheets.

Each coupler turns the carriers' current poses and positions into one ``deform`` with all its sponsors
(the attachments), followed by relaxation under a small iteration budget. None of them knows about
time or patterns: the thorax decides where the carriers are.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from chainmail import RIGID, Body, Material

from .binding import CarrierSpace, SlidingContact, SurfaceBinding
from .cage import RigidPose
from .geometry.meshing import edges_of
from .geometry.spatial import TriangleIndex
from .organ import Organ

__all__ = [
    "DEFAULT_MATERIALS",
    "CartilageCoupler",
    "Combined",
    "DiaphragmCoupler",
    "HarmonicBlend",
    "LungCoupler",
    "Press",
    "SheetSkins",
    "VertexFollower",
]

#: Tissue limits as ratios of the rest offset (compression, stretch, shear). The diaphragm's are the 2008
#: thesis's defaults; costal cartilage bends but hardly stretches; lung is the softest.
DEFAULT_MATERIALS = {
    "diaphragm": Material(0.7, 1.1, 0.1),
    "cartilages": Material(0.9, 1.05, 0.1),
    "lungs": Material(0.6, 1.5, 0.3),
}

#: Relaxation sweeps per frame and how strongly each sweep pulls toward rest. The breathing itself is
#: carried by each body's base pose, so relaxation only has to bring departures from it (a stylus dent)
#: back; one sweep a frame at 60 Hz does that within a second or two. Every body here is held all round
#: by its attachments, so a weak pull lets held motion spread smoothly.
RELAX_SWEEPS = 1
RELAX_REST_PULL = 0.01
#: After a press is lifted the dent must be gone within about 2 s (120 frames), so a body that still
#: departs from its carrier by more than RECOVERING_M gets this many sweeps a frame, with a firmer pull.
RECOVERY_SWEEPS = 4
RECOVERY_REST_PULL = 0.05
RECOVERING_M = 1e-5


@dataclass(frozen=True)
class Press:
    """A stylus pressing one organ: the surface within ``radius_m`` of ``point`` is pushed by ``displacement``.

    The pressed vertices move together, like the flat end of a blunt tip, and ChainMail shapes the dent
    around them: each ring of neighbours follows as far as the tissue's shear limit requires, so the dent
    is a cone as wide as the tissue makes it (a soft lung's narrow, a stiffer sheet's wide). Attachments
    (wall and diaphragm bindings) near the tip let go, as the pleura lets the lung be pushed off the wall
    locally.
    """

    key: str
    organ_id: str
    point: np.ndarray
    displacement: np.ndarray
    radius_m: float


class PressedDeform:
    """One coupler's ``deform`` with stylus presses as soft sponsors, which yield to the attachments.

    A press the attachments cannot allow (pushing deeper than the tissue between can shear) would be a
    ChainMail conflict, and the conflict policy makes every sponsor give way, the attachments too: the
    diaphragm would leave the ribs. So a conflicting press is retried at half depth (up to
    ``HALVINGS`` times, then dropped for that frame), and each press remembers the depth share that
    worked and grows it again by ``REGROWTH`` a frame: the dent reaches the deepest the tissue allows within
    a few frames, and no attachment ever moves for it. At most ``HALVINGS + 1`` deforms run in a frame,
    and only while a press is too deep."""

    HALVINGS = 3
    REGROWTH = 1.25

    #: Attachments let go out to this many times the cone the tissue's shear limit implies.
    RELEASE_MARGIN = 1.5

    def __init__(self, body: Body, mesh: Combined, material: Material, locked: np.ndarray | None = None) -> None:
        self.body, self.mesh, self.locked = body, mesh, locked
        self.cone_per_depth = self.RELEASE_MARGIN / max(material.shear, 1e-3)
        self.shares: dict[str, float] = {}

    def __call__(self, sponsors: np.ndarray, targets: np.ndarray, base: np.ndarray, presses):
        self.shares = {p.key: self.shares.get(p.key, 1.0) for p in presses}
        for key in self.shares:
            self.shares[key] = min(1.0, self.shares[key] * self.REGROWTH)
        for _ in range(self.HALVINGS + 1 if presses else 1):
            scaled = [replace(p, displacement=self.shares[p.key] * p.displacement) for p in presses]
            rows, goals = _pressed(self.mesh, base, sponsors, targets, scaled, self.cone_per_depth, self.locked)
            result = self.body.deform(rows, goals, base=base)
            if not result.conflicts or not presses:
                return result
            self.shares = {key: 0.5 * share for key, share in self.shares.items()}
        # Still conflicting: show no dent this frame and start the next from the smaller share reached.
        return self.body.deform(sponsors, targets, base=base)


def _pressed(mesh: Combined, base: np.ndarray, sponsors: np.ndarray, targets: np.ndarray, presses,
             cone_per_depth: float, locked: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sponsors and targets with the presses added: released attachments dropped, pressed vertices added.

    ``locked`` rows (the rigid tendon) are never pressed or released: a dent there would pull the whole
    rigid region against its own attachments."""
    if not presses:
        return sponsors, targets
    keep = np.ones(len(sponsors), dtype=bool)
    pressed_rows, pressed_targets = [], []
    lockmask = np.zeros(len(base), dtype=bool)
    if locked is not None:
        lockmask[locked] = True
    for press in presses:
        part = mesh.slice(press.organ_id)
        rows = np.arange(part.start, part.stop)
        distance = np.linalg.norm(base[rows] - press.point, axis=1)
        rows, distance = rows[~lockmask[rows]], distance[~lockmask[rows]]
        depth = float(np.linalg.norm(press.displacement))
        released = rows[distance <= press.radius_m + cone_per_depth * depth]
        keep &= ~np.isin(sponsors, released)
        inside = distance <= press.radius_m
        if not inside.any():  # a tip smaller than the mesh spacing still presses the nearest vertex
            inside = distance == distance.min()
        pressed_rows.append(rows[inside])
        pressed_targets.append(base[rows[inside]] + press.displacement)
    rows = np.concatenate(pressed_rows)
    rows, first = np.unique(rows, return_index=True)
    goals = np.vstack(pressed_targets)[first]
    keep &= ~np.isin(sponsors, rows)
    return np.concatenate([sponsors[keep], rows]), np.vstack([targets[keep], goals])


@dataclass(frozen=True)
class Combined:
    """Several organs' meshes stacked into one ChainMail body (one ``deform`` for all their sponsors)."""

    ids: tuple[str, ...]
    offsets: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray

    @staticmethod
    def of(organs: Mapping[str, Organ], ids) -> Combined:
        ids = tuple(ids)
        offsets = np.zeros(len(ids) + 1, dtype=np.int64)
        for k, organ_id in enumerate(ids):
            offsets[k + 1] = offsets[k] + len(organs[organ_id].vertices)
        vertices = np.vstack([organs[i].vertices for i in ids])
        faces = np.vstack([np.asarray(organs[i].faces, dtype=np.int64) + offsets[k] for k, i in enumerate(ids)])
        return Combined(ids, offsets, vertices, faces)

    def slice(self, organ_id: str) -> slice:
        k = self.ids.index(organ_id)
        return slice(int(self.offsets[k]), int(self.offsets[k + 1]))

    def split(self, positions: np.ndarray) -> dict[str, np.ndarray]:
        return {organ_id: positions[self.slice(organ_id)] for organ_id in self.ids}


class VertexFollower:
    """Points that keep their rest offset from the nearest vertex of a (possibly deforming) carrier."""

    def __init__(self, points: np.ndarray, carrier_rest: np.ndarray) -> None:
        distance = np.linalg.norm(points[:, None, :] - carrier_rest[None, :, :], axis=2)
        self.nearest = np.argmin(distance, axis=1)
        self.offset = points - carrier_rest[self.nearest]

    def follow(self, carrier_positions: np.ndarray) -> np.ndarray:
        return carrier_positions[self.nearest] + self.offset


def _relax(body: Body, base=None, pressed: bool = False) -> None:
    # Sitting exactly on its base pose, a body has nothing to relax (the usual breathing frame).
    largest = body.largest_displacement
    if largest == 0.0:
        return
    if largest > RECOVERING_M and not pressed:
        body.relax(iterations=RECOVERY_SWEEPS, base=base, rest_pull=RECOVERY_REST_PULL)
    else:
        body.relax(iterations=RELAX_SWEEPS, base=base, rest_pull=RELAX_REST_PULL)


class CartilageCoupler:
    """All 24 costal cartilages in one body: rib ends on their ribs, 1-7 on the sternum, 8-10 joined to the
    cartilage above by struts (links, not sponsors, so the costal margin bends as one chain)."""

    def __init__(self, organs: Mapping[str, Organ], material: Material) -> None:
        ids = [i for i in organs if i.startswith("cartilage_")]
        self.mesh = Combined.of(organs, ids)
        struts = []
        sponsor_rows, carriers = [], []
        for organ_id in ids:
            organ = organs[organ_id]
            start = self.mesh.slice(organ_id).start
            for carrier, indices in organ.attachments.items():
                rows = np.asarray(indices, dtype=np.int64) + start
                if carrier in self.mesh.ids:
                    other = self.mesh.slice(carrier)
                    follower = VertexFollower(self.mesh.vertices[rows], self.mesh.vertices[other])
                    struts.append(np.column_stack([rows, follower.nearest + other.start]))
                else:
                    sponsor_rows.append(rows)
                    carriers += [carrier] * len(rows)
        edges = np.vstack([edges_of(self.mesh.faces)] + struts)
        self.body = Body.from_edges(self.mesh.vertices, edges, material)
        self.sponsors = np.concatenate(sponsor_rows)
        order = np.argsort(self.sponsors, kind="stable")
        self.sponsors = self.sponsors[order]
        carrier_of_sponsor = np.array(carriers)[order]
        self.carrier_rows = [(str(c), np.flatnonzero(carrier_of_sponsor == c)) for c in np.unique(carrier_of_sponsor)]
        self.last_result = None

    def step(self, poses: Mapping[str, RigidPose]) -> None:
        rest = self.mesh.vertices
        targets = np.empty((len(self.sponsors), 3))
        for carrier, rows in self.carrier_rows:
            targets[rows] = poses[carrier].apply(rest[self.sponsors[rows]])
        # No carrier pose: the cartilages' ends turn by a few degrees at most, well inside their shear limit,
        # so ChainMail itself bends them between the rib and the sternum.
        self.last_result = self.body.deform(self.sponsors, targets)
        _relax(self.body)

    def positions(self) -> dict[str, np.ndarray]:
        return self.mesh.split(self.body.positions)


class SheetSkins:
    """All intercostal sheets, each skinned between the two borders it spans: its edge rows ride on their
    ribs, cartilages or sternum, and row r of R sits at fraction r / (R - 1) of the way down, as built."""

    def __init__(self, organs: Mapping[str, Organ]) -> None:
        self.ids = tuple(i for i, o in organs.items() if o.group == "intercostals")
        edge_points, edge_carrier, top_of, bottom_of, blend, self.offsets = [], [], [], [], [], [0]
        edge_count = 0
        for organ_id in self.ids:
            organ = organs[organ_id]
            top = np.asarray(organ.vertex_sets["upper_edge"], dtype=np.int64)
            bottom = np.asarray(organ.vertex_sets["lower_edge"], dtype=np.int64)
            cols = len(top)
            rows = len(organ.vertices) // cols
            if rows * cols != len(organ.vertices) or not np.array_equal(top, np.arange(cols)):
                raise ValueError(f"{organ_id}: expected a row-major grid with its upper edge as row 0")
            carrier_of = {int(i): carrier for carrier, ix in organ.attachments.items() for i in np.asarray(ix)}
            edge = np.concatenate([top, bottom])
            edge_points.append(organ.vertices[edge])
            edge_carrier += [carrier_of[int(i)] for i in edge]
            column = np.tile(np.arange(cols), rows)
            top_of.append(edge_count + column)
            bottom_of.append(edge_count + cols + column)
            blend.append(np.repeat(np.linspace(0.0, 1.0, rows), cols))
            edge_count += 2 * cols
            self.offsets.append(self.offsets[-1] + len(organ.vertices))
        self.rest_edge = np.vstack(edge_points)
        self.top_of = np.concatenate(top_of)
        self.bottom_of = np.concatenate(bottom_of)
        self.blend = np.concatenate(blend)[:, None]
        carriers = np.array(edge_carrier)
        self.groups = []
        for carrier in np.unique(carriers):
            rows = np.flatnonzero(carriers == carrier)
            deforms = organs[carrier].group == "cartilages"
            follower = VertexFollower(self.rest_edge[rows], organs[carrier].vertices) if deforms else None
            self.groups.append((str(carrier), rows, follower))

    def positions(self, poses: Mapping[str, RigidPose], deformable: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        edge = np.empty_like(self.rest_edge)
        for carrier, rows, follower in self.groups:
            if follower is None:
                edge[rows] = poses[carrier].apply(self.rest_edge[rows])
            else:
                edge[rows] = follower.follow(deformable[carrier])
        every = (1.0 - self.blend) * edge[self.top_of] + self.blend * edge[self.bottom_of]
        return {organ_id: every[self.offsets[k]:self.offsets[k + 1]] for k, organ_id in enumerate(self.ids)}


class DiaphragmCoupler:
    """The diaphragm: a rigid central tendon driven down (and tilted when one side lags), the costal margin
    on the lower ribs, cartilages and xiphoid, the crura on the spine, and muscle deforming between."""

    #: Share of the mean descent the tendon's front is spared (it hinges down at the back).
    PITCH_SHARE = 0.6

    def __init__(self, organ: Organ, organs: Mapping[str, Organ], material: Material) -> None:
        self.organ = organ
        self.mesh = Combined.of({organ.id: organ}, (organ.id,))
        self.body = Body.from_mesh(organ.vertices, organ.faces, material)
        self.base = organ.vertices
        tendon = np.asarray(organ.vertex_sets["central_tendon"], dtype=np.int64)
        self.body.set_material(tendon, RIGID)
        attached = {carrier: np.asarray(ix, dtype=np.int64) for carrier, ix in organ.attachments.items()}
        taken = set(tendon.tolist())
        self.groups: list[tuple[str, np.ndarray, VertexFollower | None]] = []
        for carrier, indices in attached.items():
            indices = np.array([i for i in indices.tolist() if i not in taken], dtype=np.int64)
            taken.update(indices.tolist())
            if not len(indices):
                continue
            deforms = organs[carrier].group == "cartilages"
            follower = VertexFollower(organ.vertices[indices], organs[carrier].vertices) if deforms else None
            self.groups.append((carrier, indices, follower))
        self.tendon = tendon
        self._deform = PressedDeform(self.body, self.mesh, material, locked=tendon)
        self.sponsors = np.concatenate([tendon] + [g[1] for g in self.groups])
        # The breathing carrier (the base ChainMail measures from): the tendon's motion fades out across the
        # muscle to the margin's, so the flattening of the domes is not read as shear, and ChainMail handles
        # what departs from it (a pressing stylus, attachment mismatch).
        rim = np.concatenate([g[1] for g in self.groups])
        edges = edges_of(np.asarray(organ.faces, dtype=np.int64))
        # Each muscle vertex shares the margin motion of its nearest attachment along the muscle.
        _, nearest_rim = _graph_distance(organ.vertices, edges, rim)
        rim_row = np.full(len(organ.vertices), -1, dtype=np.int64)
        rim_row[rim] = np.arange(len(rim))
        self.nearest_rim_row = rim_row[nearest_rim]
        # Harmonic weights (1 on the tendon, 0 on the rim): the smoothest fade, so the muscle bends evenly
        # instead of folding where the tendon comes close to its attachment (behind the xiphoid).
        self.tendon_weight = _harmonic_weight(self.body.links, len(organ.vertices), tendon, rim)
        self.apex = {"left": np.asarray(organ.landmarks["dome_left_apex"], dtype=float),
                     "right": np.asarray(organ.landmarks["dome_right_apex"], dtype=float)}
        self.centre = np.asarray(organ.vertices[tendon], dtype=float).mean(axis=0)
        # The hinge line runs through the sternal attachment, in front of the tendon, so the tendon's front
        # descends a little, its centre by the commanded amount and its back by more.
        sternal = organ.attachments.get("xiphoid")
        front = organ.vertices[np.asarray(sternal)] if sternal is not None and len(sternal) else organ.vertices[tendon]
        self.hinge = np.array([0.5 * (self.apex["left"][0] + self.apex["right"][0]), float(front[:, 1].max()),
                               self.centre[2]])
        self.last_result = None

    def tendon_pose(self, descent_left_m: float, descent_right_m: float) -> RigidPose:
        """Rigid tendon pose that lowers each dome's summit by its side's amount (a paralysed side's is
        negative: it rises) while the tendon's front, held by the pericardium and the short sternal fibres,
        sinks by only part of the mean: the tendon hinges down at the back, as the domes' posterior slopes
        move most in life. Found as the small rotation about the left-right and antero-posterior axes plus
        the vertical sink that meets those three heights."""
        mean = 0.5 * (descent_left_m + descent_right_m)
        points = np.array([self.apex["left"], self.apex["right"], self.hinge])
        wanted = -np.array([descent_left_m, descent_right_m, (1.0 - self.PITCH_SHARE) * mean])
        # dz = sink + pitch (y - y_hinge) - roll (x - x_hinge), linear in (sink, pitch, roll).
        system = np.column_stack([np.ones(3), points[:, 1] - self.hinge[1], -(points[:, 0] - self.hinge[0])])
        sink, pitch, roll = np.linalg.solve(system, wanted)
        rotation = _rotation_y(roll) @ _rotation_x(pitch)
        return RigidPose(rotation, self.hinge - rotation @ self.hinge + np.array([0.0, 0.0, sink]))

    def step(self, tendon: RigidPose, poses: Mapping[str, RigidPose], deformable: Mapping[str, np.ndarray],
             presses=()):
        rest = self.organ.vertices
        rim_targets = []
        for carrier, indices, follower in self.groups:
            if follower is None:
                pose = poses.get(carrier)
                rim_targets.append(rest[indices] if pose is None else pose.apply(rest[indices]))
            else:
                rim_targets.append(follower.follow(deformable[carrier]))
        rim_targets = np.vstack(rim_targets)
        rim_rest = rest[self.sponsors[len(self.tendon):]]
        w = self.tendon_weight[:, None]
        base = rest + w * (tendon.apply(rest) - rest) + (1.0 - w) * (rim_targets - rim_rest)[self.nearest_rim_row]
        targets = np.vstack([tendon.apply(rest[self.tendon]), rim_targets])
        self.base = base
        self.last_result = self._deform(self.sponsors, targets, base, presses)
        _relax(self.body, base, pressed=bool(presses))

    def positions(self) -> np.ndarray:
        return self.body.positions


class LungCoupler:
    """Both lungs in one body. Their costal faces are bound to the inner chest wall, their bases to the
    diaphragm; the hila and the mediastinal faces away from the heart stay anchored. What lies between
    (the borders, the strips where one carrier's face meets another's, the face on the heart, the lowest
    strip of the mediastinal face that slides down as the dome descends) is carried by the harmonic
    blend of the sponsors' motion (:class:`HarmonicBlend`); ChainMail measures from that carrier, so a stylus dent stays within the lung's
    limits and relaxes back to it."""

    #: The lowest strip of each mediastinal face (above the lung's diaphragmatic face) is left free.
    SLIDING_STRIP_M = 0.04
    #: Width of the free strip of costal face next to the diaphragmatic face.
    RECESS_STRIP_M = 0.012
    #: Width of the free band between the part of the mediastinal face on the heart and the anchored rest.
    HEART_BAND_M = 0.04

    def __init__(self, organs: Mapping[str, Organ], wall: CarrierSpace, wall_rest: np.ndarray,
                 floor: CarrierSpace, floor_rest: np.ndarray, heart: Organ, material: Material,
                 reach_m: float) -> None:
        self.mesh = Combined.of(organs, ("lung_L", "lung_R"))
        self.body = Body.from_mesh(self.mesh.vertices, self.mesh.faces, material)
        rest = self.mesh.vertices
        costal, floor_rows, mediastinal, hilum = [], [], [], []
        for organ_id in self.mesh.ids:
            sets = organs[organ_id].vertex_sets
            start = self.mesh.slice(organ_id).start
            floor_here = np.asarray(sets["diaphragmatic"], dtype=np.int64) + start
            floor_rows.append(floor_here)
            costal.append(np.asarray(sets["costal"], dtype=np.int64) + start)
            hilum.append(np.asarray(sets["hilum"], dtype=np.int64) + start)
            here = np.asarray(sets["mediastinal"], dtype=np.int64) + start
            base_top = rest[floor_here, 2].max() if len(floor_here) else -np.inf
            mediastinal.append(here[rest[here, 2] > base_top + self.SLIDING_STRIP_M])
        diaphragmatic = np.unique(np.concatenate(floor_rows))
        costal = np.setdiff1d(np.unique(np.concatenate(costal)), diaphragmatic)
        # Where the costal face meets the diaphragmatic one the two carriers part (the wall rises, the dome
        # falls): a narrow strip of the costal face is left free to slide, as the lung slides into the recess.
        gap = np.linalg.norm(rest[costal][:, None, :] - rest[diaphragmatic][None, :, :], axis=2).min(axis=1)
        self.strip = costal[gap <= self.RECESS_STRIP_M]
        costal = costal[gap > self.RECESS_STRIP_M]
        taken = np.union1d(costal, diaphragmatic)
        mediastinal = np.setdiff1d(np.unique(np.concatenate(mediastinal + hilum)), taken)
        # The face resting on the heart is carried by the blend, not bound: the tendon takes the heart down by
        # the full excursion while the chest wall beside it rises, and binding both would tear the lung's
        # anterior border; so it slides along the heart. Well away from the heart the face is anchored.
        near_heart = _within(heart.vertices, heart.faces, rest[mediastinal], 0.004)
        on_heart = mediastinal[near_heart]
        off_heart = mediastinal[~near_heart]
        clear = np.linalg.norm(rest[off_heart][:, None, :] - rest[on_heart][None, :, :], axis=2).min(axis=1) \
            if len(on_heart) else np.full(len(off_heart), np.inf)
        fixed = off_heart[clear > self.HEART_BAND_M]
        self.costal, self.diaphragmatic, self.fixed = costal, diaphragmatic, fixed
        self.costal_binding = SurfaceBinding.bind(rest[costal], wall, wall_rest, reach_m)
        self.floor_binding = SurfaceBinding.bind(rest[diaphragmatic], floor, floor_rest, reach_m)
        self.strip_contact = SlidingContact(rest[self.strip], wall, wall_rest, reach_m)
        everything = np.concatenate([costal, diaphragmatic, fixed])
        self._order = np.argsort(everything, kind="stable")
        self.sponsors = everything[self._order]
        # The free vertices' carrier: the harmonic blend of the sponsors' motion, so the breathing shape never
        # depends on the path taken to it and the relaxation pulls any dent back toward it.
        free = np.setdiff1d(np.arange(len(rest)), self.sponsors)
        self.free = free
        self.blend = HarmonicBlend.solve(rest, self.mesh.faces, free, self.sponsors, self.mesh)
        self.base = rest
        self._deform = PressedDeform(self.body, self.mesh, material)
        self.last_result = None

    def targets(self, wall_positions: np.ndarray, floor_positions: np.ndarray) -> np.ndarray:
        parts = np.vstack([self.costal_binding.follow(wall_positions), self.floor_binding.follow(floor_positions),
                           self.mesh.vertices[self.fixed]])
        return parts[self._order]

    def step(self, wall_positions: np.ndarray, floor_positions: np.ndarray, presses=()) -> None:
        rest = self.mesh.vertices
        targets = self.targets(wall_positions, floor_positions)
        motion = targets - rest[self.sponsors]
        base = rest.copy()
        base[self.sponsors] = targets
        base[self.free] += self.blend.motion(motion, len(self.free))
        base[self.strip] = self.strip_contact.place(base[self.strip], wall_positions)
        self.base = base
        self.last_result = self._deform(self.sponsors, targets, base, presses)
        _relax(self.body, base, pressed=bool(presses))

    def positions(self) -> dict[str, np.ndarray]:
        return self.mesh.split(self.body.positions)


def _within(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, distance_m: float) -> np.ndarray:
    """Boolean mask of ``points`` within ``distance_m`` of the triangle mesh."""
    distance, _, face = TriangleIndex(vertices, np.asarray(faces), cell=max(distance_m, 1e-9)).closest(points, distance_m)
    return (face >= 0) & (distance <= distance_m)


@dataclass(frozen=True)
class HarmonicBlend:
    """Free vertices carried by the harmonic interpolation of their organ's sponsors' motion.

    Each free vertex moves by the weighted mean of the motion of the sponsors bordering the free region,
    with the weights of the graph Laplace equation (edge weights 1 / rest length): the smoothest field
    that meets the sponsors, so a free region squeezed between carriers that part or close (the face on
    the heart between the rising dome and the wall) shares the squeeze over its whole extent instead of
    folding where the nearest sponsors change. Solved once at rest, per organ, as dense weights on the
    bordering sponsors only (a few hundred), so a frame costs one small matrix product per lung."""

    free_rows: tuple[np.ndarray, ...]
    """Per organ: rows into the free set."""
    sponsor_rows: tuple[np.ndarray, ...]
    """Per organ: rows into the sponsor set of the sponsors bordering the free region."""
    weights: tuple[np.ndarray, ...]
    """Per organ: (free, bordering) weights; each row sums to 1."""

    @staticmethod
    def solve(rest: np.ndarray, faces: np.ndarray, free: np.ndarray, sponsors: np.ndarray,
              mesh: Combined) -> HarmonicBlend:
        edges = edges_of(faces)
        conductance = 1.0 / np.maximum(np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1), 1e-9)
        a = np.concatenate([edges[:, 0], edges[:, 1]])
        b = np.concatenate([edges[:, 1], edges[:, 0]])
        g = np.concatenate([conductance, conductance])
        degree = np.bincount(a, weights=g, minlength=len(rest))
        sponsor_row = np.full(len(rest), -1, dtype=np.int64)
        sponsor_row[sponsors] = np.arange(len(sponsors))
        free_rows, sponsor_rows, weights = [], [], []
        for organ_id in mesh.ids:
            part = mesh.slice(organ_id)
            here = np.flatnonzero((free >= part.start) & (free < part.stop))
            local = np.full(len(rest), -1, dtype=np.int64)
            local[free[here]] = np.arange(len(here))
            inner = (local[a] >= 0) & (local[b] >= 0)
            laplacian = np.zeros((len(here), len(here)))
            laplacian[np.arange(len(here)), np.arange(len(here))] = degree[free[here]]
            np.add.at(laplacian, (local[a[inner]], local[b[inner]]), -g[inner])
            border = (local[a] >= 0) & (sponsor_row[b] >= 0)
            bordering = np.unique(b[border])
            column = np.full(len(rest), -1, dtype=np.int64)
            column[bordering] = np.arange(len(bordering))
            coupling = np.zeros((len(here), len(bordering)))
            np.add.at(coupling, (local[a[border]], column[b[border]]), g[border])
            free_rows.append(here)
            sponsor_rows.append(sponsor_row[bordering])
            weights.append(np.linalg.solve(laplacian, coupling))
        return HarmonicBlend(tuple(free_rows), tuple(sponsor_rows), tuple(weights))

    def motion(self, sponsor_motion: np.ndarray, n_free: int) -> np.ndarray:
        """(n_free, 3) motion of the free vertices given the sponsors' motion (k, 3)."""
        out = np.zeros((n_free, 3))
        for rows, bordering, weights in zip(self.free_rows, self.sponsor_rows, self.weights):
            moved = sponsor_motion[bordering]
            # Three matrix-vector products beat one (F, B) @ (B, 3) product: BLAS handles a 3-column
            # right-hand side poorly (measured about 2x).
            for axis in range(3):
                out[rows, axis] = weights @ np.ascontiguousarray(moved[:, axis])
        return out


def _rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation_y(angle: float) -> np.ndarray:
    # Positive turns carry +X toward -Z (the subject's right side down).
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _harmonic_weight(links: np.ndarray, n: int, ones: np.ndarray, zeros: np.ndarray, sweeps: int = 4000,
                     tolerance: float = 1e-6) -> np.ndarray:
    """Solve the graph Laplace equation with w = 1 on ``ones`` and w = 0 on ``zeros`` (Jacobi, vectorised);
    ``links`` (L, 2) holds every link in both directions."""
    w = np.zeros(n)
    w[ones] = 1.0
    fixed = np.zeros(n, dtype=bool)
    fixed[ones] = True
    fixed[zeros] = True
    rows, neighbours = links[:, 0], links[:, 1]
    degree = np.bincount(rows, minlength=n).astype(float)
    has_neighbours = degree > 0
    for _ in range(sweeps):
        mean = np.bincount(rows, weights=w[neighbours], minlength=n)
        mean[has_neighbours] /= degree[has_neighbours]
        update = np.where(fixed | ~has_neighbours, w, mean)
        if np.abs(update - w).max() < tolerance:
            w = update
            break
        w = update
    return w


def _graph_distance(vertices: np.ndarray, edges: np.ndarray, sources: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shortest edge-path length from every vertex to the nearest of ``sources``, and which source that is."""
    import heapq

    n = len(vertices)
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    neighbours: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for (a, b), length in zip(edges.tolist(), lengths.tolist()):
        neighbours[a].append((b, length))
        neighbours[b].append((a, length))
    distance = np.full(n, np.inf)
    owner = np.full(n, -1, dtype=np.int64)
    heap = []
    for s in np.asarray(sources).tolist():
        distance[s] = 0.0
        owner[s] = s
        heap.append((0.0, s))
    heapq.heapify(heap)
    while heap:
        d, i = heapq.heappop(heap)
        if d > distance[i]:
            continue
        for j, length in neighbours[i]:
            if d + length < distance[j]:
                distance[j] = d + length
                owner[j] = owner[i]
                heapq.heappush(heap, (d + length, j))
    unreached = ~np.isfinite(distance)
    distance[unreached] = distance[~unreached].max() if (~unreached).any() else 0.0
    owner[unreached] = np.asarray(sources)[0]
    return distance, owner
