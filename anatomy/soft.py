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
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from chainmail import RIGID, Body, Material

from .binding import CarrierSpace, SurfaceBinding
from .cage import IDENTITY, RigidPose
from .fold_guard import FoldGuard
from .geometry.meshing import edges_of
from .geometry.spatial import TriangleIndex
from .harmonic import HarmonicBlend, RigidGroupBlend, harmonic_solve
from .organ import Organ
from .pleural_slide import PleuralSlide
from .rigid_rows import RigidRows
from .rows import put_rows, take_rows

__all__ = [
    "DEFAULT_MATERIALS",
    "CartilageCoupler",
    "Combined",
    "DiaphragmCoupler",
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
        return take_rows(carrier_positions, self.nearest) + self.offset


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
        struts = np.vstack(struts) if struts else np.zeros((0, 2), dtype=np.int64)
        self.body = Body.from_edges(self.mesh.vertices, np.vstack([edges_of(self.mesh.faces), struts]), material)
        self.sponsors = np.concatenate(sponsor_rows)
        order = np.argsort(self.sponsors, kind="stable")
        self.sponsors = self.sponsors[order]
        carrier_of_sponsor = np.array(carriers)[order]
        self.carrier_rows = [(str(c), np.flatnonzero(carrier_of_sponsor == c)) for c in np.unique(carrier_of_sponsor)]
        # The ends ride rigidly on their bones: posed in one pass, in sponsor order.
        by_carrier = RigidRows.of([(carrier, self.mesh.vertices[self.sponsors[rows]])
                                   for carrier, rows in self.carrier_rows])
        in_sponsor_order = np.argsort(np.concatenate([rows for _, rows in self.carrier_rows]), kind="stable")
        self._ends = RigidRows(by_carrier.carriers, by_carrier.group[in_sponsor_order],
                               np.ascontiguousarray(by_carrier.points[in_sponsor_order]))
        # The breathing carrier: the harmonic field of the rib and sternal ends' motion (each end rigid with
        # its bone), across the struts too, so a cartilage bends evenly between its ends; ChainMail measures
        # from it, as it does for the diaphragm and the lungs.
        self.free = np.setdiff1d(np.arange(len(self.mesh.vertices)), self.sponsors)
        self._rest_free = self.mesh.vertices[self.free]
        self.blend = RigidGroupBlend.solve(self.mesh.vertices, self.mesh.faces, self.free,
                                           [self.sponsors[rows] for _, rows in self.carrier_rows],
                                           np.zeros(0, dtype=np.int64), struts)
        self.last_result = None

    def step(self, poses: Mapping[str, RigidPose]) -> None:
        targets = self._ends.pose(poses)
        base = np.empty_like(self.mesh.vertices)
        motion = self.blend.motion([poses[carrier] for carrier, _ in self.carrier_rows], np.zeros((0, 3)))
        put_rows(base, self.free, self._rest_free + motion)
        put_rows(base, self.sponsors, targets)
        self.last_result = self.body.deform(self.sponsors, targets, base=base)
        _relax(self.body, base)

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
        top_of, bottom_of, blend = np.concatenate(top_of), np.concatenate(bottom_of), np.concatenate(blend)
        # Every sheet vertex is a fixed mix of two edge vertices: one sparse product skins them all.
        rows = np.arange(len(blend))
        self.skin = csr_matrix((np.concatenate([1.0 - blend, blend]), (np.concatenate([rows, rows]),
                                np.concatenate([top_of, bottom_of]))), shape=(len(blend), len(self.rest_edge)))
        carriers = np.array(edge_carrier)
        # Edge vertices on bones turn with their bone's pose; those on cartilages keep their offset from the
        # nearest cartilage vertex. Both are gathered in one step each, not one per carrier (49 of them).
        bending = np.array([organs[c].group == "cartilages" for c in carriers])
        rigid_carriers = tuple(str(c) for c in np.unique(carriers[~bending]))
        self.rigid_rows = np.flatnonzero(~bending)
        bone_of_row = np.searchsorted(rigid_carriers, carriers[~bending]).astype(np.int64)
        self.on_bones = RigidRows(rigid_carriers, bone_of_row, np.ascontiguousarray(self.rest_edge[self.rigid_rows]))
        self.cartilage_ids = tuple(str(c) for c in np.unique(carriers[bending]))
        self.bending_rows = np.flatnonzero(bending)
        # Rows into the cartilages' vertices stacked in cartilage_ids order, each on its own cartilage.
        self.cartilage_nearest = np.empty(len(self.bending_rows), dtype=np.int64)
        self.cartilage_offset = np.empty((len(self.bending_rows), 3))
        own = np.searchsorted(self.cartilage_ids, carriers[bending])
        start = 0
        for k, carrier in enumerate(self.cartilage_ids):
            mine = own == k
            piece = VertexFollower(self.rest_edge[self.bending_rows[mine]], organs[carrier].vertices)
            self.cartilage_nearest[mine] = piece.nearest + start
            self.cartilage_offset[mine] = piece.offset
            start += len(organs[carrier].vertices)

    def positions(self, poses: Mapping[str, RigidPose], deformable: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        edge = np.empty_like(self.rest_edge)
        put_rows(edge, self.rigid_rows, self.on_bones.pose(poses))
        if self.cartilage_ids:
            stacked = np.vstack([deformable[c] for c in self.cartilage_ids])
            on_cartilage = take_rows(stacked, self.cartilage_nearest) + self.cartilage_offset
            put_rows(edge, self.bending_rows, on_cartilage)
        every = self.skin @ edge
        return {organ_id: every[self.offsets[k]:self.offsets[k + 1]] for k, organ_id in enumerate(self.ids)}


class DiaphragmCoupler:
    """The diaphragm: a rigid central tendon driven down (and tilted when one side lags), the costal margin
    on the lower ribs, cartilages and xiphoid, the crura on the spine, and muscle deforming between."""

    #: Share of the mean descent the tendon's front is spared (it hinges down at the back): the front sinks
    #: by a fifth of the mean. The posterior diaphragm moves most in life, the anterior least (MRI in 10 men:
    #: Takazakura et al. 2004, J Magn Reson Imaging 19:605). At 0.6 the front sank 27 mm at TLC while
    #: cartilage 7 rose 36 mm, and the muscle between them folded from f = 0.7 up.
    PITCH_SHARE = 0.8
    #: Largest roll of the tendon about the antero-posterior axis, radians: 40 degrees, what it reaches at
    #: the top of a quiet breath with one side paralysed (the summits then differ by 58 mm, 96 mm apart).
    #: The small-angle solve asked for 92 degrees at f = 0.3 and 120 at TLC with one side paralysed, which
    #: turned the tendon on its side, folded the diaphragm and the heart and, below FRC, made the lungs
    #: gain volume on expiration. Past the cap the summits fall short of their commands, and the readouts
    #: show it.
    MAX_ROLL_RAD = float(np.radians(40.0))
    #: A muscle vertex this close to an attached one rides the attachment with it. The generated mesh has
    #: three such vertices under 1 mm from the costal margin; left to the blend, the one by cartilage 7 was
    #: pushed across the margin's edge, and its sliver turned over from f = 0.17 to 0.27 with the right
    #: hemidiaphragm paralysed (no smoothing of the free vertex could turn it back).
    MARGIN_SNAP_M = 0.001
    #: A dome's descent up to this bends the muscle about the margin, as a cone; past it the dome proper
    #: (the ``dome`` vertex set) descends as a piston and the zone of apposition below it shortens, as the
    #: lungs go down into the costophrenic recesses in a deep breath. Bent as a cone all the way, the
    #: diaphragm gained 11.5 ml of lung per mm, and a held 3 L breath stopped at 2.1 L with the domes at
    #: their 100 mm limit (2.32 L with the piston). A quiet breath (28 mm commanded at the summits) stays
    #: a cone, so its tendon still moves the 1.5-2.1 cm measured in life.
    CONE_DESCENT_M = 0.03
    #: How much further the dome descends as a piston before the muscle bends as a cone again. The zone of
    #: apposition is shortest (40-50 mm) beside the 7th-8th cartilages, and the piston takes it from its
    #: top. Allowed 40 or 45 mm (2.46 or 2.51 L at a held 3 L breath, before the taper by the crura), the
    #: fold guard drew the right lung's costal vertices beside the spine 5.2-5.4 mm off the wall, past the
    #: 5 mm the contact allows, and 46-56 of the muscle's triangles turned over before it.
    PISTON_DESCENT_M = 0.03
    #: Within the first of these distances of the tendon (at rest) the dome takes the tendon's whole piston
    #: motion, swing and all; past the second only its vertical part, fading between. Straight down all
    #: over, the dome beside the tendon lagged the tendon's pitch and bulged 1.6 mm into the heart at TLC;
    #: swung all over, the skirt far behind the front hinge swung 10 mm into and off the chest wall.
    PISTON_SWING_M = (0.02, 0.05)
    #: The dome takes none of the piston within the first of these distances of the lungs' costal face (at
    #: rest) and all of it past the second, so the costal band, which stays on the wall, is not sheared
    #: against the lungs' base. The band slides down the wall with the piston (``PleuralSlide``), but its
    #: paths down end within 4-12 mm near the base, where the lower cage steps in under the ribs. Untapered,
    #: two right-lung triangles beside the spine, where the costal face hangs below the dome's edge, turned
    #: over from f = 0.45 on; without the slide a taper over 4-18 mm drew the costal vertices there 5.2 mm
    #: off the wall; with it, over 3-12 mm, one triangle of each lung turned over from f = 0.45 on.
    PISTON_INSET_M = (0.004, 0.018)
    #: ... and none within the first of these of the costal vertices by the lungs' base whose paths down
    #: the wall end within a quarter of their share of the piston (``LungCoupler.held_costal_points``),
    #: all of it past the second. Without this, beside the spine, one right-lung triangle whose costal
    #: corners could slide 6 mm was mended in 290 of a deep breath's 690 frames, 208 times taking over
    #: 2 ms (up to 9 ms); with it, in 180 frames, none over 2 ms, for 25 ml less at a held 3 L breath.
    PISTON_HELD_M = (0.005, 0.02)
    #: Within these distances of the crura the piston's share gives way to the tendon's own weight in the
    #: cone's blend: the crura hold the muscle behind the tendon to the spine, and there is no zone of
    #: apposition there to shorten. Without this 40-48 of the muscle's triangles there turned over before
    #: the fold guard from f = 0.45 on, and mending them took a deep breath's p95 frame to 25 ms; over
    #: 40-100 mm, 14-17 still did (15 ms); over these, 0-3 (9.4 ms, as with no piston), for 30 ml less.
    PISTON_CRURA_M = (0.05, 0.12)

    def __init__(self, organ: Organ, organs: Mapping[str, Organ], material: Material) -> None:
        self.organ = organ
        self.mesh = Combined.of({organ.id: organ}, (organ.id,))
        self.body = Body.from_mesh(organ.vertices, organ.faces, material)
        self.base = organ.vertices
        tendon = np.asarray(organ.vertex_sets["central_tendon"], dtype=np.int64)
        self.body.set_material(tendon, RIGID)
        attached = {carrier: np.asarray(ix, dtype=np.int64) for carrier, ix in organ.attachments.items()}
        taken = set(tendon.tolist())
        members: dict[str, np.ndarray] = {}
        for carrier, indices in attached.items():
            indices = np.array([i for i in indices.tolist() if i not in taken], dtype=np.int64)
            taken.update(indices.tolist())
            if len(indices):
                members[carrier] = indices
        self._snap_to_margin(members, tendon)
        self.groups: list[tuple[str, np.ndarray, SurfaceBinding | None]] = []
        for carrier, indices in members.items():
            deforms = organs[carrier].group == "cartilages"
            follower = _surface_follower(organ.vertices[indices], organs[carrier]) if deforms else None
            self.groups.append((carrier, indices, follower))
        self.tendon = tendon
        self._deform = PressedDeform(self.body, self.mesh, material, locked=tendon)
        self.sponsors = np.concatenate([tendon] + [g[1] for g in self.groups])
        # Rows of each margin group in the sponsors; the groups on bones are posed in one pass.
        ends = np.cumsum([len(tendon)] + [len(indices) for _, indices, _ in self.groups])
        self._group_rows = [np.arange(ends[k], ends[k + 1]) for k in range(len(self.groups))]
        on_bones = [k for k, (_, _, follower) in enumerate(self.groups) if follower is None]
        self._on_bones = RigidRows.of([(self.groups[k][0], organ.vertices[self.groups[k][1]])
                                       for k in on_bones])
        self._on_bone_rows = (np.concatenate([self._group_rows[k] for k in on_bones]) if on_bones
                              else np.zeros(0, dtype=np.int64))
        # The breathing carrier (the base ChainMail measures from): the harmonic field of the sponsors'
        # motion (the tendon's, the margin's), so the flattening of the domes is not read as shear and the
        # muscle bends evenly instead of folding where the tendon comes close to its attachment (behind
        # the xiphoid); ChainMail handles what departs from it (a pressing stylus, attachment mismatch).
        rigid = [(carrier, indices) for carrier, indices, follower in self.groups if follower is None]
        loose = [indices for _, indices, follower in self.groups if follower is not None]
        self.rigid_carriers = [carrier for carrier, _ in rigid]
        self.loose = np.concatenate(loose) if loose else np.zeros(0, dtype=np.int64)
        self.free = np.setdiff1d(np.arange(len(organ.vertices)), self.sponsors)
        self._rest_free = organ.vertices[self.free]
        self._rest_tendon = organ.vertices[tendon]
        self.blend = RigidGroupBlend.solve(organ.vertices, organ.faces, self.free,
                                           [tendon] + [indices for _, indices in rigid], self.loose)
        self._piston_share, self._piston_swing = self._piston_fields(organ, organs)
        self._unheld_share = self._piston_share
        self._last_piston: tuple[RigidPose, RigidPose, np.ndarray] | None = None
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
        self.fold_guard: FoldGuard | None = None

    def hold_piston_near(self, points: np.ndarray) -> None:
        """Taper the piston's share further near these rest positions (``PISTON_HELD_M``): the lungs'
        costal vertices by their base that can slide only a little way down the wall
        (``LungCoupler.held_costal_points``). Replaces the last such taper."""
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
            raise ValueError(f"points: expected finite (N, 3) positions, got shape {points.shape}")
        self._piston_share = self._unheld_share
        if len(points) and len(self.free):
            self._piston_share = self._unheld_share * _away_from(points, self.organ.vertices[self.free],
                                                                 self.PISTON_HELD_M)

    def _piston_fields(self, organ: Organ, organs: Mapping[str, Organ]) -> tuple[np.ndarray, np.ndarray]:
        """(free,) the share of the dome's piston descent each free vertex takes, and (free,) how much of the
        tendon's swing it takes with it (``PISTON_SWING_M``). The share is 1 on the dome proper (the ``dome``
        vertex set), 0 on the margin and the ring of vertices beside it, and in between (the zone of
        apposition) the harmonic field of the two, so the zone shortens evenly from its top. (With the ring
        sliding down too, a lower-surface triangle on the margin 70 mm below the left dome turned over.) It is
        then tapered near the lungs' costal face (``PISTON_INSET_M``) and the crura (``PISTON_CRURA_M``)."""
        free = self.free
        dome = np.setdiff1d(np.asarray(organ.vertex_sets.get("dome", []), dtype=np.int64), self.sponsors)
        if not len(dome) or not len(free):
            return np.zeros(len(free)), np.zeros(len(free))
        edges = np.unique(np.sort(edges_of(organ.faces), axis=1), axis=0)
        on_margin = np.zeros(len(organ.vertices), dtype=bool)
        on_margin[np.setdiff1d(self.sponsors, self.tendon)] = True
        beside = np.concatenate([edges[on_margin[edges[:, 0]], 1], edges[on_margin[edges[:, 1]], 0]])
        beside = np.setdiff1d(np.setdiff1d(beside, self.sponsors), dome)
        share = np.zeros(len(organ.vertices))
        share[self.tendon] = share[dome] = 1.0
        fixed = np.concatenate([self.sponsors, dome, beside])
        between = np.setdiff1d(np.setdiff1d(free, dome), beside)
        if len(between):
            share[between] = harmonic_solve(organ.vertices, organ.faces, between, fixed,
                                            share[fixed][:, None])[:, 0]
        costal = [organs[i].vertices[organs[i].vertex_sets["costal"]] for i in ("lung_L", "lung_R")
                  if i in organs and "costal" in organs[i].vertex_sets]
        if costal:
            share[free] *= _away_from(np.vstack(costal), organ.vertices[free], self.PISTON_INSET_M)
        crura = [indices for carrier, indices, _ in self.groups if organs[carrier].group == "spine"]
        if crura:
            tendon_weight = self.blend.group_weight(0)
            piston_like = _away_from(organ.vertices[np.concatenate(crura)], organ.vertices[free],
                                     self.PISTON_CRURA_M)
            share[free] = piston_like * share[free] + (1.0 - piston_like) * tendon_weight
        near, far = self.PISTON_SWING_M
        distance = cKDTree(organ.vertices[self.tendon]).query(organ.vertices[free])[0]
        swing = np.clip((far - distance) / (far - near), 0.0, 1.0)
        return share[free], swing

    def carrier_poses(self, descent_left_m: float, descent_right_m: float,
                      forward_m: float) -> tuple[RigidPose, RigidPose]:
        """The tendon's pose (:meth:`tendon_pose`) and the part of it the muscle bends to as a cone, short of
        the stretch each dome takes as a piston (:meth:`cone_share_m`); the same pose twice when no dome is
        past ``CONE_DESCENT_M``."""
        full = self.tendon_pose(descent_left_m, descent_right_m, forward_m)
        if max(descent_left_m, descent_right_m) <= self.CONE_DESCENT_M:
            return full, full
        return full, self.tendon_pose(self.cone_share_m(descent_left_m), self.cone_share_m(descent_right_m),
                                      forward_m)

    @classmethod
    def cone_share_m(cls, descent_m: float) -> float:
        """The part of a dome's descent the muscle takes as a cone; the rest, up to ``PISTON_DESCENT_M``, is
        the piston's."""
        cone, piston = cls.CONE_DESCENT_M, cls.PISTON_DESCENT_M
        return min(descent_m, cone) + max(descent_m - cone - piston, 0.0)

    def _piston_motion(self, tendon: RigidPose, cone: RigidPose) -> np.ndarray:
        """(free, 3) what the free vertices add to the cone's motion: their share of the tendon's motion past
        ``cone``, its vertical part everywhere and its swing only near the tendon (``PISTON_SWING_M``)."""
        rest = self._rest_free
        extra = rest @ (tendon.rotation - cone.rotation).T + (tendon.translation - cone.translation)
        extra[:, :2] *= self._piston_swing[:, None]
        return extra * self._piston_share[:, None]

    def piston_drop(self, tendon: RigidPose, cone: RigidPose) -> np.ndarray:
        """(N,) how far each vertex sinks in the piston stretch (:meth:`_piston_motion`'s vertical part,
        positive down): what the lungs' costal band slides down the wall with (``PleuralSlide``)."""
        drop = np.zeros(len(self.organ.vertices))
        if cone is not tendon:
            last = self._last_piston
            extra = last[2] if last is not None and last[0] is tendon and last[1] is cone else \
                self._piston_motion(tendon, cone)
            drop[self.free] = -extra[:, 2]
        return drop

    def _snap_to_margin(self, members: dict[str, np.ndarray], tendon: np.ndarray) -> None:
        """Muscle vertices within ``MARGIN_SNAP_M`` of an attached one join its attachment (``members``,
        carrier to vertices, changed in place)."""
        rest = self.organ.vertices
        if not members:
            return
        attached = np.concatenate(list(members.values()))
        owner = np.repeat(np.arange(len(members)), [len(v) for v in members.values()])
        muscle = np.setdiff1d(np.arange(len(rest)), np.concatenate([tendon, attached]))
        if not len(muscle):
            return
        distance = np.linalg.norm(rest[muscle][:, None, :] - rest[attached][None, :, :], axis=2)
        close = distance.min(axis=1) < self.MARGIN_SNAP_M
        nearest_owner = owner[distance.argmin(axis=1)]
        for k, carrier in enumerate(list(members)):
            joining = muscle[close & (nearest_owner == k)]
            if len(joining):
                members[carrier] = np.concatenate([members[carrier], joining])

    def watch_folds(self, faces: np.ndarray) -> None:
        """Mend, every frame, any of ``faces`` that turns over (:class:`~anatomy.fold_guard.FoldGuard`) by
        moving the muscle's free vertices; the tendon, the margin and the crura stay on their carriers."""
        count = len(self.organ.vertices)
        movable = np.zeros(count, dtype=bool)
        movable[self.free] = True
        self.fold_guard = FoldGuard.build(self.organ.vertices, self.organ.faces, faces, movable,
                                          np.full(count, np.inf))

    def roll_per_descent(self) -> np.ndarray:
        """(2,) the tendon's roll, radians, per metre of the left and the right summit's descent, as
        :meth:`tendon_pose` finds it below ``MAX_ROLL_RAD``."""
        heights = -np.array([[1.0, 0.0], [0.0, 1.0], [0.5 * (1.0 - self.PITCH_SHARE)] * 2])
        return np.linalg.solve(self._height_system(), heights)[2]

    def _height_system(self) -> np.ndarray:
        """(3, 3): the height changes of the two summits and the hinge, linear in (sink, pitch, roll) for small
        angles: dz = sink + pitch (y - y_hinge) - roll (x - x_hinge)."""
        points = np.array([self.apex["left"], self.apex["right"], self.hinge])
        return np.column_stack([np.ones(3), points[:, 1] - self.hinge[1], -(points[:, 0] - self.hinge[0])])

    def tendon_pose(self, descent_left_m: float, descent_right_m: float, forward_m: float) -> RigidPose:
        """Rigid tendon pose that lowers each dome's summit by its side's amount (a paralysed side's is
        negative: it rises) while the tendon's front, held by the pericardium and the short sternal fibres,
        sinks by only part of the mean: the tendon hinges down at the back, as the domes' posterior slopes
        move most in life. Found as the small rotation about the left-right and antero-posterior axes plus
        the vertical sink that meets those three heights.

        The sternal fibres tie the tendon's front to the xiphoid, so its centre never moves forward of
        ``forward_m``, the xiphoid's own forward shift. Turned about its front hinge alone, the centre
        went forward by r (1 - cos(pitch)) whichever way the tendon pitched: 8 mm at residual volume,
        while the lower front of the chest wall sank back 8-12 mm and crushed the lungs' anterior-inferior
        borders against the dome (29 lung triangles folded at residual volume, most of them there; 3 with
        the tie). At TLC the xiphoid runs ahead (23 mm against the centre's 17) and the tie does nothing."""
        mean = 0.5 * (descent_left_m + descent_right_m)
        wanted = -np.array([descent_left_m, descent_right_m, (1.0 - self.PITCH_SHARE) * mean])
        system = self._height_system()
        sink, pitch, roll = np.linalg.solve(system, wanted)
        if abs(roll) > self.MAX_ROLL_RAD:
            # Held at the cap, the roll leaves the hinge's height to sink and pitch, and on inspiration that
            # of the summit that descends less (the paralysed one, sucked up): the other falls short. With the
            # summits' mean kept instead, the healthy dome at its limit carried the paralysed summit down with
            # the tendon, 4 mm (left) and 10 mm (right) from f = 0.25 to TLC while commanded 11-16 mm up.
            # Below FRC the mean stays: keeping the rising healthy summit's height there lifted the tendon
            # by 43 mm at residual volume, and lung and heart triangles turned over that no guard could mend.
            roll = float(np.copysign(self.MAX_ROLL_RAD, roll))
            rolled = wanted - roll * system[:, 2]
            if mean > 0.0:
                kept = [int(np.argmax(wanted[:2])), 2]
                sink, pitch = np.linalg.solve(system[kept, :2], rolled[kept])
            else:
                sink, pitch = np.linalg.solve(np.array([system[:2, :2].mean(axis=0), system[2, :2]]),
                                              np.array([rolled[:2].mean(), rolled[2]]))
        rotation = _rotation_y(roll) @ _rotation_x(pitch)
        translation = self.hinge - rotation @ self.hinge + np.array([0.0, 0.0, sink])
        drift = (rotation @ self.centre + translation - self.centre)[1]
        translation[1] += min(forward_m, drift) - drift
        return RigidPose(rotation, translation)

    def step(self, tendon: RigidPose, poses: Mapping[str, RigidPose], deformable: Mapping[str, np.ndarray],
             presses=(), cone: RigidPose | None = None):
        """One frame: ``tendon`` the tendon's pose, ``cone`` the part of it the muscle bends to about the
        margin (:meth:`carrier_poses`; all of it when None); the dome takes the rest as a piston."""
        rest = self.organ.vertices
        cone = tendon if cone is None else cone
        bone_poses = {carrier: poses.get(carrier, IDENTITY) for carrier in self.rigid_carriers}
        targets = np.empty((len(self.sponsors), 3))
        targets[:len(self.tendon)] = tendon.apply(self._rest_tendon)
        put_rows(targets, self._on_bone_rows, self._on_bones.pose(bone_poses))
        loose_motion = []
        for (carrier, indices, follower), rows in zip(self.groups, self._group_rows):
            if follower is not None:
                followed = follower.follow(deformable[carrier])
                put_rows(targets, rows, followed)
                loose_motion.append(followed - take_rows(rest, indices))
        group_poses = [cone] + [bone_poses[carrier] for carrier in self.rigid_carriers]
        base = np.empty_like(rest)
        motion = self.blend.motion(group_poses, np.vstack(loose_motion) if loose_motion else np.zeros((0, 3)))
        if cone is not tendon:
            # Kept for piston_drop, which the lungs read with the same two poses this frame.
            self._last_piston = (tendon, cone, self._piston_motion(tendon, cone))
            motion = motion + self._last_piston[2]
        put_rows(base, self.free, self._rest_free + motion)
        put_rows(base, self.sponsors, targets)
        if self.fold_guard is not None:
            self.fold_guard.mend(base)
        self.base = base
        self.last_result = self._deform(self.sponsors, targets, base, presses)
        _relax(self.body, base, pressed=bool(presses))

    def positions(self) -> np.ndarray:
        return self.body.positions


class LungCoupler:
    """Both lungs in one body. Their costal faces are bound to the inner chest wall, their bases to the
    diaphragm and their faces on the heart to the heart (the "floor" carrier space holds the diaphragm
    and the heart); the hila and the mediastinal faces away from the heart stay anchored. Above the
    base, a band of the costal face glides up the pleura as the dome rises (:class:`PleuralSlide`), out
    of the costophrenic recess, and down it as the dome proper sinks as a piston. What lies between (the
    borders, a band around the face on the heart, the lowest strip of the mediastinal face) is carried by
    the harmonic blend of the sponsors' motion (:class:`HarmonicBlend`); ChainMail measures from that
    carrier, so a stylus dent stays within the lung's limits and relaxes back to it."""

    #: The lowest strip of each mediastinal face (above the lung's diaphragmatic face) is left free.
    SLIDING_STRIP_M = 0.04
    #: Width of the free band between the part of the mediastinal face on the heart and the anchored rest:
    #: the heart lifts the face on it by up to 37 mm (residual volume), and a narrower band folds.
    HEART_BAND_M = 0.08
    #: The face on the heart within this of the costal face is free, not bound to the heart (see __init__).
    HEART_FREE_NEAR_WALL_M = 0.02
    #: Height (along the surface, from the diaphragmatic face) of the band that glides as the dome rises:
    #: narrower bands squeeze the recess into folds at residual volume, wider ones climb past the wall.
    GLIDE_BAND_M = 0.075
    #: Spacing of the glide paths' samples, and the farthest a vertex glides (the dome rises 45 mm).
    GLIDE_STEP_M = 0.002
    GLIDE_LONGEST_M = 0.06
    #: Band vertices whose paths down end within this part of their share (their taper) of the piston's
    #: descent hold the piston back near them (``DiaphragmCoupler.PISTON_HELD_M``).
    HELD_SHARE = 0.25
    #: The free regions' blend conducts this much more along the vertical (see :func:`harmonic_solve`): the
    #: dome pushes the lung's face on the heart up as a column, where an even blend let the almost still
    #: costal borders around that face pin it, and its lowest rows overtook the rows above.
    VERTICAL_GAIN = 30.0
    #: The top of each lung (the apex) within this of its highest point anchors the glide paths' field.
    APEX_M = 0.015
    #: How far mending a fold may move a vertex bound to the wall or the dome: within the contact tests'
    #: 2 mm beyond the wall and 5 mm gap, since the smoothing pulls the surface inward. (A pose the first
    #: smoothing cannot mend gets twice this; the one such pose in the fit's styles was left 2.5 mm off.)
    FOLD_MEND_CAP_M = 0.003
    #: ... and one bound to the heart, which at residual volume with all of the breath on the diaphragm
    #: lifts the lung's face on it 40 mm past the free band beside it.
    FOLD_MEND_CAP_HEART_M = 0.008

    def __init__(self, organs: Mapping[str, Organ], wall: CarrierSpace, wall_rest: np.ndarray,
                 floor: CarrierSpace, floor_rest: np.ndarray, heart: Organ, material: Material,
                 reach_m: float) -> None:
        self.mesh = Combined.of(organs, ("lung_L", "lung_R"))
        self.body = Body.from_mesh(self.mesh.vertices, self.mesh.faces, material)
        rest = self.mesh.vertices
        costal, floor_rows, mediastinal, hilum, apex = [], [], [], [], []
        for organ_id in self.mesh.ids:
            sets = organs[organ_id].vertex_sets
            part = self.mesh.slice(organ_id)
            start = part.start
            floor_here = np.asarray(sets["diaphragmatic"], dtype=np.int64) + start
            floor_rows.append(floor_here)
            costal.append(np.asarray(sets["costal"], dtype=np.int64) + start)
            hilum.append(np.asarray(sets["hilum"], dtype=np.int64) + start)
            here = np.asarray(sets["mediastinal"], dtype=np.int64) + start
            base_top = rest[floor_here, 2].max() if len(floor_here) else -np.inf
            mediastinal.append(here[rest[here, 2] > base_top + self.SLIDING_STRIP_M])
            heights = rest[part, 2]
            apex.append(np.flatnonzero(heights > heights.max() - self.APEX_M) + start)
        diaphragmatic = np.unique(np.concatenate(floor_rows))
        costal = np.setdiff1d(np.unique(np.concatenate(costal)), diaphragmatic)
        hilum = np.unique(np.concatenate(hilum))
        taken = np.union1d(costal, diaphragmatic)
        mediastinal = np.setdiff1d(np.unique(np.concatenate(mediastinal + [hilum])), taken)
        # The face resting on the heart is bound to it (the heart deforms with the diaphragm, see
        # anatomy.heart_motion), with a free band around it; well away from the heart the face is anchored.
        near_heart = _within(heart.vertices, heart.faces, rest[mediastinal], 0.004)
        on_heart = mediastinal[near_heart]
        off_heart = mediastinal[~near_heart]
        clear = np.linalg.norm(rest[off_heart][:, None, :] - rest[on_heart][None, :, :], axis=2).min(axis=1) \
            if len(on_heart) else np.full(len(off_heart), np.inf)
        fixed = off_heart[clear > self.HEART_BAND_M]
        # Near the chest wall the face on the heart is left to the blend: the anterior border there lies
        # between the sternum, which sinks at residual volume, and the heart, which rises; bound to both it
        # was crushed and folded.
        if len(on_heart) and len(costal):
            from_wall = np.linalg.norm(rest[on_heart][:, None, :] - rest[costal][None, :, :], axis=2)
            on_heart = on_heart[from_wall.min(axis=1) > self.HEART_FREE_NEAR_WALL_M]
        self.on_heart = on_heart
        self.costal, self.diaphragmatic, self.fixed = costal, diaphragmatic, fixed
        self.costal_binding = SurfaceBinding.bind(rest[costal], wall, wall_rest, reach_m)
        self.glide = PleuralSlide.build(
            rest, self.mesh.faces, costal, diaphragmatic, np.concatenate(apex), wall, wall_rest, reach_m,
            self.GLIDE_BAND_M, self.GLIDE_STEP_M, self.GLIDE_LONGEST_M,
            (float(self.costal_binding.offset.min()), float(self.costal_binding.offset.max())))
        # The diaphragmatic face and the face on the heart both ride the floor space (diaphragm and heart).
        self.on_floor = np.concatenate([diaphragmatic, on_heart])
        self.floor_binding = SurfaceBinding.bind(rest[self.on_floor], floor, floor_rest, reach_m)
        # The glide's sources are diaphragmatic rows, bound to the floor like the rest of that face.
        self._floor_count = len(floor_rest)
        at_source = np.searchsorted(diaphragmatic, self.glide.source)
        self._source_corners = self.floor_binding.corners[at_source]
        self._source_weights = self.floor_binding.weights[at_source]
        everything = np.concatenate([costal, diaphragmatic, on_heart, fixed])
        self._order = np.argsort(everything, kind="stable")
        self.sponsors = everything[self._order]
        # The free vertices' carrier: the harmonic blend of the sponsors' motion, so the breathing shape never
        # depends on the path taken to it and the relaxation pulls any dent back toward it.
        free = np.setdiff1d(np.arange(len(rest)), self.sponsors)
        self.free = free
        self._rest_free, self._rest_sponsors = rest[free], rest[self.sponsors]
        self.blend = HarmonicBlend.solve(rest, self.mesh.faces, free, self.sponsors,
                                        [self.mesh.slice(i) for i in self.mesh.ids], self.VERTICAL_GAIN)
        self.base = rest
        self.last_glide = np.zeros(len(self.glide.rows))
        self._deform = PressedDeform(self.body, self.mesh, material)
        self.last_result = None
        self.fold_guard: FoldGuard | None = None

    def held_costal_points(self, descent_m: float) -> np.ndarray:
        """Rest positions of the gliding band's vertices that cannot slide down the wall ``HELD_SHARE`` of
        their share (their taper) of ``descent_m``: the diaphragm's piston is held back near them."""
        glide = self.glide
        held = glide.down.longest * glide.step_m < self.HELD_SHARE * glide.taper * descent_m - 1e-12
        return self.mesh.vertices[glide.rows[held]]

    def watch_folds(self, faces: np.ndarray) -> None:
        """Mend, every frame, any of ``faces`` (of the combined mesh) that turns over
        (:class:`~anatomy.fold_guard.FoldGuard`); the anchored vertices never move."""
        count = len(self.mesh.vertices)
        movable = np.ones(count, dtype=bool)
        movable[self.fixed] = False
        cap = np.full(count, np.inf)
        cap[self.sponsors] = self.FOLD_MEND_CAP_M
        cap[self.on_heart] = self.FOLD_MEND_CAP_HEART_M
        self.fold_guard = FoldGuard.build(self.mesh.vertices, self.mesh.faces, faces, movable, cap)

    @property
    def wall_rows(self) -> np.ndarray:
        """The wall carrier rows a step reads: the costal bindings' corners and the glide paths'."""
        return np.union1d(self.costal_binding.corners.ravel(), self.glide.wall_rows)

    def targets(self, wall_positions: np.ndarray, floor_positions: np.ndarray,
                floor_drop: np.ndarray | None = None) -> np.ndarray:
        """Every sponsor's place (in ``sponsors`` order), the gliding band slid along its paths."""
        pose = self.mesh.vertices.copy()
        put_rows(pose, self.costal, self.costal_binding.follow(wall_positions))
        put_rows(pose, self.on_floor, self.floor_binding.follow(floor_positions))
        self.last_glide = self.glide.place(pose, self.mesh.vertices, wall_positions,
                                           None if floor_drop is None else self._source_drop(floor_drop))
        return take_rows(pose, self.sponsors)

    def _source_drop(self, floor_drop: np.ndarray) -> np.ndarray:
        """(B,) the piston drop under each glide row's source, from the floor space's (one per vertex)."""
        drop = np.asarray(floor_drop, dtype=np.float64)
        if drop.shape != (self._floor_count,) or not np.isfinite(drop).all():
            raise ValueError(f"floor_drop: expected {self._floor_count} finite values (one per floor vertex), "
                             f"got shape {drop.shape}")
        return np.einsum("ij,ij->i", drop[self._source_corners], self._source_weights)

    def step(self, wall_positions: np.ndarray, floor_positions: np.ndarray, presses=(),
             floor_drop: np.ndarray | None = None) -> None:
        """``floor_drop``: (floor vertices,) the piston drop of each (``DiaphragmCoupler.piston_drop``, 0 on
        the heart), which the costal band slides down with; None when no dome is in its piston stretch."""
        targets = self.targets(wall_positions, floor_positions, floor_drop)
        base = np.empty_like(self.mesh.vertices)
        put_rows(base, self.sponsors, targets)
        motion = self.blend.motion(targets - self._rest_sponsors, len(self.free))
        put_rows(base, self.free, self._rest_free + motion)
        if self.fold_guard is not None:
            self.fold_guard.mend(base)
            if self.fold_guard.last_mended:
                targets = base[self.sponsors]
        self.base = base
        self.last_result = self._deform(self.sponsors, targets, base, presses)
        _relax(self.body, base, pressed=bool(presses))

    def positions(self) -> dict[str, np.ndarray]:
        return self.mesh.split(self.body.positions)


def _away_from(points: np.ndarray, at: np.ndarray, distances_m: tuple[float, float]) -> np.ndarray:
    """(len(at),) 0 within the first of ``distances_m`` of the nearest of ``points``, 1 past the second,
    linear between: how much of the piston a vertex takes beside what holds it back."""
    distance = cKDTree(points).query(at)[0]
    low, high = distances_m
    return np.clip((distance - low) / (high - low), 0.0, 1.0)


def _surface_follower(points: np.ndarray, carrier: Organ) -> SurfaceBinding:
    # Bound to the carrier's triangles, not offset from its nearest vertex, so the points turn with a
    # cartilage as it bends (the margin on cartilage 7 rises 36 mm at TLC and tilts with it).
    space = CarrierSpace.of([carrier.id], {carrier.id: carrier.vertices}, {carrier.id: carrier.faces})
    return SurfaceBinding.bind(points, space, carrier.vertices, 0.03)


def _within(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, distance_m: float) -> np.ndarray:
    """Boolean mask of ``points`` within ``distance_m`` of the triangle mesh."""
    distance, _, face = TriangleIndex(vertices, np.asarray(faces), cell=max(distance_m, 1e-9)).closest(points, distance_m)
    return (face >= 0) & (distance <= distance_m)


def _rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation_y(angle: float) -> np.ndarray:
    # Positive turns carry +X toward -Z (the subject's right side down).
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
