"""A test double of ``anatomy.Thorax``: the simulation contract with simple procedural shapes.

Used only by the server's tests and the stream benchmark until ``anatomy.build_thorax`` exists;
it is not anatomy. Its surface is the contract the viewer codes against (issue 4), no more:

* every organ id of the real model, with the real names, groups, tissues and colours
  (``anatomy.ids``), as boxes, tubes, domes and ellipsoids in the project frame (RAS metres);
* ribs turn rigidly about their heads with the measured hinge axes (``anatomy.kinematics``),
  the sternum rises with them, the diaphragm domes descend by the volume the pattern gives them;
* cartilages and intercostals blend the motion of what they hang between, the lungs swell
  about their centres and follow the diaphragm, the heart rides on the diaphragm;
* the breathing itself is ``anatomy.patterns``: lung volume follows the pattern's target with a
  short lag, so "volume" and "target" differ a little, as they will in the real model.

Meshes are coarse on purpose (hundreds of vertices per organ) so the tests stay fast; ``detail``
multiplies the resolution for the benchmark.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from anatomy import ids
from anatomy.kinematics import rib_angle_fraction, rib_hinge, rib_rotation_components
from anatomy.organ import Organ
from anatomy.patterns import PATTERN_IDS, make_pattern, parameter_specs, split_diaphragm_volume, split_volume
from anatomy.physiology import pleural_pressure_cmh2o, volume_at_inspiration_fraction
from anatomy.rotations import rotation_matrix

__all__ = ["ThoraxDouble", "build_thorax_double"]

# Lung volume follows the pattern's target through a first-order lag (s) [double: arbitrary].
_VOLUME_LAG_S = 0.08
# Diaphragm dome descent per litre moved by that dome (mm/L) [double: ≈15 mm for a quiet 0.2 L].
_DOME_MM_PER_L = 70.0
_SPINE_STEP_M = 0.024


def _quat_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method, w >= 0)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = math.sqrt(trace + 1.0) * 2.0
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2.0
        q = np.empty(4)
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def _tube(path: np.ndarray, radius: float, sides: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed tube around ``path`` (P, 3): vertices, faces, and each vertex's index along the path."""
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    helper = np.array([0.0, 0.0, 1.0])
    rings, along = [], []
    for k, (point, tangent) in enumerate(zip(path, tangents)):
        side = np.cross(tangent, helper)
        if np.linalg.norm(side) < 1e-6:
            side = np.cross(tangent, np.array([1.0, 0.0, 0.0]))
        side /= np.linalg.norm(side)
        up = np.cross(side, tangent)
        angles = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
        rings.append(point + radius * (np.cos(angles)[:, None] * side + np.sin(angles)[:, None] * up))
        along.extend([k] * sides)
    vertices = np.vstack(rings + [path[:1], path[-1:]])
    n_rings = len(rings)
    faces = []
    for k in range(n_rings - 1):
        for s in range(sides):
            a, b = k * sides + s, k * sides + (s + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, b, d), (a, d, c)]
    start, end = n_rings * sides, n_rings * sides + 1
    for s in range(sides):
        faces.append((start, (s + 1) % sides, s))
        last = (n_rings - 1) * sides
        faces.append((end, last + s, last + (s + 1) % sides))
    along += [0, n_rings - 1]
    return vertices, np.asarray(faces, dtype=np.int32), np.asarray(along, dtype=float) / (n_rings - 1)


def _box(centre, size) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.box(extents=size)
    return np.asarray(mesh.vertices) + np.asarray(centre), np.asarray(mesh.faces, dtype=np.int32)


def _ellipsoid(centre, radii, subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(mesh.vertices) * np.asarray(radii) + np.asarray(centre), np.asarray(
        mesh.faces, dtype=np.int32
    )


def _dome(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """The diaphragm: a sheet spanning the lower thorax with a dome under each lung."""
    x = np.linspace(-0.14, 0.14, cols)
    y = np.linspace(-0.06, 0.12, rows)
    grid_x, grid_y = np.meshgrid(x, y)
    height = 0.05 * np.exp(-(((grid_x - 0.07) / 0.05) ** 2 + ((grid_y - 0.03) / 0.06) ** 2)) + 0.045 * np.exp(
        -(((grid_x + 0.07) / 0.05) ** 2 + ((grid_y - 0.03) / 0.06) ** 2)
    )
    vertices = np.column_stack([grid_x.ravel(), grid_y.ravel(), -0.25 + height.ravel()])
    faces = []
    for r in range(rows - 1):
        for c in range(cols - 1):
            a = r * cols + c
            faces += [(a, a + 1, a + cols + 1), (a, a + cols + 1, a + cols)]
    return vertices, np.asarray(faces, dtype=np.int32)


def _organ(organ_id: str, vertices, faces, **extra) -> Organ:
    identity = ids.organ_identity(organ_id)
    return Organ(
        id=organ_id,
        name=identity.name,
        group=identity.group,
        ta98=identity.ta98,
        fma=identity.fma,
        color=identity.color,
        tissue=identity.tissue,
        vertices=vertices,
        faces=faces,
        closed=extra.pop("closed", True),
        **extra,
    )


class ThoraxDouble:
    """Implements the simulation contract of ``anatomy.Thorax`` on procedural stand-in shapes."""

    def __init__(self, sex: str = "male", scale: float = 1.0, detail: int = 1, progress=None) -> None:
        if sex not in ("male", "female"):
            raise ValueError(f"sex={sex!r} is not one of ('male', 'female')")
        self._sex = sex
        self._scale = float(scale)
        self.organs: dict[str, Organ] = {}
        self._rib_paths: dict[str, np.ndarray] = {}
        self._hinges: dict[str, tuple[np.ndarray, float]] = {}
        self._blend: dict[str, tuple[str, str, np.ndarray]] = {}
        report = progress or (lambda message, fraction: None)
        report("building stand-in shapes", 0.0)
        self._build(max(1, int(detail)))
        report("ready", 1.0)
        self.rigid_ids = tuple(
            o for o, organ in self.organs.items() if organ.group in ("ribs", "sternum", "spine", "airway")
        )
        self.deformable_ids = tuple(o for o in self.organs if o not in self.rigid_ids)
        self._exaggeration = 1.0
        self.time = 0.0
        self._holding = False
        self._held_volume_ml = 0.0
        self.pattern = make_pattern("quiet", sex=sex)
        self._volume_ml = 0.0  # above FRC
        self._flow_ml_s = 0.0
        self._presses: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
        self._update_state()

    # --- construction ------------------------------------------------------------------------

    def _build(self, detail: int) -> None:
        s = self._scale
        along_steps, sides = 10 * detail, 6 + 2 * detail
        for n in range(1, 13):
            z_centre = -(n - 0.5) * _SPINE_STEP_M
            v, f = _box((0.0, -0.02, z_centre), (0.04, 0.03, 0.018))
            self.organs[ids.vertebra_id(n)] = _organ(
                ids.vertebra_id(n), v * s, f, landmarks={"body_centre": np.array([0.0, -0.02, z_centre]) * s}
            )
            v, f = _box((0.0, -0.02, z_centre - 0.012), (0.036, 0.026, 0.005))
            self.organs[ids.disc_id(n)] = _organ(ids.disc_id(n), v * s, f)
        for side, sign in (("L", -1.0), ("R", 1.0)):
            word = "left" if side == "L" else "right"
            for n in range(1, 13):
                z_head = -(n - 0.5) * _SPINE_STEP_M
                reach = 0.06 + 0.05 * math.sin(math.pi * min(n, 9) / 10)
                theta = np.linspace(0.0, 0.85 * np.pi, along_steps)
                path = np.column_stack(
                    [
                        sign * (0.025 + reach * np.sin(theta)),
                        -0.03 + 0.08 * (1.0 - np.cos(theta)),
                        z_head - 0.07 * theta / np.pi,
                    ]
                )
                v, f, _ = _tube(path, 0.005, sides)
                rib = ids.rib_id(side, n)
                landmarks = {"head": path[0] * s, "tubercle": path[1] * s, "distal_end": path[-1] * s}
                self.organs[rib] = _organ(rib, v * s, f, landmarks=landmarks)
                self._rib_paths[rib] = path * s
                self._hinges[rib] = rib_hinge(word, n, path[1] - path[0])
        for side in ("L", "R"):
            for n in range(1, 13):
                rib, cartilage = ids.rib_id(side, n), ids.cartilage_id(side, n)
                start = self._rib_paths[rib][-1] / s
                end = np.array([0.0 if n <= 7 else start[0] * 0.6, 0.135, start[2] - 0.01])
                path = np.linspace(start, end, 4 + 2 * detail)
                v, f, t = _tube(path, 0.004, sides)
                self.organs[cartilage] = _organ(
                    cartilage, v * s, f, attachments={rib: np.nonzero(t == 0.0)[0]}
                )
                carrier = "sternum_body" if n <= 7 else rib
                self._blend[cartilage] = (rib, carrier, t)
            for n in range(1, 12):
                upper, lower = ids.rib_id(side, n), ids.rib_id(side, n + 1)
                a, b = self._rib_paths[upper] / s, self._rib_paths[lower] / s
                rows = 3
                t_rows = np.linspace(0.15, 0.85, rows)
                sheet = np.vstack([a + (b - a) * t for t in t_rows])
                cols = len(a)
                faces = []
                for r in range(rows - 1):
                    for c in range(cols - 1):
                        i = r * cols + c
                        faces += [(i, i + 1, i + cols + 1), (i, i + cols + 1, i + cols)]
                weights = np.repeat(t_rows, cols)
                sheet_id = ids.intercostal_id(side, n)
                self.organs[sheet_id] = _organ(
                    sheet_id, sheet * s, np.asarray(faces, dtype=np.int32), closed=False
                )
                self._blend[sheet_id] = (upper, lower, weights)
        for part, centre, size in (
            ("sternum_manubrium", (0.0, 0.14, -0.03), (0.05, 0.012, 0.05)),
            ("sternum_body", (0.0, 0.145, -0.11), (0.035, 0.012, 0.1)),
            ("xiphoid", (0.0, 0.14, -0.175), (0.02, 0.008, 0.03)),
        ):
            v, f = _box(centre, size)
            self.organs[part] = _organ(part, v * s, f)
        v, f = _dome(8 + 4 * detail, 12 + 4 * detail)
        self.organs["diaphragm"] = _organ("diaphragm", v * s, f, closed=False)
        subdivisions = 1 + detail
        for lung, sign in (("lung_L", -1.0), ("lung_R", 1.0)):
            centre = np.array([sign * 0.075, 0.03, -0.12])
            v, f = _ellipsoid(centre, (0.05, 0.065, 0.11), subdivisions)
            face_z = v[f].mean(axis=1)[:, 2] - centre[2]
            if lung == "lung_L":
                regions, names = (face_z < -0.01).astype(np.int16), ("lung_L_upper", "lung_L_lower")
            else:
                regions = np.where(face_z > 0.03, 0, np.where(face_z > -0.03, 1, 2)).astype(np.int16)
                names = ("lung_R_upper", "lung_R_middle", "lung_R_lower")
            self.organs[lung] = _organ(
                lung, v * s, f, face_regions=regions, face_region_names=names, landmarks={"hilum": centre * s}
            )
        v, f = _ellipsoid((-0.02, 0.07, -0.17), (0.05, 0.045, 0.055), subdivisions)
        self.organs["heart"] = _organ("heart", v * s, f)
        v, f, _ = _tube(np.linspace((0.0, 0.03, 0.08), (0.0, 0.03, -0.06), 6), 0.009, sides)
        self.organs["trachea"] = _organ("trachea", v * s, f)

    # --- the contract ------------------------------------------------------------------------

    @property
    def exaggeration(self) -> float:
        return self._exaggeration

    @exaggeration.setter
    def exaggeration(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and 1.0 <= value <= 10.0):
            raise ValueError(f"exaggeration={value!r} is out of range; allowed 1 <= exaggeration <= 10")
        self._exaggeration = value
        self._update_state()

    @property
    def holding(self) -> bool:
        return self._holding

    def set_pattern(self, name: str, **params) -> None:
        params.setdefault("sex", self._sex)
        pattern = make_pattern(name, **params)  # raises ValueError on bad input
        self.pattern = pattern
        self._holding = False
        self._update_state()

    def set_inspiration(self, fraction: float) -> None:
        self._held_volume_ml = volume_at_inspiration_fraction(fraction, self.pattern.volumes)
        self._holding = True
        self._volume_ml = self._held_volume_ml
        self._flow_ml_s = 0.0
        self._update_state()

    def advance(self, dt: float) -> None:
        dt = float(dt)
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt={dt!r} must be finite and >= 0")
        self.time += dt
        target = self._target_ml()
        previous = self._volume_ml
        if dt > 0.0:
            self._volume_ml += (target - self._volume_ml) * (1.0 - math.exp(-dt / _VOLUME_LAG_S))
            self._flow_ml_s = (self._volume_ml - previous) / dt
        self._update_state()

    def pose(self, organ_id: str):
        return self._evaluated(1.0)[0][organ_id]

    def display_pose(self, organ_id: str):
        return self._evaluated(self._exaggeration)[0][organ_id]

    def positions(self, organ_id: str) -> np.ndarray:
        poses, _, deformed = self._evaluated(1.0)
        return self._dented(organ_id, self._positions(organ_id, poses, deformed), 1.0 / self._exaggeration)

    def display_positions(self, organ_id: str) -> np.ndarray:
        poses, _, deformed = self._evaluated(self._exaggeration)
        return self._dented(organ_id, self._positions(organ_id, poses, deformed), 1.0)

    # A press dents the shown surface within DENT_RADIUS_M of its point, at once and fully (no ChainMail):
    # enough for the viewer's tests of what is sent and felt.
    DENT_RADIUS_M = 0.01
    DENTABLE_IDS = ("lung_L", "lung_R", "diaphragm")

    def press(self, organ_id: str, point, displacement, key: str = "stylus", radius_m: float = 0.004) -> None:
        if organ_id not in self.DENTABLE_IDS:
            raise ValueError(f"press: {organ_id!r} does not dent; dentable organs: {', '.join(self.DENTABLE_IDS)}")
        self._presses[str(key)] = (organ_id, np.asarray(point, dtype=float), np.asarray(displacement, dtype=float))

    def lift(self, key: str = "stylus") -> None:
        self._presses.pop(str(key), None)

    @property
    def pressing(self) -> tuple[str, ...]:
        return tuple(self._presses)

    def touch_surfaces(self, organ_ids=None) -> dict[str, np.ndarray]:
        poses, _, deformed = self._evaluated(self._exaggeration)
        wanted = self.organs if organ_ids is None else organ_ids
        return {organ_id: self._positions(organ_id, poses, deformed) for organ_id in wanted}

    def _dented(self, organ_id: str, shown: np.ndarray, scale: float) -> np.ndarray:
        for pressed, point, displacement in self._presses.values():
            if pressed == organ_id:
                near = np.linalg.norm(shown - point, axis=1) <= self.DENT_RADIUS_M
                shown = shown.copy()
                shown[near] += displacement * scale
        return shown

    def rib_rotation(self, side: str, number: int) -> tuple[float, float]:
        rib = ids.rib_id(side, number)
        return rib_rotation_components(side, self._evaluated(1.0)[1][rib])

    def readouts(self) -> dict:
        volumes = self.pattern.volumes
        left, right = self._dome_mm
        return {
            "lung_volume_ml": volumes.frc_ml + self._volume_ml,
            "lung_volume_left_ml": volumes.frc_ml * 0.45 + 0.45 * self._volume_ml,
            "lung_volume_right_ml": volumes.frc_ml * 0.55 + 0.55 * self._volume_ml,
            "target_volume_ml": volumes.frc_ml + self._target_ml(),
            "flow_ml_s": self._flow_ml_s,
            "diaphragm_excursion_mm": 0.5 * (left + right),
            "diaphragm_excursion_left_mm": left,
            "diaphragm_excursion_right_mm": right,
            "pleural_pressure_cmh2o": float(pleural_pressure_cmh2o(self._volume_ml, self._flow_ml_s)),
            "phase": "breath hold" if self._holding else self.pattern.phase(self.time),
        }

    # --- internals ---------------------------------------------------------------------------

    def _target_ml(self) -> float:
        if self._holding:
            return self._held_volume_ml
        return float(self.pattern.volume_above_frc_ml(self.time))

    def _update_state(self) -> None:
        volumes = self.pattern.volumes
        volume = float(np.clip(self._volume_ml, -volumes.erv_ml, volumes.ic_ml))
        ribcage_ml, diaphragm_ml = split_volume(self.pattern, volume)
        phi = rib_angle_fraction(float(np.clip(ribcage_ml, -volumes.erv_ml, 0.6 * volumes.ic_ml)), volumes)
        left_ml, right_ml = split_diaphragm_volume(self.pattern, diaphragm_ml)
        self._dome_mm = (_DOME_MM_PER_L * left_ml / 1000.0, _DOME_MM_PER_L * right_ml / 1000.0)
        self._state = (volume, phi)
        # Both states are computed when first asked for: the viewer reads only the display one.
        self._cache: dict[float, tuple] = {}

    def _evaluated(self, gain: float):
        if gain not in self._cache:
            volume, phi = self._state
            poses, rotations = self._rigid_poses(phi, gain)
            self._cache[gain] = (poses, rotations, self._deform(volume, poses, self._dome_mm, gain))
        return self._cache[gain]

    def _rigid_poses(self, phi: float, gain: float):
        poses, rotations = {}, {}
        identity = (np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
        for organ_id in self.organs:
            poses[organ_id] = identity
        for rib, (axis, angle) in self._hinges.items():
            rotation = rotation_matrix(axis, gain * phi * angle)
            head = self.organs[rib].landmarks["head"]
            poses[rib] = (_quat_from_matrix(rotation), head - rotation @ head)
            rotations[rib] = rotation
        lift = gain * phi * np.array([0.0, 0.012, 0.006]) * self._scale
        tilt = rotation_matrix(np.array([1.0, 0.0, 0.0]), gain * phi * math.radians(2.0))
        pivot = np.array([0.0, 0.14, 0.0]) * self._scale
        for part in ("sternum_manubrium", "sternum_body", "xiphoid"):
            poses[part] = (_quat_from_matrix(tilt), pivot - tilt @ pivot + lift)
        poses["trachea"] = (identity[0], np.array([0.0, 0.0, -0.004]) * gain * phi * self._scale)
        return poses, rotations

    def _apply(self, poses, organ_id: str, points: np.ndarray) -> np.ndarray:
        wxyz, position = poses[organ_id]
        return points @ _matrix_from_quat(wxyz).T + position

    def _deform(self, volume: float, poses, dome_mm, gain: float) -> dict[str, np.ndarray]:
        out = {}
        for organ_id, (first, second, weight) in self._blend.items():
            rest = self.organs[organ_id].vertices
            a, b = self._apply(poses, first, rest), self._apply(poses, second, rest)
            out[organ_id] = a + (b - a) * weight[:, None]
        rest = self.organs["diaphragm"].vertices
        left, right = dome_mm
        side = np.clip(rest[:, 0] / (0.1 * self._scale), -1.0, 1.0) * 0.5 + 0.5
        height = np.clip((rest[:, 2] + 0.25 * self._scale) / (0.05 * self._scale), 0.0, 1.0)
        descent = gain * (left * (1.0 - side) + right * side) / 1000.0 * height
        out["diaphragm"] = rest - np.column_stack([np.zeros_like(descent), np.zeros_like(descent), descent])
        swell = (1.0 + gain * volume / self.pattern.volumes.frc_ml) ** (1.0 / 3.0)
        for lung, dome in (("lung_L", left), ("lung_R", right)):
            organ = self.organs[lung]
            centre = organ.landmarks["hilum"]
            grown = centre + (organ.vertices - centre) * swell
            low = np.clip((centre[2] - organ.vertices[:, 2]) / (0.1 * self._scale), 0.0, 1.0)
            grown[:, 2] -= gain * dome / 1000.0 * low
            out[lung] = grown
        heart = self.organs["heart"].vertices
        out["heart"] = heart - np.array([0.0, 0.0, gain * 0.3 * (left + right) / 2000.0])
        return out

    def _positions(self, organ_id: str, poses, deformed) -> np.ndarray:
        if organ_id in deformed:
            return deformed[organ_id].copy()
        return self._apply(poses, organ_id, self.organs[organ_id].vertices)


def _matrix_from_quat(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = wxyz
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def build_thorax_double(
    sex: str = "male", scale: float = 1.0, progress=None, detail: int = 1
) -> ThoraxDouble:
    """Same call shape as ``anatomy.build_thorax`` (plus ``detail`` for the benchmark)."""
    return ThoraxDouble(sex=sex, scale=scale, detail=detail, progress=progress)


# Re-exported so a test can enumerate patterns exactly as the viewer does.
PATTERNS = PATTERN_IDS
PARAMETER_SPECS = parameter_specs
