"""Breath tables: one simulation's settled shapes across a pattern's volumes, shared by many students.

A self-paced student needs their own breathing thorax, at their own point in their own pattern, but
a thorax per student costs a full simulation each (measured in ``server/self_paced.py``). It need
not: the thorax's shape follows the lung volume (``Thorax.advance`` solves the rib fraction and the
dome descent from the volume the pattern asks for, and the soft bodies follow their carriers), so
holding the breath at a volume with ``set_inspiration`` gives the shape breathing passes through
there.

So a :class:`BreathTable` holds the shapes at evenly spaced volumes across a pattern's range, rendered
once by the one simulation, and a student at time ``t`` is shown the table interpolated at the
pattern's volume ``V(t)``: every pattern, periodic or not (Cheyne-Stokes' waxing, Biot's irregular
apnoeas, a sigh every five minutes), costs one table, and every student on that table is anywhere in
it at no simulation cost. Rigid poses are interpolated on the quaternion (normalised lerp), vertices
and readouts linearly; flow, phase and the flow's share of the pleural pressure come from the pattern
at ``t``, since a held shape has no flow. A held breath is a one-entry table. Keys are (pattern,
parameters, exaggeration, held fraction): the exaggeration changes every displayed shape.

How close, measured against the live simulation of the procedural thorax breathing the same pattern
(every third frame of a breath, after a minute's warm-up):

* quiet breathing (11 entries): vertices within 0.29 mm for 99 % of them (0.09 mm RMS, 2.8 mm at the
  worst vertex), rigid parts within 0.3 mm;
* deep breathing (3 L in 4 s, 32 entries): the live simulation's diaphragm lags the pattern (its
  volume feedback corrects half the error per frame), so there the two differ by up to 29 mm at the
  domes (5.5 mm RMS); the table shows the lungs holding exactly the pattern's volume, which is what
  the readouts report.

The settled shape also depends a little on the way there (ChainMail keeps the minimal movement from
the previous state): the shape halfway between two entries misses their mean by up to 2 mm at the
worst vertex whether the entries are 25 or 100 mL apart, so closer entries would buy nothing.

What a table cannot show is what depends on history rather than volume: a stylus dent and the
ChainMail relaxation after it. Those need a simulation of their own (see ``server/self_paced.py``).

:class:`BreathTables` renders tables on a worker thread, in chunks, through ``sim.apply`` (between
simulation steps, in this process or in the simulation's child process), keeps them within a byte
budget (least recently used first out) and reports each finished table.
"""

from __future__ import annotations

import functools
import logging
import math
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from anatomy.patterns import make_pattern
from anatomy.physiology import pleural_pressure_cmh2o

from .lessons import BreathingState
from .sim_loop import Frame

__all__ = [
    "ENTRY_SPACING_ML",
    "MAX_ENTRIES",
    "BreathKey",
    "BreathTable",
    "BreathTables",
    "render_entries",
    "table_volumes",
]

log = logging.getLogger(__name__)

# Volume between neighbouring entries: a quiet 500 mL breath gets 11 (3.8 MB, rendered in 0.9 s on
# the procedural thorax); interpolation is no better with closer entries (see above).
ENTRY_SPACING_ML = 50.0
# A deep breath spans 3 L and a vital capacity ~4.6 L: 32 entries are 11 MB and 9 s of rendering.
MAX_ENTRIES = 32
# Entries rendered per call into the simulation, so the simulation answers other calls in between.
ENTRIES_PER_CHUNK = 6
DEFAULT_BUDGET_BYTES = 256 * 1024 * 1024


@dataclass(frozen=True)
class BreathKey:
    pattern: str
    params: tuple[tuple[str, object], ...]
    """Sorted (name, value) pairs: the explicit parameters, as ``make_pattern`` takes them."""
    exaggeration: float
    held: float | None = None
    """The held fraction of the inspiratory capacity (``Thorax.set_inspiration``); None: breathing."""

    @staticmethod
    def of(state: BreathingState) -> BreathKey:
        return BreathKey(
            state.pattern,
            tuple(sorted(state.params.items())),
            float(state.exaggeration),
            None if state.held_inspiration is None else float(state.held_inspiration),
        )

    def make_pattern(self):
        return make_pattern(self.pattern, **dict(self.params))


def table_volumes(key: BreathKey) -> tuple[float, ...]:
    """Volumes above FRC (mL) a table for ``key`` holds, lowest first."""
    pattern = key.make_pattern()
    if key.held is not None:
        return (key.held * pattern.volumes.ic_ml,)
    low, high = pattern.volume_range_ml
    span = high - low
    if span < 1.0:  # apnoea: the lungs rest at one volume
        return (float(low),)
    count = min(MAX_ENTRIES, max(2, math.ceil(span / ENTRY_SPACING_ML) + 1))
    return tuple(float(v) for v in np.linspace(low, high, count))


@dataclass(frozen=True)
class _Entry:
    rigid_wxyz: np.ndarray
    rigid_position: np.ndarray
    deformed: dict
    readouts: dict
    rib_angles: np.ndarray


def render_entries(
    thorax, key: BreathKey, volumes_ml: tuple[float, ...], restore: bool = True
) -> list[_Entry]:
    """The settled shapes at ``volumes_ml`` (module level, so it can be sent to the simulation's
    process). Leaves the thorax breathing its previous pattern at its previous exaggeration."""
    saved_pattern, saved_exaggeration = thorax.pattern, float(thorax.exaggeration)
    rigid_ids, deformable_ids = tuple(thorax.rigid_ids), tuple(thorax.deformable_ids)
    entries = []
    try:
        thorax.set_pattern(key.pattern, **dict(key.params))
        thorax.exaggeration = key.exaggeration
        ic_ml = thorax.pattern.volumes.ic_ml
        for volume in volumes_ml:
            thorax.set_inspiration(volume / ic_ml)
            poses = [thorax.display_pose(organ_id) for organ_id in rigid_ids]
            angles = np.array(
                [
                    [thorax.rib_rotation(side, number) for number in range(1, 13)]
                    for side in ("left", "right")
                ],
                dtype=float,
            )
            entries.append(
                _Entry(
                    np.array([q for q, _ in poses], dtype=float).reshape(-1, 4),
                    np.array([t for _, t in poses], dtype=float).reshape(-1, 3),
                    {o: np.asarray(thorax.display_positions(o), dtype=np.float32) for o in deformable_ids},
                    dict(thorax.readouts()),
                    angles,
                )
            )
    finally:
        if restore:
            thorax.set_pattern(saved_pattern.name, **dict(saved_pattern.params))
            thorax.exaggeration = saved_exaggeration
    return entries


class BreathTable:
    """The entries of one key, stacked for interpolation."""

    def __init__(self, key: BreathKey, volumes_ml: tuple[float, ...], entries: list[_Entry]) -> None:
        if len(entries) != len(volumes_ml) or not entries:
            raise ValueError(f"{len(entries)} entries for {len(volumes_ml)} volumes")
        self.key = key
        self.pattern = key.make_pattern()
        self.volumes_ml = np.asarray(volumes_ml, dtype=float)
        self.rigid_wxyz = np.stack([e.rigid_wxyz for e in entries])
        self.rigid_position = np.stack([e.rigid_position for e in entries])
        self.deformed = {o: np.stack([e.deformed[o] for e in entries]) for o in entries[0].deformed}
        self.rib_angles = np.stack([e.rib_angles for e in entries])
        self.readouts = [e.readouts for e in entries]
        self.nbytes = int(
            self.rigid_wxyz.nbytes
            + self.rigid_position.nbytes
            + sum(a.nbytes for a in self.deformed.values())
            + self.rib_angles.nbytes
        )

    def __len__(self) -> int:
        return len(self.volumes_ml)

    def _place(self, volume_ml: float) -> tuple[int, float]:
        """(entry below, weight of the entry above) for ``volume_ml``, clamped to the table."""
        count = len(self.volumes_ml)
        if count == 1:
            return 0, 0.0
        low, high = self.volumes_ml[0], self.volumes_ml[-1]
        x = (min(max(volume_ml, low), high) - low) / (high - low) * (count - 1)
        below = min(int(x), count - 2)
        return below, float(x - below)

    def frame_at(self, t: float, seq: int, *, paused: bool, speed: float) -> Frame:
        """The thorax of a student at time ``t`` of this table's pattern."""
        holding = self.key.held is not None
        volume = float(self.volumes_ml[0]) if holding else float(self.pattern.volume_above_frc_ml(t))
        i, w = self._place(volume)
        j = min(i + 1, len(self.volumes_ml) - 1)
        qa, qb = self.rigid_wxyz[i], self.rigid_wxyz[j]
        # q and -q are one rotation: interpolate between the nearer pair.
        qb = np.where((np.einsum("ij,ij->i", qa, qb) < 0.0)[:, None], -qb, qb)
        wxyz = (1.0 - w) * qa + w * qb
        wxyz /= np.linalg.norm(wxyz, axis=1, keepdims=True)
        position = (1.0 - w) * self.rigid_position[i] + w * self.rigid_position[j]
        deformed = {
            organ_id: stack[i] if w == 0.0 else ((1.0 - w) * stack[i] + w * stack[j]).astype(np.float32)
            for organ_id, stack in self.deformed.items()
        }
        angles = (1.0 - w) * self.rib_angles[i] + w * self.rib_angles[j]
        return Frame(
            seq=seq,
            sim_time=float(t),
            wall_time=time.time(),
            rigid_wxyz=wxyz,
            rigid_position=position,
            deformed=deformed,
            readouts=self._readouts(t, i, j, w, holding),
            rib_angles=angles,
            paused=paused or holding,
            holding=holding,
            speed=speed,
            exaggeration=self.key.exaggeration,
            pattern_name=self.pattern.name,
            frc_ml=float(self.pattern.volumes.frc_ml),
        )

    def _readouts(self, t: float, i: int, j: int, w: float, holding: bool) -> dict:
        below, above = self.readouts[i], self.readouts[j]
        out = {}
        for name, value in below.items():
            other = above.get(name, value)
            numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
            out[name] = (
                (1.0 - w) * value + w * other if numeric and isinstance(other, (int, float)) else value
            )
        if "time_s" in out:
            out["time_s"] = float(t)
        if holding:
            return out
        flow = float(self.pattern.flow_ml_s(t))
        for name in ("flow_ml_s", "target_flow_ml_s"):
            if name in out:
                out[name] = flow
        if "phase" in out:
            out["phase"] = self.pattern.phase(t)
        if "pleural_pressure_cmh2o" in out:
            # A held shape has no airflow; breathing adds the airway-resistance share.
            out["pleural_pressure_cmh2o"] += float(
                pleural_pressure_cmh2o(0.0, flow) - pleural_pressure_cmh2o(0.0, 0.0)
            )
        return out


class BreathTables:
    """Tables by key, rendered on demand by ``sim`` on a worker thread, within ``budget_bytes``.

    ``on_ready(key)`` is called on the worker thread when a table is ready (post it to the UI
    thread); ``on_failed(key, message)`` when the simulation refused it.
    """

    def __init__(
        self,
        sim,
        *,
        on_ready: Callable[[BreathKey], None],
        on_failed: Callable[[BreathKey, str], None],
        budget_bytes: int = DEFAULT_BUDGET_BYTES,
    ) -> None:
        self.sim = sim
        self.on_ready = on_ready
        self.on_failed = on_failed
        self.budget_bytes = int(budget_bytes)
        self._tables: OrderedDict[BreathKey, BreathTable] = OrderedDict()
        self._wanted: set[BreathKey] = set()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.rendered = 0
        self.render_s = 0.0

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="ribcage-breath-tables", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join(timeout=30.0)

    def get(self, key: BreathKey) -> BreathTable | None:
        with self._lock:
            table = self._tables.get(key)
            if table is not None:
                self._tables.move_to_end(key)
            return table

    def request(self, key: BreathKey) -> BreathTable | None:
        """The table for ``key`` if it is ready; else None, and it is rendered soon."""
        table = self.get(key)
        if table is not None:
            return table
        with self._lock:
            if key in self._wanted:
                return None
            self._wanted.add(key)
        self._queue.put(key)
        return None

    @property
    def nbytes(self) -> int:
        with self._lock:
            return sum(table.nbytes for table in self._tables.values())

    def __len__(self) -> int:
        with self._lock:
            return len(self._tables)

    def _run(self) -> None:
        while not self._stop.is_set():
            key = self._queue.get()
            if key is None:
                return
            try:
                table = self._render(key)
            except Exception as error:  # a refused key must not stop the worker
                log.exception("breath table for %s failed", key)
                with self._lock:
                    self._wanted.discard(key)
                self.on_failed(key, f"{type(error).__name__}: {error}")
                continue
            if table is None:
                return  # stopping
            with self._lock:
                self._tables[key] = table
                self._wanted.discard(key)
                total = sum(t.nbytes for t in self._tables.values())
                while total > self.budget_bytes and len(self._tables) > 1:
                    _, dropped = self._tables.popitem(last=False)
                    total -= dropped.nbytes
            self.on_ready(key)

    def _render(self, key: BreathKey) -> BreathTable | None:
        started = time.perf_counter()
        volumes = table_volumes(key)
        entries: list = []
        for first in range(0, len(volumes), ENTRIES_PER_CHUNK):
            if self._stop.is_set():
                return None
            chunk = volumes[first : first + ENTRIES_PER_CHUNK]
            entries += self.sim.apply(functools.partial(render_entries, key=key, volumes_ml=chunk))
        table = BreathTable(key, volumes, entries)
        self.rendered += 1
        self.render_s += time.perf_counter() - started
        log.info(
            "breath table %s: %d entries, %.1f MB, %.1f s",
            key.pattern,
            len(table),
            table.nbytes / 1e6,
            time.perf_counter() - started,
        )
        return table
