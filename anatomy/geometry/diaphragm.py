"""Diaphragm: a thin closed slab, dome above and zone of apposition around, attached to the
costal margin, the lower ribs, the xiphoid and (by the crura) the front of T12.

Shape, per azimuth theta around a vertical axis through the middle of the lower cage:

* the attachment ring P(theta) runs along the inner-lower borders of the xiphoid, cartilages
  7–10, ribs 10–12 and the tips of cartilages 11–12, then across to the crura on T12;
* the contact line C(theta) is where the dome leaves the chest wall: the lungs' lower border at
  rest, on the 6th–7th cartilage anteriorly, the 8th rib laterally and the 10th posteriorly
  (thorax-data §4.5), continued in front of the spine behind and behind the sternum in front;
* between them the muscle lies against the chest wall (the zone of apposition);
* inside C the dome rises to two summits: the right at the upper border of the 5th rib's
  anterior end, the left about one interspace lower, with the central tendon, a flatter trefoil
  at the xiphisternal level, between them (§4.6).

The upper (thoracic) surface is a polar disc mesh mapped onto these profiles; the lower surface
is the upper one moved ``THICKNESS_MM`` along its inward normal, and a rim strip closes the slab.
Vertex set ``thoracic_surface`` lists the upper surface's vertices; ``dome`` the slab inside the contact
line (the rest, between C and P, is the zone of apposition).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ids import cartilage_id, rib_id
from .disc_mesh import unit_disc
from .meshing import check_mesh, vertex_normals
from .remesh import improve_triangles, relax_on_surface
from .pleura import ChestWall
from .ribs import RIB_SEGMENTS, SweptPart
from .skeleton import BodyPlan
from .spatial import TriangleIndex
from .sternum import SternumGeometry

__all__ = ["THICKNESS_MM", "REGION_NAMES", "DiaphragmGeometry", "build_diaphragm"]

THICKNESS_MM = 3.0
REGION_NAMES = ("central_tendon", "costal_part", "crural_part", "sternal_part")
_RINGS = 30
_DOME_EXPONENT = 5.0
_WALL_CLEARANCE_MM = 1.0

# Lower border of the lung at rest as a continuous rib index along the side's azimuth
# [textbook §4.5: 6th rib mid-clavicular, 8th mid-axillary, 10th beside the spine].
_LOWER_BORDER = ((-60.0, 6.5), (15.0, 6.5), (90.0, 8.0), (180.0, 10.0), (270.0, 10.0))


@dataclass(frozen=True)
class DiaphragmGeometry:
    vertices: np.ndarray
    faces: np.ndarray
    vertex_sets: dict[str, np.ndarray]
    attachments: dict[str, np.ndarray]
    face_regions: np.ndarray
    upper_faces: np.ndarray
    """Faces of the thoracic (upper) surface only, for distance queries; its vertices are the
    vertex set ``thoracic_surface``."""
    axis_xy: np.ndarray
    dome_apex: dict[str, np.ndarray]
    """'L'/'R' -> summit of each dome on the upper surface."""
    tendon_centre: np.ndarray


def _dome_field(apex: dict[str, np.ndarray], height: dict[str, float], tendon_centre: np.ndarray,
                z_tendon: float, s: float):
    """Height of the dome design over (x, y): a broad cap per side (each confined to its own
    side by a smooth step across the midline) and a shallow dip where the heart sits, with the
    three amplitudes solved so that both summits and the tendon's centre are at their heights."""
    sigma, sigma_dip, step = 85.0 * s, 35.0 * s, 12.0 * s

    def basis(xy: np.ndarray) -> np.ndarray:
        right = 1.0 / (1.0 + np.exp(-xy[:, 0] / step))
        g = {k: np.exp(-0.5 * ((xy - apex[k]) ** 2).sum(axis=1) / sigma ** 2) for k in ("R", "L")}
        dip = np.exp(-0.5 * ((xy - tendon_centre) ** 2).sum(axis=1) / sigma_dip ** 2)
        return np.column_stack([g["R"] * right, g["L"] * (1.0 - right), -dip])

    points = np.vstack([apex["R"], apex["L"], tendon_centre])
    targets = np.array([height["R"], height["L"], z_tendon]) - z_tendon
    amplitude = np.linalg.solve(basis(points), targets)
    return lambda xy: z_tendon + basis(np.asarray(xy, float)) @ amplitude


def _polar(points: np.ndarray, axis_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(theta, r) around the axis; theta 0 anterior, positive toward the subject's right."""
    dx, dy = points[:, 0] - axis_xy[0], points[:, 1] - axis_xy[1]
    return np.arctan2(dx, dy), np.hypot(dx, dy)


def _periodic_curve(points: np.ndarray, axis_xy: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Resample a closed curve, star-shaped about the axis, at the given azimuths."""
    angle, _ = _polar(points, axis_xy)
    order = np.argsort(angle)
    angle, pts = angle[order], points[order]
    keep = np.concatenate([[True], np.diff(angle) > 1e-9])
    angle, pts = angle[keep], pts[keep]
    angle = np.concatenate([angle - 2 * np.pi, angle, angle + 2 * np.pi])
    pts = np.vstack([pts, pts, pts])
    return np.stack([np.interp(theta, angle, pts[:, a]) for a in range(3)], axis=1)


def _border_points(part: SweptPart, u_from: float, u_to: float, j: int) -> np.ndarray:
    arc = part.arc_length() / part.arc_length()[-1]
    k = np.nonzero((arc >= min(u_from, u_to) - 1e-9) & (arc <= max(u_from, u_to) + 1e-9))[0]
    return part.vertices[k * RIB_SEGMENTS + j]


def _ring_anchors(side: str, ribs: dict[str, SweptPart], cartilages: dict[str, SweptPart],
                  t12_level) -> list[np.ndarray]:
    """Ordered points along the diaphragm's attachment on one side (see module docstring)."""
    inner_lower = 7 * RIB_SEGMENTS // 8      # halfway between the innermost line and the lower border
    c = {n: cartilages[cartilage_id(side, n)] for n in range(7, 13)}
    r = {n: ribs[rib_id(side, n)] for n in range(10, 13)}
    sign = 1.0 if side == "R" else -1.0
    anchors = [
        _border_points(c[7], 1.0, 0.38, inner_lower),
        _border_points(c[8], 1.0, 0.30, inner_lower),
        _border_points(c[9], 1.0, 0.30, inner_lower),
        _border_points(c[10], 1.0, 0.0, inner_lower),
        _border_points(r[10], 1.0, 0.88, inner_lower),
        _border_points(c[11], 0.0, 1.0, inner_lower),
        _border_points(r[11], 1.0, 0.65, inner_lower),
        _border_points(c[12], 0.0, 1.0, inner_lower),
        _border_points(r[12], 1.0, 0.40, inner_lower),
    ]
    level = t12_level
    front = level.centre + 0.5 * level.depth * level.anterior - 0.3 * level.height * level.up
    anchors.append(np.array([front + sign * 0.32 * level.width * np.array([1.0, 0.0, 0.0]) - 2.0 * level.anterior]))
    return anchors


def build_diaphragm(plan: BodyPlan, wall: ChestWall, ribs: dict[str, SweptPart], cartilages: dict[str, SweptPart],
                    sternum: SternumGeometry, rib5_upper_border_z: float,
                    carriers: dict[str, tuple[np.ndarray, np.ndarray]]) -> DiaphragmGeometry:
    """The diaphragm in mm. ``rib5_upper_border_z`` is the height of the upper border of the
    5th rib's anterior end (the right dome's summit); ``carriers`` are the meshes its rim may
    attach to."""
    s = plan.body_scale
    t10, t12 = plan.levels[9], plan.levels[11]
    joint = sternum.landmarks["sternum_body"]["xiphisternal_joint"]
    xiphoid_back = joint[1] - 4.0 * s
    spine_front = t10.centre[1] + 0.5 * t10.depth
    axis_xy = np.array([0.0, 0.5 * (xiphoid_back + spine_front)])

    contact = _contact_points(wall, joint, spine_front, s)
    ring = _ring_points(ribs, cartilages, sternum, t12, xiphoid_back)
    apex = {"R": np.array([48.0 * s, axis_xy[1] - 8.0 * s]), "L": np.array([-50.0 * s, axis_xy[1] - 14.0 * s])}
    height = {"R": rib5_upper_border_z, "L": rib5_upper_border_z - 15.0 * s}   # "about one interspace lower"
    tendon_centre = np.array([-4.0 * s, axis_xy[1] + 12.0 * s])
    z_tendon = joint[2]                                                           # xiphisternal level
    field = _dome_field(apex, height, tendon_centre, z_tendon, s)

    carrier_index = TriangleIndex(*_merged(carriers), cell=8.0)
    upper, disc_faces, rho, theta, in_dome = _upper_surface(axis_xy, contact, ring, field, carrier_index, wall, s)
    rim = np.isclose(rho, 1.0)
    vertices, faces, per_vertex = _slab(upper, disc_faces, rim, in_dome, theta, axis_xy, tendon_centre, s)

    upper_mask = per_vertex["upper"]
    face_labels = per_vertex["label"][faces]
    region = np.where(face_labels[:, 1] == face_labels[:, 2], face_labels[:, 1], face_labels[:, 0])
    rim_upper = np.nonzero(per_vertex["rim"] & upper_mask)[0]
    attachments = _attach_rim(vertices, rim_upper, per_vertex["partner"][rim_upper], carriers, s)
    rim_all = np.nonzero(per_vertex["rim"])[0]
    on_spine = attachments.get("vertebra_T12", np.zeros(0, dtype=int))
    tendon = per_vertex["tendon"]
    vertex_sets = {
        "central_tendon": np.nonzero(tendon)[0],
        "costal_margin": np.setdiff1d(rim_all, on_spine),
        "crura": np.union1d(rim_all[per_vertex["posterior"][rim_all]], on_spine),
        "muscle": np.nonzero(~tendon)[0],
        "rim": rim_all,
        "thoracic_surface": np.nonzero(upper_mask)[0],
        "dome": _dome_vertices(per_vertex["in_dome"], per_vertex["partner"]),
    }
    dome_apex = {}
    dome = np.nonzero(per_vertex["in_dome"])[0]
    for key, name in (("R", "dome_right_apex"), ("L", "dome_left_apex")):
        nearest = dome[np.argsort(np.linalg.norm(vertices[dome, :2] - apex[key], axis=1))[:7]]
        vertex_sets[name] = nearest
        dome_apex[key] = vertices[nearest[0]].copy()
    return DiaphragmGeometry(vertices, faces, vertex_sets, attachments, region.astype(np.int16),
                             faces[upper_mask[faces].all(axis=1)], axis_xy, dome_apex,
                             np.array([*tendon_centre, z_tendon]))


def _dome_vertices(in_dome: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """The dome proper, inside the contact line, through the slab's thickness: each upper vertex on it
    and the lower vertex beneath (``partner``, -1 where the repair removed it)."""
    below = partner[in_dome]
    return np.union1d(np.nonzero(in_dome)[0], below[below >= 0])


def _contact_points(wall: ChestWall, joint: np.ndarray, spine_front: float, s: float) -> np.ndarray:
    """Points of the contact line C: on each side the lungs' lower border on the chest wall
    (moved in past the ribs' inner faces), joined behind the sternum and in front of the spine."""
    contact = {}
    for side in ("R", "L"):
        first, _ = wall.azimuth_range(side, 10.0)
        _, last = wall.azimuth_range(side, 6.5)
        alpha = np.linspace(first, last, 160)
        v = np.interp(alpha, [a for a, _ in _LOWER_BORDER], [b for _, b in _LOWER_BORDER])
        contact[side] = _push_inside(wall, wall.point(side, alpha, v), 3.5 * s)
    behind_sternum = np.array([0.0, joint[1] - 8.0 * s, 0.5 * (contact["R"][-1, 2] + contact["L"][-1, 2])])
    front_of_spine = np.array([0.0, spine_front + 10.0 * s, 0.5 * (contact["R"][0, 2] + contact["L"][0, 2])])
    return np.vstack([contact["R"], contact["L"], behind_sternum[None], front_of_spine[None]])


def _ring_points(ribs, cartilages, sternum: SternumGeometry, t12, xiphoid_back: float) -> np.ndarray:
    """Points of the attachment ring P: xiphoid, both costal margins and lower ribs, crura."""
    joint = sternum.landmarks["sternum_body"]["xiphisternal_joint"]
    tip = sternum.landmarks["xiphoid"]["tip"]
    points = [np.array([[0.0, xiphoid_back, joint[2] - 0.6 * (joint[2] - tip[2])]])]
    for side in ("R", "L"):
        points += _ring_anchors(side, ribs, cartilages, t12)
    points.append((t12.centre + 0.5 * t12.depth * t12.anterior - 0.35 * t12.height * t12.up)[None])
    return np.vstack(points)


def _upper_surface(axis_xy, contact, ring, field, carrier_index: TriangleIndex, wall: ChestWall, s: float):
    """Thoracic surface: a polar disc mesh mapped, per azimuth, onto the profile centre -> C
    (the dome) -> P (the zone of apposition), by arc length; then evened out and repaired.
    Returns (vertices, faces, rho, theta, in_dome) with rho = 1 on the rim and in_dome true
    on the dome proper, inside the contact line."""
    n_theta = 720
    theta_table = np.linspace(-np.pi, np.pi, n_theta, endpoint=False)
    c_curve = _periodic_curve(contact, axis_xy, theta_table)
    p_curve = _snap(carrier_index, _periodic_curve(ring, axis_xy, theta_table), 10.0 * s)
    dome_t = np.linspace(0.0, 1.0, 48)
    skirt_t = np.linspace(0.0, 1.0, 17)[1:]
    profiles = []
    for k in range(n_theta):
        xy = axis_xy + dome_t[:, None] * (c_curve[k, :2] - axis_xy)
        # The dome keeps its design height inside and falls steeply to the contact line.
        z = c_curve[k, 2] + (field(xy) - c_curve[k, 2]) * (1.0 - dome_t ** _DOME_EXPONENT)
        skirt = c_curve[k] + skirt_t[:, None] * (p_curve[k] - c_curve[k])
        profiles.append(np.vstack([np.column_stack([xy, z]), skirt]))
    profiles = np.array(profiles)
    arc = np.concatenate([np.zeros((n_theta, 1)),
                          np.cumsum(np.linalg.norm(np.diff(profiles, axis=1), axis=2), axis=1)], axis=1)
    arc /= arc[:, -1:]
    dome_end = arc[:, len(dome_t) - 1]

    rho, theta, faces = unit_disc(_RINGS)
    theta = np.mod(theta + np.pi, 2 * np.pi) - np.pi     # disc angle 0 = anterior, + toward the right
    position = (theta + np.pi) / (2 * np.pi) * n_theta
    k0 = np.floor(position).astype(int) % n_theta
    k1 = (k0 + 1) % n_theta
    w = (position - np.floor(position))[:, None]
    upper = (1 - w) * _along(profiles[k0], arc[k0], rho) + w * _along(profiles[k1], arc[k1], rho)
    rim = np.isclose(rho, 1.0)
    in_dome = rho <= (1 - w[:, 0]) * dome_end[k0] + w[:, 0] * dome_end[k1] + 1e-9
    skirt = ~in_dome & ~rim
    upper[skirt] = _push_inside(wall, upper[skirt], _WALL_CLEARANCE_MM)
    if vertex_normals(upper, faces)[0, 2] < 0:            # wind it so normals face the thorax
        faces = faces[:, ::-1]

    # The polar map shears triangles where the contact line crosses the rings at a slant:
    # even them out on the surface itself (rim fixed), then repair what slivers remain.
    shape = TriangleIndex(upper, faces, cell=8.0)

    def onto_shape(points: np.ndarray) -> np.ndarray:
        _, closest, face = shape.closest(points, 10.0 * s)
        return np.where((face >= 0)[:, None], closest, points)

    rim_index = np.nonzero(rim)[0]
    upper = relax_on_surface(upper, faces, onto_shape, iterations=6, fixed=rim_index)
    upper, faces, kept = improve_triangles(upper, faces, min_angle_deg=20.0, protected=rim_index)
    rho, theta, in_dome = rho[kept], theta[kept], in_dome[kept]
    # Near the contact line the dome meets the wall at a slant; keep all of it inside.
    free = ~np.isclose(rho, 1.0)
    upper[free] = _push_inside(wall, upper[free], 0.5 * _WALL_CLEARANCE_MM)
    return upper, faces, rho, theta, in_dome


def _slab(upper, disc_faces, rim, in_dome, theta, axis_xy, tendon_centre, s):
    """Close the thoracic surface into a slab (offset lower surface and a rim strip) and label
    every vertex. A last repair over the whole slab fixes the lower surface too, which, being
    an offset copy, compresses where the upper one curves (the saddle under the heart)."""
    n = len(upper)
    lower = upper - THICKNESS_MM * s * vertex_normals(upper, disc_faces)
    vertices = np.vstack([upper, lower])
    rim_ids = np.nonzero(rim)[0]
    rim_ids = rim_ids[np.argsort(theta[rim_ids])]
    strip = []
    for a, b in zip(rim_ids, np.roll(rim_ids, -1)):
        strip += [(a, b, b + n), (a, b + n, a + n)]
    strip = np.array(strip)
    faces = np.vstack([disc_faces, disc_faces[:, ::-1] + n, strip])
    if check_mesh(vertices, faces).misoriented_edges:      # the strip must agree with both surfaces
        faces = np.vstack([disc_faces, disc_faces[:, ::-1] + n, strip[:, ::-1]])

    xy = upper[:, :2]
    azimuth, _ = _polar(upper, axis_xy)
    posterior = np.abs(np.abs(azimuth) - np.pi) < np.radians(32.0)
    anterior = np.abs(azimuth) < np.radians(12.0)
    tendon = in_dome & _trefoil(xy, tendon_centre, s)
    label = np.full(n, REGION_NAMES.index("costal_part"))
    label[posterior] = REGION_NAMES.index("crural_part")
    label[anterior] = REGION_NAMES.index("sternal_part")
    label[tendon] = REGION_NAMES.index("central_tendon")
    twice = lambda a: np.concatenate([a, a])  # noqa: E731
    per_vertex = {
        "label": twice(label), "tendon": twice(tendon), "rim": twice(rim), "posterior": twice(posterior),
        "in_dome": np.concatenate([in_dome, np.zeros(n, dtype=bool)]),
        "upper": np.concatenate([np.ones(n, dtype=bool), np.zeros(n, dtype=bool)]),
        "partner": np.concatenate([np.arange(n) + n, np.arange(n)]),
    }
    vertices, faces, kept = improve_triangles(vertices, faces, min_angle_deg=20.0,
                                              protected=np.nonzero(per_vertex["rim"])[0])
    per_vertex = {key: value[kept] for key, value in per_vertex.items()}
    new_index = np.full(2 * n, -1)
    new_index[kept] = np.arange(len(kept))
    per_vertex["partner"] = new_index[per_vertex["partner"]]
    return vertices, faces, per_vertex


def _along(profiles: np.ndarray, arc: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """Point at arc fraction ``fraction[i]`` of polyline ``profiles[i]`` (vectorised)."""
    idx = np.array([np.searchsorted(a, f) for a, f in zip(arc, fraction)])
    idx = np.clip(idx, 1, arc.shape[1] - 1)
    rows = np.arange(len(fraction))
    a0, a1 = arc[rows, idx - 1], arc[rows, idx]
    t = np.clip((fraction - a0) / np.maximum(a1 - a0, 1e-12), 0.0, 1.0)[:, None]
    return (1 - t) * profiles[rows, idx - 1] + t * profiles[rows, idx]


def _push_inside(wall: ChestWall, points: np.ndarray, clearance: float, iterations: int = 3) -> np.ndarray:
    """Move points that are closer than ``clearance`` to the chest wall (or beyond it) inward
    along the nearest wall face's normal."""
    points = np.array(points, dtype=float)
    for _ in range(iterations):
        distance, closest, face = wall.index.closest(points, 4.0 * clearance + 10.0)
        found = face >= 0
        normal = wall.index.face_normals[face[found]]
        inside = np.einsum("ij,ij->i", points[found] - closest[found], normal)
        move = np.maximum(clearance - inside, 0.0)
        points[found] += move[:, None] * normal
    return points


def _merged(meshes: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    vertices, faces, offset = [], [], 0
    for v, f in meshes.values():
        vertices.append(v)
        faces.append(np.asarray(f) + offset)
        offset += len(v)
    return np.vstack(vertices), np.vstack(faces)


def _snap(index: TriangleIndex, points: np.ndarray, reach: float) -> np.ndarray:
    distance, closest, face = index.closest(points, reach)
    out = points.copy()
    out[face >= 0] = closest[face >= 0]
    return out


def _attach_rim(vertices: np.ndarray, rim_upper: np.ndarray, rim_lower: np.ndarray,
                carriers: dict[str, tuple[np.ndarray, np.ndarray]], body_scale: float) -> dict[str, np.ndarray]:
    """Bind each upper rim vertex lying on a carrier (within 0.5 mm) to it, with its partner on
    the lower surface."""
    best = np.full(len(rim_upper), np.inf)
    owner = np.full(len(rim_upper), -1)
    names = list(carriers)
    for i, name in enumerate(names):
        distance, _, face = TriangleIndex(*carriers[name], cell=8.0).closest(vertices[rim_upper], 2.0 * body_scale)
        better = distance < best
        best[better] = distance[better]
        owner[better] = i
    attachments = {}
    for i, name in enumerate(names):
        on = (owner == i) & (best <= 0.5 * body_scale)
        if on.any():
            attachments[name] = np.concatenate([rim_upper[on], rim_lower[on]])
    return attachments


def _trefoil(xy: np.ndarray, centre: np.ndarray, s: float) -> np.ndarray:
    """Central tendon outline: a middle leaflet in front and a right and left leaflet behind,
    each an ellipse (centre offset, half-axes, rotation) around the tendon centre [estimate]."""
    leaflets = (
        ((-8.0, 22.0), (42.0, 26.0), 0.0),
        ((30.0, -14.0), (32.0, 17.0), -35.0),
        ((-32.0, -16.0), (30.0, 16.0), 35.0),
    )
    inside = np.zeros(len(xy), dtype=bool)
    for (dx, dy), (ax, ay), angle in leaflets:
        c = centre + s * np.array([dx, dy])
        a = np.radians(angle)
        local = (xy - c) @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        inside |= (local[:, 0] / (ax * s)) ** 2 + (local[:, 1] / (ay * s)) ** 2 <= 1.0
    return inside
