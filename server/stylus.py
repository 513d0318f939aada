"""The simulated stylus in the viewer: Shift+drag on an organ presses it, and the 1 kHz loop feels it.

viser sends no hover events, only clicks and drags (about 20 updates a second) with the pointer's
screen position, so a stroke is: Shift + press on an organ puts the tip on the surface under the
pointer; the tip then sinks along the surface normal to the press depth (a GUI slider) over
``PRESS_RAMP_S``; moving the pointer slides it over the surface (a ray from the browser's camera through
the pointer, cast against the surfaces the loop feels); releasing lifts it. Shift keeps plain drags
for orbiting the camera, since a drag that starts on a node never orbits.

Who owns what:

* :class:`StylusDesk` (one per app) owns the :class:`~server.haptics.SurfaceSet` and the
  :class:`~server.haptics.HapticLoop`. A feeder thread copies every new simulation frame into the
  surfaces (the pressed organs *without* their dent, ``Frame.undented``); each browser's stroke feeds
  one loop slot. Only presenters' contacts dent the shared organs (``sim.press``, on a sender thread
  so a round trip to the simulation process never holds the UI thread); a student's stylus feels the
  organs without changing what others see.
* :class:`StylusView` (one per browser, UI thread) draws that browser's stylus in its own
  ``client.scene``: the shaft and tip (drawn where the pseudo-haptic cue puts it: a stiff tissue holds
  the tip back at its surface, a soft one lets it sink), the contact point, the force arrow coloured
  by magnitude, and a label naming the touched organ; and its GUI: what is touched and how hard, a
  live force plot, the press depth, and the loop's achieved rate and period jitter.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from anatomy.thorax import DENTABLE_IDS

from .haptics import MAX_SLOTS, HapticLoop, SurfaceSet, positions_from_frame
from .haptics.grid import first_hit
from .haptics.surfaces import rotation_from_wxyz
from .text import escape_markdown

__all__ = ["DEPTH_RANGE_MM", "STYLUS_MODIFIER", "StylusDesk", "StylusService", "StylusView", "camera_ray",
           "force_colour"]

log = logging.getLogger(__name__)

STYLUS_MODIFIER = "shift"
DEFAULT_DEPTH_MM = 8.0
DEPTH_RANGE_MM = (0.0, 25.0)
#: The tip sinks from just above the surface to the press depth over this long, so a press builds up
#: like a real one instead of jumping to full force.
PRESS_RAMP_S = 0.3
#: Where the tip starts, above the surface along its normal.
APPROACH_M = 0.002
#: The loop renders each tip this far behind its newest sample, interpolating between the UI thread's
#: 60 Hz samples (two periods: never extrapolated past the newest one).
INPUT_DELAY_S = 2.0 / 60.0
#: Presenters' dents are sent to the simulation at most this often (it steps at 60 Hz).
DENT_RATE_HZ = 30.0
#: Force plot: seconds shown, samples per second.
PLOT_SECONDS = 5.0
PLOT_RATE_HZ = 20.0
#: Force arrow length per newton, metres (the Touch's 3.3 N maximum draws 6.6 cm).
ARROW_M_PER_N = 0.02
#: The loop's statistics in the GUI cover this window.
STATS_WINDOW_S = 2.0
#: The slot kept for a lesson's scripted touch.
LESSON_SLOT = MAX_SLOTS - 1
#: With no stroke in progress the surfaces follow every this many frames (10 Hz at 60 Hz).
IDLE_FEED_EVERY = 6
_RAY_LENGTH_M = 5.0


def camera_ray(position, wxyz, fov_rad: float, aspect: float, screen_pos) -> tuple[np.ndarray, np.ndarray]:
    """(origin, unit direction) of the ray through ``screen_pos`` (OpenCV-normalised: (0, 0) top left,
    (1, 1) bottom right) from a viser camera (+Z forward, +Y down in its frame)."""
    rotation = rotation_from_wxyz(wxyz)
    focal = 0.5 / math.tan(fov_rad / 2.0)
    u, v = float(screen_pos[0]), float(screen_pos[1])
    direction = rotation @ np.array([(u - 0.5) * aspect / focal, (v - 0.5) / focal, 1.0])
    return np.asarray(position, dtype=float), direction / np.linalg.norm(direction)


def force_colour(newtons: float, limit: float) -> tuple[int, int, int]:
    """Bluish green at rest, through yellow, to vermillion at the device's limit (Okabe & Ito hues)."""
    share = min(max(newtons / limit, 0.0), 1.0) if limit > 0 else 0.0
    stops = ((0.0, (0, 158, 115)), (0.5, (240, 228, 66)), (1.0, (213, 94, 0)))
    for (a, ca), (b, cb) in itertools.pairwise(stops):
        if share <= b:
            s = (share - a) / (b - a)
            return tuple(round(ca[k] + s * (cb[k] - ca[k])) for k in range(3))
    return stops[-1][1]


@dataclass(frozen=True)
class Hit:
    """Where a ray met a shown organ: the face and barycentric weights, so the point rides the surface."""

    organ_id: str
    face: int
    weights: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    """(3,) the face's unit normal, turned toward the viewer for an open sheet seen from behind."""
    flipped: bool


@dataclass
class Stroke:
    """One press-and-slide of one stylus. The tip is held ``depth_m`` under the surface point it was put
    on, which rides the breathing organ (a hand resting on a breathing chest goes up and down with it)."""

    hit: Hit
    started: float | None
    """Clock time of the loop's first sample of this stroke (None until the first tick feeds it). The press
    ramps in from there, not from ``begin``: on a busy machine the first tick came after the ramp, the
    loop's first sample was already under the surface, and a proxy that starts inside an organ never meets
    its surface (the browser stylus test failed so on a loaded machine)."""
    depth_m: float
    dents: bool
    ends: float = math.inf
    """Clock time a scripted stroke lifts by itself."""

    def tip(self, now: float, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        corners = vertices[faces[self.hit.face]]
        point = self.hit.weights @ corners
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        normal /= max(float(np.linalg.norm(normal)), 1e-12)
        if self.hit.flipped:
            normal = -normal
        sink = min(max((now - self.started) / PRESS_RAMP_S, 0.0), 1.0)
        if now > self.ends - PRESS_RAMP_S:
            sink = min(sink, max((self.ends - now) / PRESS_RAMP_S, 0.0))
        depth = -APPROACH_M + sink * (self.depth_m + APPROACH_M)
        return point - depth * normal


def _hit(organ_id: str, face: int, point: np.ndarray, corners: np.ndarray, direction: np.ndarray) -> Hit:
    edges = corners[1:] - corners[0]
    normal = np.cross(edges[0], edges[1])
    normal /= max(float(np.linalg.norm(normal)), 1e-12)
    # Barycentric weights of the point (it lies on the face).
    gram = edges @ edges.T
    v, w = np.linalg.solve(gram, edges @ (point - corners[0]))
    flipped = bool(normal @ direction > 0)  # an open sheet seen from behind: its near side faces the viewer
    return Hit(organ_id, face, np.array([1.0 - v - w, v, w]), point, -normal if flipped else normal, flipped)


class StylusDesk:
    """Every browser's stylus against one shared set of surfaces and one force loop (module docstring).

    Args:
        organs: organ id -> ``anatomy.Organ`` (the app's ``sim.organs``).
        rigid_ids: the simulation's rigid organ ids (frames carry their poses).
        sim: the app's simulation (``SimLoop`` or ``SimProcess``): frames from ``sim.bus``, dents
            through ``sim.press`` and ``sim.lift``.
        mode: the haptic loop's host, ``"thread"`` or ``"process"`` (see ``server.haptics.loop``).
    """

    def __init__(self, organs, rigid_ids, sim, *, mode: str | None = None) -> None:
        self.organs = organs
        self.rigid_ids = tuple(rigid_ids)
        self.sim = sim
        self.touchable_ids = tuple(organs)
        self.surfaces = SurfaceSet({organ_id: organs[organ_id] for organ_id in self.touchable_ids},
                                   shared=mode == "process")
        options = {} if mode is None else {"mode": mode}
        self.loop = HapticLoop(self.surfaces, **options)
        self.limits = self.loop.limits
        self._strokes: dict[int, Stroke] = {}
        self._slots: dict[int, int] = {}
        self._lock = threading.Lock()
        self._hidden: frozenset[str] = frozenset()
        self._dents: dict[str, tuple | None] = {}
        self._pressed: set[str] = set()
        """Keys the simulation holds a press for (the sender thread's record, read under the lock)."""
        self._dent_wake = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._stats_marks: deque = deque()
        self.stats_text = "Force loop: starting"

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self) -> StylusDesk:
        self.loop.start()
        for target, name in ((self._feed, "ribcage-stylus-feed"), (self._send_dents, "ribcage-stylus-dents")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._dent_wake.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        self.loop.stop()
        self.surfaces.close()

    # --- surfaces ----------------------------------------------------------------------------

    def _feed(self) -> None:
        seq = fed = -1
        while not self._stop.is_set():
            frame = self.sim.bus.wait_newer(seq, 0.2)
            if frame is None:
                continue
            seq = frame.seq
            with self._lock:
                idle = not self._strokes
            # Re-posing about a hundred organs costs the server process milliseconds a frame; with no
            # stroke the surfaces only serve the next pick, which a few frames' lag does not move.
            if idle and fed >= 0 and seq - fed < IDLE_FEED_EVERY:
                continue
            fed = seq
            try:
                self.feed(frame)
            except Exception:  # one bad frame must not stop the stylus for the lecture
                log.exception("stylus: could not update the touchable surfaces")

    def feed(self, frame) -> None:
        """Copy one simulation frame into the surfaces the loop feels."""
        positions = positions_from_frame(frame, self.organs, self.rigid_ids, self.touchable_ids)
        for organ_id, undented in frame.undented.items():
            if organ_id in positions:
                positions[organ_id] = np.asarray(undented, dtype=np.float64)
        self.surfaces.update(positions)

    def set_hidden(self, organ_ids) -> None:
        """Organs that are not shown cannot be touched (ribs hidden, the stylus reaches the lung)."""
        self._hidden = frozenset(organ_ids)
        setter = getattr(self.loop, "set_touchable", None)
        if setter is not None:
            setter([organ_id for organ_id in self.touchable_ids if organ_id not in self._hidden])

    # --- picking -----------------------------------------------------------------------------

    def pick(self, origin, direction, only: str | None = None) -> Hit | None:
        """Where a ray first meets a shown organ (or, with ``only``, that organ), or None."""
        surfaces = self.surfaces
        a = surfaces.arrays
        buffer = surfaces.active_buffer
        vertices = a["vertices"][buffer]
        slots = surfaces.slots(buffer).copy()
        for organ_id, organ in surfaces.organ_index.items():
            if organ_id in self._hidden or (only is not None and organ_id != only):
                slots[organ] = -1  # the kernel skips an organ whose grid slot is -1
        start = np.asarray(origin, dtype=float)
        direction = np.asarray(direction, dtype=float)
        end = start + _RAY_LENGTH_M * direction
        t, face, _side = first_hit(start, end, vertices, a["faces"], a["two_sided"], surfaces.index, slots,
                                   (-1, -1, -1), 0, 0.0)
        if face < 0:
            return None
        organ_id = surfaces.organ_ids[int(a["face_organ"][face])]
        return _hit(organ_id, int(face), start + t * (end - start), vertices[a["faces"][face]], direction)

    # --- strokes (any thread) ----------------------------------------------------------------

    def slot_of(self, session_id: int) -> int | None:
        with self._lock:
            if session_id in self._slots:
                return self._slots[session_id]
            used = set(self._slots.values()) | {LESSON_SLOT}
            free = next((s for s in range(self.loop.slots) if s not in used), None)
            if free is not None:
                self._slots[session_id] = free
                self.loop.enable(free, input_delay_s=INPUT_DELAY_S)
            return free

    def begin(self, session_id: int, hit: Hit, depth_mm: float, dents: bool, *, duration_s: float = math.inf,
              slot: int | None = None) -> bool:
        """Start a stroke at ``hit``; False when every slot is taken. A finite ``duration_s`` lifts it by
        itself (a lesson's scripted touch)."""
        if slot is None:
            slot = self.slot_of(session_id)
        else:
            with self._lock:
                self._slots[session_id] = slot
            self.loop.enable(slot, input_delay_s=INPUT_DELAY_S)
        if slot is None:
            return False
        now = time.monotonic()
        with self._lock:
            self._strokes[session_id] = Stroke(hit, None, 1e-3 * float(depth_mm), bool(dents), now + duration_s)
        return True

    def slide(self, session_id: int, hit: Hit | None) -> None:
        """Move a stroke to ``hit`` (the pointer left every organ: it stays where it was)."""
        if hit is None:
            return
        with self._lock:
            stroke = self._strokes.get(session_id)
            if stroke is not None:
                stroke.hit = hit

    def set_depth(self, session_id: int, depth_mm: float) -> None:
        with self._lock:
            stroke = self._strokes.get(session_id)
            if stroke is not None:
                stroke.depth_m = 1e-3 * float(depth_mm)

    def end(self, session_id: int) -> None:
        with self._lock:
            stroke = self._strokes.pop(session_id, None)
            slot = self._slots.get(session_id)
        if slot is not None:
            self.loop.lift(slot)
        if stroke is not None and stroke.dents:
            self._queue_dent(f"stylus-{session_id}", None)

    def forget(self, session_id: int) -> None:
        """A browser left: lift its stylus and free its slot."""
        self.end(session_id)
        with self._lock:
            slot = self._slots.pop(session_id, None)
        if slot is not None:
            self.loop.disable(slot)

    def stroking(self, session_id: int) -> bool:
        with self._lock:
            return session_id in self._strokes

    # --- the UI thread's tick ----------------------------------------------------------------

    def tick(self) -> None:
        """Feed every stroke's tip to the loop and turn presenters' contacts into dents."""
        now = time.monotonic()
        with self._lock:
            strokes = [(session_id, stroke, self._slots[session_id]) for session_id, stroke in self._strokes.items()]
            for _, stroke, _ in strokes:
                if stroke.started is None:
                    stroke.started = now
        a = self.surfaces.arrays
        vertices = a["vertices"][self.surfaces.active_buffer]
        for session_id, stroke, slot in strokes:
            if now >= stroke.ends:
                self.end(session_id)
                continue
            self.loop.push(slot, stroke.tip(now, vertices, a["faces"]), now)
            if stroke.dents:
                contact = self.loop.contact(slot)
                key = f"stylus-{session_id}"
                if contact.touching and contact.organ_id in DENTABLE_IDS:
                    self._queue_dent(key, (contact.organ_id, contact.proxy, contact.tip - contact.proxy),
                                     (session_id, stroke))
                else:
                    self._queue_dent(key, None)
        self._update_stats(now)

    def contact(self, session_id: int):
        with self._lock:
            slot = self._slots.get(session_id)
        return None if slot is None else self.loop.contact(slot)

    def _update_stats(self, now: float) -> None:
        marks = self._stats_marks
        if not marks or now - marks[-1][0] >= 0.5:
            marks.append((now, self.loop.snapshot()))
        while len(marks) > 2 and now - marks[1][0] >= STATS_WINDOW_S:
            marks.popleft()
        if len(marks) >= 2:
            stats = self.loop.stats(since=marks[0][1])
            if math.isfinite(stats.rate_hz):
                self.stats_text = (
                    f"Force loop: **{stats.rate_hz:.0f} Hz** · period median {stats.period_median_ms:.2f} ms · "
                    f"p99 {stats.period_p99_ms:.2f} ms · worst {stats.period_worst_ms:.1f} ms · "
                    f"force kernel {stats.kernel_median_us:.0f} µs"
                )

    # --- dents (their own thread) ------------------------------------------------------------

    def _queue_dent(self, key: str, dent, stroke: tuple[int, object] | None = None) -> None:
        """Queue a press (``dent``) or a lift (None) for the sender; a press for ``stroke`` (session id and
        stroke) only while that stroke is still going."""
        with self._lock:
            # A browser that lets go between a tick's look at its stroke and the tick's dent has its lift
            # queued first: the late dent would replace the lift, and the lung stay dented for good.
            if stroke is not None and self._strokes.get(stroke[0]) is not stroke[1]:
                return
            # A lift matters only for a press sent or still waiting; a presenter's stroke that touches
            # nothing dentable would otherwise wake the sender every tick for nothing.
            if dent is None and key not in self._pressed and self._dents.get(key) is None:
                self._dents.pop(key, None)
                return
            self._dents[key] = dent
        self._dent_wake.set()

    def _send_dents(self) -> None:
        pressed = self._pressed
        period = 1.0 / DENT_RATE_HZ
        while not self._stop.is_set():
            if not self._dent_wake.wait(0.2):
                continue
            self._dent_wake.clear()
            with self._lock:
                batch, self._dents = self._dents, {}
                # A press counts from when it is taken, not when the simulation has it: a lift queued
                # while it is being sent was dropped as lifting nothing, and the dent stayed for good.
                sent = {key for key, dent in batch.items() if dent is not None and key not in pressed}
                pressed.update(sent)
            for key, dent in batch.items():
                try:
                    if dent is None:
                        if key in pressed:
                            self.sim.lift(key)
                            with self._lock:
                                pressed.discard(key)
                    else:
                        organ_id, point, displacement = dent
                        self.sim.press(key, organ_id, point, displacement)
                except Exception as error:  # noqa: BLE001 - refused or gone: feel the organ, do not dent
                    log.warning("stylus: dent %s not applied: %s", key, error)
                    if key in sent:
                        with self._lock:
                            pressed.discard(key)
            time.sleep(period)


class StylusView:
    """One browser's stylus drawing and GUI (UI thread only; see the module docstring)."""

    def __init__(self, desk: StylusDesk, scene, gui, organs, prefix: str = "/stylus") -> None:
        self.desk = desk
        self.scene = scene
        self.gui = gui
        self.prefix = prefix
        self.organs = organs
        self.depth_mm = DEFAULT_DEPTH_MM
        self._forces: deque = deque(maxlen=int(PLOT_SECONDS * PLOT_RATE_HZ))
        self._times: deque = deque(maxlen=int(PLOT_SECONDS * PLOT_RATE_HZ))
        self._last_plot = 0.0
        self._status = ""
        self._nodes = None
        self._drawn_touching = False

    def build_gui(self, on_depth) -> None:
        gui = self.gui
        with gui.add_folder("Stylus", expand_by_default=False):
            gui.add_markdown(
                "Hold **Shift** and drag on an organ to press it with the stylus; move to slide, let go to "
                "lift. The arrow shows the force (green light, red at the device's limit); a stiff "
                "tissue holds the tip at its surface, a soft one lets it sink."
            )
            self.status = gui.add_markdown("Not touching.")
            depth = gui.add_slider("Press depth (mm)", min=DEPTH_RANGE_MM[0], max=DEPTH_RANGE_MM[1], step=0.5,
                                   initial_value=self.depth_mm)

            @depth.on_update
            def _(_event) -> None:
                on_depth(float(depth.value))

            self.depth_slider = depth
            self.plot = gui.add_uplot(
                data=(np.zeros(2), np.zeros(2)),
                series=({"label": "time (s)"}, {"label": "force (N)", "stroke": "#D55E00", "width": 2}),
                scales={"x": {"time": False, "auto": True}, "y": {"range": (0.0, float(self.desk.limits.max_force_n))}},
                aspect=2.5,
            )
            self.loop_text = gui.add_markdown(self.desk.stats_text)

    def _ensure_nodes(self) -> None:
        if self._nodes is not None:
            return
        scene, prefix = self.scene, self.prefix
        self._nodes = {
            "tip": scene.add_icosphere(f"{prefix}/tip", radius=0.003, color=(40, 40, 40), visible=False,
                                       cast_shadow=False),
            "contact": scene.add_icosphere(f"{prefix}/contact", radius=0.002, color=(0, 114, 178), visible=False,
                                           cast_shadow=False),
            "shaft": scene.add_arrows(f"{prefix}/shaft", points=np.zeros((1, 2, 3), np.float32),
                                      colors=(60, 60, 60), shaft_radius=0.0015, head_radius=0.003,
                                      head_length=0.006, visible=False),
            "force": scene.add_arrows(f"{prefix}/force", points=np.zeros((1, 2, 3), np.float32),
                                      colors=(0, 158, 115), shaft_radius=0.0012, head_radius=0.004,
                                      head_length=0.008, visible=False),
            "label": scene.add_label(f"{prefix}/label", text="", visible=False),
        }

    def draw(self, session_id: int) -> None:
        """Update the stylus, the force arrow, the label, the status line and the plot from the loop."""
        contact = self.desk.contact(session_id)
        stroking = self.desk.stroking(session_id)
        now = time.monotonic()
        if contact is None:
            return
        self._ensure_nodes()
        nodes = self._nodes
        touching = bool(stroking and contact.touching)
        magnitude = float(np.linalg.norm(contact.force)) if stroking else 0.0
        if stroking:
            shown_tip = contact.display if touching else contact.tip
            outward = contact.normal if touching else np.array([0.0, 0.0, 1.0])
            nodes["tip"].position = tuple(shown_tip)
            shaft = np.array([[shown_tip + 0.06 * outward, shown_tip + 0.004 * outward]], dtype=np.float32)
            nodes["shaft"].points = shaft
            for key in ("tip", "shaft"):
                nodes[key].visible = True
        elif nodes["tip"].visible:
            for node in nodes.values():
                node.visible = False
        if touching:
            nodes["contact"].position = tuple(contact.proxy)
            colour = force_colour(magnitude, float(self.desk.limits.max_force_n))
            end = contact.proxy + ARROW_M_PER_N * contact.force
            nodes["force"].points = np.array([[contact.proxy, end]], dtype=np.float32)
            nodes["force"].colors = np.array(colour, dtype=np.uint8)
            organ = self.organs[contact.organ_id]
            nodes["label"].text = organ.name
            nodes["label"].position = tuple(contact.proxy + 0.012 * contact.normal)
            for key in ("contact", "force", "label"):
                nodes[key].visible = True
            status = (f"Touching **{escape_markdown(organ.name)}** ({escape_markdown(contact.tissue or '')}): "
                      f"{magnitude:.2f} N at {1000 * contact.depth:.1f} mm")
        else:
            if self._drawn_touching:
                for key in ("contact", "force", "label"):
                    nodes[key].visible = False
            status = "Pressing, not touching anything." if stroking else "Not touching."
        self._drawn_touching = touching
        if self.gui is None:
            return
        if status != self._status:
            self.status.content = status
            self._status = status
        if now - self._last_plot >= 1.0 / PLOT_RATE_HZ:
            self._last_plot = now
            self._times.append(now)
            self._forces.append(magnitude)
            t = np.asarray(self._times) - now
            self.plot.data = (t, np.asarray(self._forces))
            if self.loop_text.content != self.desk.stats_text:
                self.loop_text.content = self.desk.stats_text


class StylusService:
    """Wires the stylus into a :class:`~server.app.RibcageApp`: tasks on its UI thread, drag bindings on its
    scene tiers, one :class:`StylusView` per browser, dents only from presenters."""

    #: The lesson's touch is drawn for every browser, under its own name.
    LESSON_STROKE = -1

    def __init__(self, app, *, mode: str | None = None) -> None:
        self.app = app
        self.desk = StylusDesk(app.sim.organs, app.sim.rigid_ids, app.sim, mode=mode)
        self.views: dict[int, StylusView] = {}
        self.lesson_view: StylusView | None = None

    def start(self) -> StylusService:
        self.desk.start()
        self.view_changed(self.app.view_state)
        self.app.scheduler.every("stylus", 60.0, self.desk.tick)
        self.app.scheduler.every("stylus drawing", 30.0, self._draw)
        return self

    def stop(self) -> None:
        self.desk.stop()

    # --- hooks the app calls (UI thread) -----------------------------------------------------

    def tier_built(self, tier) -> None:
        for handle, _organ_id, _region in tier.part_handles():
            handle.on_drag("left", modifier=STYLUS_MODIFIER)(self._on_drag)

    def offered(self) -> bool:
        """Self-paced students each see their own breathing (from shared breath tables) while the loop feels
        the one shared thorax, so a stylus there would press a lung that is not where the student sees it;
        until each student has surfaces of their own, the stylus is offered in lecture mode only."""
        lessons = self.app.lessons
        return lessons is None or getattr(lessons, "presenters_allowed", True)

    def session_built(self, session) -> None:
        if not self.offered():
            return
        view = StylusView(self.desk, session.client.scene, session.client.gui, self.app.sim.organs)
        view.build_gui(lambda depth: self._set_depth(session.id, depth))
        self.views[session.id] = view

    def forget(self, session) -> None:
        self.views.pop(session.id, None)
        self.desk.forget(session.id)

    def view_changed(self, state) -> None:
        organs = self.app.sim.organs
        hidden = [organ_id for organ_id, organ in organs.items()
                  if not state.group_visible(organ.group) or not state.organ_visible(organ_id)]
        self.desk.set_hidden(hidden)

    # --- events ------------------------------------------------------------------------------

    async def _on_drag(self, event) -> None:
        # async: viser awaits it on its event loop, which keeps start, update and end in order.
        session = self.app.sessions.get(event.client_id)
        if session is None or session.id not in self.views:
            return
        if event.phase == "end":
            self.desk.end(session.id)
            return
        camera = event.client.camera
        screen = event.start_screen_pos if event.phase == "start" else event.end_screen_pos
        origin, direction = camera_ray(camera.position, camera.wxyz, camera.fov, camera.aspect, screen)
        hit = self.desk.pick(origin, direction)
        if event.phase == "start":
            if hit is None:
                return
            view = self.views.get(session.id)
            depth = view.depth_mm if view is not None else DEFAULT_DEPTH_MM
            if not self.desk.begin(session.id, hit, depth, dents=session.presenter):
                session.notify("Stylus", "Every stylus slot is in use; try again in a moment.")
        else:
            self.desk.slide(session.id, hit)

    def _set_depth(self, session_id: int, depth_mm: float) -> None:
        view = self.views.get(session_id)
        if view is not None:
            view.depth_mm = depth_mm
        self.desk.set_depth(session_id, depth_mm)

    def scripted_touch(self, touch) -> None:
        """A lesson step's stylus press (``server.lessons.StylusTouch``: organ, at = "centre" or a point,
        depth_mm, duration_s), seen by every browser and denting as a presenter's would. Aimed from the
        leading presenter's camera (or the thorax's front) at the point, so it lands on the face in view.
        ``ValueError`` when the organ cannot be reached from there."""
        organs = self.app.sim.organs
        if touch.organ not in organs:
            raise ValueError(f"scripted touch: unknown organ {touch.organ!r}")
        target = (self.desk.surfaces.positions(touch.organ).mean(axis=0) if isinstance(touch.at, str)
                  else np.asarray(touch.at, dtype=float))
        lead = self.app.sessions.get(self.app.lead_id) if self.app.lead_id is not None else None
        eye = (np.asarray(lead.client.camera.position, dtype=float) if lead is not None
               else target + np.array([0.0, 0.6, 0.0]))
        direction = target - eye
        direction /= np.linalg.norm(direction)
        hit = self.desk.pick(eye, direction, only=touch.organ)
        if hit is None:
            raise ValueError(f"scripted touch: {touch.organ!r} cannot be reached from the camera")
        if self.lesson_view is None:
            self.lesson_view = StylusView(self.desk, self.app.server.scene, None, organs, prefix="/lesson_stylus")
        self.desk.begin(self.LESSON_STROKE, hit, float(touch.depth_mm), dents=True,
                        duration_s=float(touch.duration_s) + 2 * PRESS_RAMP_S, slot=LESSON_SLOT)

    def _draw(self) -> None:
        if self.lesson_view is not None:
            with self.app.server.atomic():
                self.lesson_view.draw(self.LESSON_STROKE)
        for session_id, view in list(self.views.items()):
            session = self.app.sessions.get(session_id)
            if session is None or not self.app._connected(session):
                continue
            with session.client.atomic():
                view.draw(session_id)
