"""The viewer application: one shared simulation streamed to every browser with viser.

Threads (see ``docs/architecture.md``):

* ``ribcage-sim`` (:class:`~server.sim_loop.SimLoop`) steps the thorax at a fixed rate and
  publishes frames; it never touches viser. ``ribcage serve`` runs it in a child process
  (:class:`~server.sim_process.SimProcess`) so it does not share the GIL with the streams.
* ``ribcage-ui`` (:class:`~server.streaming.Scheduler`) owns every viser handle: the broadcast
  stream at the follower rate, each presenter's full-detail stream at the presenter rate,
  readouts, labels, camera moves, and the jobs GUI callbacks post.
* viser's event loop sends what the UI thread queued, per connection, latest value first.

Use :func:`create_app` (it starts everything) or construct :class:`RibcageApp` and call ``start``.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import time
import warnings

import numpy as np
import viser
from viser import _messages as viser_messages

from .actions import Actions
from .assets import Assets
from .camera import CameraPose, CameraTween, preset_pose, scene_bounds
from .controls import GROUP_TITLES, REGION_TITLES
from .labels import LabelLayer
from .lecture import InboundGuard, PresenterPolicy
from .native_threads import use_one_blas_thread
from .readouts import ReadoutHistory, chart_data, chart_series, on_pattern_scale
from .scene import DETAIL_LEVELS, SceneModel, SceneTier
from .session import ClientSession
from .sim_loop import SimLoop
from .streaming import Scheduler
from .stylus import StylusService
from .text import describe_scene, escape_markdown, format_readouts
from .view_state import ViewState
from .viser_tuning import (
    drop_connections,
    install_encoding_cache,
    install_loop_safe_events,
    raise_window_limit,
)

__all__ = ["RibcageApp", "create_app"]

log = logging.getLogger("ribcage.server")

DEFAULT_RATES = {"sim": 60.0, "presenter": 60.0, "follower": 20.0, "readouts": 10.0}
CAMERA_RATE_HZ = 30.0
LABEL_RATE_HZ = 5.0
TEXT_RATE_HZ = 2.0
# At most this many followers may switch to the full-detail stream: each costs server CPU that
# the simulation and the other browsers share.
MAX_FULL_DETAIL_FOLLOWERS = 4
_LABEL_SCALE = {"standard": 1.0, "projector": 2.2, "low-end": 1.0}


class RibcageApp:
    """The server side of the browser viewer, wired to any object honouring the thorax contract.

    Args:
        thorax: ``anatomy.build_thorax()`` or a test double with the same surface, simulated on a
            thread of this process.
        simulation: instead of ``thorax``, a prepared :class:`~server.sim_process.SimProcess`
            (``ribcage serve`` uses one, so browsers cannot slow the simulation).
        host / port: where to listen (port 0 picks a free port; read :attr:`port`).
        pattern: optional breathing pattern to start with (ValueError if unknown).
        presenter_key: fixed presenter key (implies key mode even on loopback).
        require_key: ask for the key even on a loopback bind (behind a reverse proxy every
            browser seems to come from this machine).
        rates: override any of ``DEFAULT_RATES`` (Hz).
        follower_detail: level of detail of the broadcast stream (``"bounded"``, ``"coarse"``
            or ``"full"``; the benchmark compares them).
        stylus: give every browser the simulated haptic stylus (``server.stylus``), with its 1 kHz
            force loop; ``haptics_mode`` picks the loop's host (``"thread"`` or ``"process"``).
        lessons: run lessons (``server.lesson_runtime.LessonSetup``): a picker, a lesson to start
            with, lecture or self-paced mode. None: the free viewer only.
    """

    def __init__(
        self,
        thorax=None,
        *,
        simulation=None,
        host: str = "127.0.0.1",
        port: int = 8080,
        pattern: str | None = None,
        presenter_key: str | None = None,
        require_key: bool = False,
        rates: dict | None = None,
        follower_detail: str = "bounded",
        verbose: bool = False,
        stylus: bool = True,
        haptics_mode: str | None = None,
        lessons=None,
    ) -> None:
        if follower_detail not in DETAIL_LEVELS:
            raise ValueError(f"follower_detail={follower_detail!r} is not one of {DETAIL_LEVELS}")
        self.rates = {**DEFAULT_RATES, **(rates or {})}
        for name, value in self.rates.items():
            if not (math.isfinite(value) and 0.5 <= value <= 240.0):
                raise ValueError(f"rate {name}={value!r} Hz is out of range; allowed 0.5 <= rate <= 240")
        self.host, self.requested_port, self.verbose = host, int(port), verbose
        self.follower_detail = follower_detail
        if (thorax is None) == (simulation is None):
            raise ValueError("give either thorax= (simulated in this process) or simulation= (a SimProcess)")
        if simulation is not None and not simulation.organs:
            simulation.prepare()
        self.sim = simulation if simulation is not None else SimLoop(thorax, rate_hz=self.rates["sim"])
        if pattern is not None:
            self.sim.command("set_pattern", pattern)
        organs = self.sim.organs
        self.model = SceneModel(organs, self.sim.rigid_ids, self.sim.deformable_ids)
        self.model.lod(follower_detail)  # fit skins and decimate before the first browser arrives
        self.centre, self.radius = scene_bounds(organs)
        self.history = ReadoutHistory()
        self.sim.add_listener(self.history.add_frame)
        self.view_state = ViewState()
        self.explicit: dict = {}
        self.error: str | None = None
        self.scrub_origin: tuple[float, float] | None = None
        self.scrub_fraction = 0.0
        self.policy = PresenterPolicy(host, key=presenter_key, require_key=require_key)
        self.assets = Assets()
        self.scheduler = Scheduler()
        self.actions = Actions(self)
        self.sessions: dict[int, ClientSession] = {}
        self.lead_id: int | None = None
        self.server: viser.ViserServer | None = None
        self.broadcast: SceneTier | None = None
        self.guard: InboundGuard | None = None
        self._chart_cache: dict = {}
        self._started = False
        self.stylus = None
        self._stylus_options = {"mode": haptics_mode} if stylus else None
        # The lesson runtime (server/lecture_lessons.py or server/self_paced.py); hooks below.
        self.lessons = lessons.runtime(self) if lessons is not None else None

    # --- lifecycle ---------------------------------------------------------------------------

    @property
    def port(self) -> int:
        return self.server.get_port() if self.server is not None else self.requested_port

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"

    def start(self) -> RibcageApp:
        if self._started:
            raise RuntimeError("RibcageApp already started")
        self._started = True
        use_one_blas_thread()
        install_encoding_cache()
        install_loop_safe_events()
        # The UI thread never waits for a disconnect to be processed, so a write can land on a
        # connection that closed a moment ago; viser warns about each such buffer. Expected here.
        warnings.filterwarnings("ignore", message=r"Queued a \w+ on a closed connection", category=UserWarning)
        with _quiet(not self.verbose):
            self.server = viser.ViserServer(host=self.host, port=self.requested_port, verbose=self.verbose)
        server = self.server
        raise_window_limit(server._websock_server._broadcast_buffer)
        self._close_share_tunnel_requests()
        self.guard = InboundGuard(self._client_handle, self.address_of, self._describe_uuid)
        self.guard.install(server)
        server.gui.configure_theme(
            show_share_button=False,
            control_width="large",
            show_logo=False,
            titlebar_content=None,
            brand_color=(0, 114, 178),
        )
        server.gui.set_panel_label("Ribcage: the breathing thorax")
        server.scene.set_up_direction("+z")
        initial = preset_pose("anterior", self.centre, self.radius)
        server.initial_camera.position = tuple(initial.position)
        server.initial_camera.look_at = tuple(initial.look_at)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        self.sim.start()
        self.broadcast = SceneTier(server.scene, self.model, self.follower_detail)
        with server.atomic():
            self.broadcast.build(self.view_state, self.sim.bus.latest())
        server.flush()
        if self._stylus_options is not None:
            self.stylus = StylusService(self, **self._stylus_options).start()
            self.stylus.tier_built(self.broadcast)
        server.on_client_connect(lambda client: self.scheduler.post(lambda: self._connect(client)))
        server.on_client_disconnect(lambda client: self.scheduler.post(lambda: self._disconnect(client)))
        scheduler = self.scheduler
        scheduler.every("broadcast stream", self.rates["follower"], self._stream_broadcast)
        scheduler.every("readouts", self.rates["readouts"], self._update_readouts)
        scheduler.every("camera", CAMERA_RATE_HZ, self._update_cameras)
        scheduler.every("labels", LABEL_RATE_HZ, self._update_labels)
        scheduler.every("text", TEXT_RATE_HZ, self._update_text)
        if self.lessons is not None:
            self.lessons.start()
        scheduler.start()
        log.info("serving %s (%s)", self.url, self.policy.mode)
        return self

    def stop(self) -> None:
        self.scheduler.stop()
        if self.lessons is not None:
            self.lessons.stop()
        if self.stylus is not None:
            self.stylus.stop()
        self.sim.stop()
        if self.server is not None:
            drop_connections(self.server)
            with _quiet(not self.verbose):
                self.server.stop()

    def _close_share_tunnel_requests(self) -> None:
        # viser registers these for every client: a forged ShareUrlRequest would make this server
        # open a tunnel to share.viser.studio. The guard drops them too; this is belt and braces.
        websock = self.server._websock_server
        for message_type in (viser_messages.ShareUrlRequest, viser_messages.ShareUrlDisconnect):
            if message_type in websock._incoming_handlers:
                websock.unregister_handler(message_type)

    # --- helpers for the guard and the actions -----------------------------------------------

    def _client_handle(self, client_id: int):
        return self.server.get_clients().get(client_id) if self.server is not None else None

    def address_of(self, client_id: int) -> str:
        try:
            connection = self.server._websock_server._live_connections.get(client_id)
            if connection is not None and connection.remote_address:
                return f"{connection.remote_address[0]}:{connection.remote_address[1]}"
        except Exception:  # only used for log lines; never let it fail an action
            log.debug("no address for client %s", client_id, exc_info=True)
        return "address unknown"

    def _describe_uuid(self, uuid: str):
        for session in list(self.sessions.values()):
            handle = session.client.gui._gui_input_handle_from_uuid.get(uuid)
            if handle is not None:
                return session.id, getattr(handle, "label", "?")
            command = session.client.gui._command_handle_from_uuid.get(uuid)
            if command is not None:
                return session.id, command.label
        return None

    def run_action(self, session: ClientSession, action: str, args: tuple = ()) -> None:
        """Post ``action`` for ``session`` to the UI thread (what every widget and hotkey does)."""
        self.scheduler.post(
            lambda: self.actions.run(session, action, args) if session.id in self.sessions else None
        )

    # --- connections (UI thread) -------------------------------------------------------------

    def _connect(self, client) -> None:
        state = self.server._websock_server._client_state_from_id.get(client.client_id)
        if state is None or state.message_buffer.done:
            # viser runs connect and disconnect callbacks on its thread pool, so a browser that left
            # at once may have had its disconnect handled first: a session made now would never go.
            return
        raise_window_limit(state.message_buffer)
        presenter = self.policy.presents_on_connect()
        if self.lessons is not None and not self.lessons.presenters_allowed:
            presenter = False  # self-paced: every browser runs its own lesson, nobody leads
        session = ClientSession(
            client, presenter=presenter, detail="full" if presenter else "shared", follow=not presenter
        )
        self.sessions[session.id] = session
        if presenter and self.lead_id not in self.sessions:
            self.lead_id = session.id
        session.labels = LabelLayer(client.scene, self.model, _LABEL_SCALE[session.preset])
        self._build_session(session)

        def camera_moved(camera) -> None:
            # Runs on viser's thread pool: only note who moves; the UI thread does the rest.
            if session.presenter and session.tween is None:
                self.lead_id = session.id

        client.camera.on_update(camera_moved)
        log.info(
            "browser %s connected from %s as %s",
            session.id,
            self.address_of(session.id),
            "presenter" if presenter else "follower",
        )

    def _build_session(self, session: ClientSession) -> None:
        client = session.client
        with client.atomic():
            session.build_gui(self, lambda action, args: self.run_action(session, action, args))
            if self.lessons is not None:
                self.lessons.session_built(session)
            if self.stylus is not None:
                self.stylus.session_built(session)
            self._apply_lights(session)
            self._set_tier(session)
        client.flush()
        self._push_readouts(session)
        self._push_text(session)

    def _disconnect(self, client) -> None:
        session = self.sessions.pop(client.client_id, None)
        if session is None:
            return
        if session.stream_task is not None:
            self.scheduler.cancel(session.stream_task)
        if self.lessons is not None:
            self.lessons.session_closed(session)
        if self.stylus is not None:
            self.stylus.forget(session)
        if self.lead_id == session.id:
            self.lead_id = next((s.id for s in self.sessions.values() if s.presenter), None)
        log.info("browser %s disconnected", session.id)

    def _set_tier(self, session: ClientSession) -> None:
        """Give ``session`` a private full-detail tier, or drop it back to the broadcast tier."""
        want_full = session.detail == "full" and self.follower_detail != "full"
        if want_full and session.tier is None:
            tier = SceneTier(session.client.scene, self.model, "full", shadows=session.preset == "standard")
            tier.build(self.view_state, self.sim.bus.latest())
            if self.stylus is not None:
                self.stylus.tier_built(tier)
            session.tier = tier
            session.stream_task = self.scheduler.every(
                f"full stream {session.id}", self.rates["presenter"], lambda: self._stream_session(session)
            )
        elif not want_full and session.tier is not None:
            self.scheduler.cancel(session.stream_task)
            session.stream_task = None
            session.tier.remove()
            session.tier = None

    def _apply_lights(self, session: ClientSession) -> None:
        session.client.scene.configure_default_lights(enabled=True, cast_shadow=session.preset == "standard")

    # --- streams (UI thread) -----------------------------------------------------------------

    def _stream_broadcast(self) -> None:
        frame = self.sim.bus.latest()
        with self.server.atomic():
            self.broadcast.apply_view(self.view_state)
            self.broadcast.apply_frame(frame)
        self.server.flush()

    def _connected(self, session: ClientSession) -> bool:
        # The disconnect job may still be queued behind this task; writing to a closed
        # connection is harmless but makes viser warn.
        state = self.server._websock_server._client_state_from_id.get(session.id)
        return state is not None and not state.message_buffer.done

    def _stream_session(self, session: ClientSession) -> None:
        if session.tier is None or session.id not in self.sessions or not self._connected(session):
            return
        frame = self.sim.bus.latest()
        client = session.client
        with client.atomic():
            session.tier.apply_view(self.view_state)
            session.tier.apply_frame(frame)
        client.flush()

    def chart_series(self, key: str) -> tuple:
        pattern = self.sim.pattern
        return chart_series(key, pattern.volumes, _fvc(pattern))

    def _chart(self, key: str):
        cached = self._chart_cache.get(key)
        if cached is None:
            pattern = self.sim.pattern
            cached = chart_data(key, self.history, pattern.volumes, _fvc(pattern))
            self._chart_cache[key] = cached
        return cached

    def _update_readouts(self) -> None:
        self._chart_cache = {}
        texts = self._readout_texts()
        for session in list(self.sessions.values()):
            if self._connected(session):
                self._push_readouts(session, texts)

    def _readout_texts(self) -> tuple[str, str]:
        latest = self.history.latest or {}
        return format_readouts(latest, self.history.meter), _volumes_table(self.sim.pattern)

    def _push_readouts(self, session: ClientSession, texts: tuple[str, str] | None = None) -> None:
        numbers, volumes = texts or self._readout_texts()
        client = session.client
        with client.atomic():
            session.set_text("numbers", numbers)
            session.set_text("volumes", volumes)
            if session.charts is not None:
                session.charts.update(self._chart)

    def _update_text(self) -> None:
        texts = self._scene_texts()
        for session in list(self.sessions.values()):
            if self._connected(session):
                self._push_text(session, texts)

    def _scene_texts(self) -> tuple[str, str, str] | None:
        """(description, banner, lecture status) shared by every browser, or None before a frame."""
        frame = self.sim.bus.latest()
        if frame is None:
            return None
        view = self.view_state
        shown, hidden = [], []
        for group in self.model.groups:
            (shown if view.group_visible(group) else hidden).append(GROUP_TITLES.get(group, group))
        hidden += [REGION_TITLES.get(r, r) for r in sorted(view.hidden_regions)]
        hidden += [
            self.model.specs[o].organ.name for o in sorted(view.hidden_organs) if o in self.model.specs
        ]
        description = self.sim.pattern.description
        text = describe_scene(
            shown=shown,
            hidden=hidden,
            pattern_description=description,
            phase=str(frame.readouts.get("phase", "")),
            paused=frame.paused,
            holding=frame.holding,
            readouts=on_pattern_scale(frame.readouts, frame.frc_ml),
            exaggeration=frame.exaggeration,
            xray=view.xray,
            labels=view.labels,
        )
        followers = [s for s in self.sessions.values() if not s.presenter]
        following = sum(1 for s in followers if s.follow)
        lecture = "\n\n".join(
            (
                f"**Lecture mode:** {escape_markdown(self.policy.mode)}.",
                f"**Followers:** {len(followers)} connected, {following} following your camera.",
                f"**Presenters:** {sum(1 for s in self.sessions.values() if s.presenter)}.",
            )
        )
        return text, self._banner(frame), lecture

    def _push_text(self, session: ClientSession, texts: tuple[str, str, str] | None = None) -> None:
        texts = texts or self._scene_texts()
        if texts is None:
            return
        description, banner, lecture = texts
        with session.client.atomic():
            session.set_text("description", description)
            session.set_text("banner", banner)
            if session.presenter:
                session.set_text("lecture", lecture)

    def _banner(self, frame) -> str:
        parts = []
        if self.sim.stats().last_error:
            parts.append(f"Simulation stopped by an error: {self.sim.stats().last_error}")
        if frame.exaggeration != 1.0:
            parts.append(f"Motion exaggerated ×{frame.exaggeration:g} (readouts are true values)")
        if frame.holding:
            parts.append("Breathing held")
        elif frame.paused:
            parts.append("Paused")
        return " · ".join(f"**{escape_markdown(p)}**" for p in parts)

    def _update_labels(self) -> None:
        frame = self.sim.bus.latest()
        for session in list(self.sessions.values()):
            if session.labels is not None and self._connected(session):
                with session.client.atomic():
                    session.labels.apply(self.view_state, frame)

    # --- cameras (UI thread) -----------------------------------------------------------------

    def start_camera_preset(self, session: ClientSession, name: str) -> None:
        camera = session.client.camera
        start = CameraPose(np.array(camera.position), np.array(camera.look_at))
        session.tween = CameraTween(start, preset_pose(name, self.centre, self.radius))

    def _update_cameras(self) -> None:
        now = time.monotonic()
        for session in list(self.sessions.values()):
            tween = session.tween
            if tween is not None:
                _place(session.client, tween.pose_at(now))
                if tween.done(now):
                    session.tween = None
        lead = self.sessions.get(self.lead_id) if self.lead_id is not None else None
        if lead is None or not lead.presenter:
            return
        camera = lead.client.camera
        # Plain tuples: one comparison per follower, no numpy (30 followers at 30 Hz).
        target = (tuple(camera.position.tolist()), tuple(camera.look_at.tolist()))
        for session in list(self.sessions.values()):
            if session.presenter or not session.follow or session.tween is not None:
                continue
            if session.last_follow_pose != target:
                _place(session.client, CameraPose(np.array(target[0]), np.array(target[1])))
                session.last_follow_pose = target

    def refresh_follow_widgets(self, session: ClientSession) -> None:
        session.sync_widgets()

    # --- shared state (UI thread) ------------------------------------------------------------

    def scripted_touch(self, touch) -> None:
        """A lesson step's stylus press (see ``StylusService.scripted_touch``); refused without a stylus."""
        if self.stylus is None:
            raise ValueError("this viewer runs without the stylus, so a lesson's touch cannot be shown")
        self.scheduler.post(lambda: self._scripted_touch(touch))

    def _scripted_touch(self, touch) -> None:
        try:
            self.stylus.scripted_touch(touch)
        except ValueError as error:
            log.warning("lesson touch not shown: %s", error)

    def set_view_state(self, state: ViewState) -> None:
        self.view_state = state
        if self.stylus is not None:
            self.stylus.view_changed(state)

    def pattern_changed(self) -> None:
        self._chart_cache = {}

    def shared_changed(self) -> None:
        snapshot = self.actions.snapshot()
        for session in list(self.sessions.values()):
            if session.controls is not None:
                with session.client.atomic():
                    session.controls.sync(snapshot)
        self._update_text()

    def sync_session(self, session: ClientSession) -> None:
        if session.controls is not None:
            session.controls.sync(self.actions.snapshot())

    # --- per-browser settings (UI thread) ----------------------------------------------------

    def apply_display_preset(self, session: ClientSession, preset: str) -> None:
        previous = session.preset
        session.preset = preset
        if previous == "low-end" and preset != "low-end":
            session.detail = "full" if session.presenter else "shared"
        if preset == "low-end":
            # The shared stream is the coarse one (unless the server was started with full detail).
            session.detail = "shared"
        with session.client.atomic():
            if session.css_handle is not None:
                session.css_handle.remove()
                session.css_handle = None
            if preset == "projector":
                session.css_handle = session.client.gui.add_html(self.assets.style("projector"))
            self._apply_lights(session)
            if session.tier is not None:
                session.tier.set_shadows(preset == "standard")
            self._set_tier(session)
            session.labels.set_scale(_LABEL_SCALE[preset], self.view_state, self.sim.bus.latest())
            session.sync_widgets()

    def set_session_detail(self, session: ClientSession, detail: str) -> None:
        if detail not in ("full", "shared"):
            return
        if detail == "full" and not session.presenter:
            full_followers = sum(1 for s in self.sessions.values() if not s.presenter and s.tier is not None)
            if full_followers >= MAX_FULL_DETAIL_FOLLOWERS:
                session.notify(
                    "Full detail is busy",
                    f"At most {MAX_FULL_DETAIL_FOLLOWERS} followers can stream full detail at once.",
                )
                session.sync_widgets()
                return
        session.detail = detail
        with session.client.atomic():
            self._set_tier(session)
            session.sync_widgets()

    def try_presenter_key(self, session: ClientSession, candidate: str) -> None:
        if session.presenter:
            return
        gate = self.policy.gate
        if gate is None:
            return
        address = self.address_of(session.id).rsplit(":", 1)[0]
        accepted, message = gate.attempt(str(candidate), address)
        if not accepted:
            log.warning("refused presenter key from client %s (%s): %s", session.id, address, message)
            session.show_key_result(message)
            return
        log.info("client %s (%s) entered the presenter key and now presents", session.id, address)
        session.presenter = True
        session.follow = False
        session.detail = "full" if session.preset != "low-end" else session.detail
        self.lead_id = session.id
        self._build_session(session)
        session.notify("You are presenting", message)

    # --- status for tests and the benchmark --------------------------------------------------

    def presenters(self) -> list[ClientSession]:
        return [s for s in self.sessions.values() if s.presenter]

    def followers(self) -> list[ClientSession]:
        return [s for s in self.sessions.values() if not s.presenter]


def _place(client, pose: CameraPose) -> None:
    # Position first: viser shifts look_at along with it, then look_at puts the target back.
    with client.atomic():
        client.camera.position = tuple(pose.position)
        client.camera.look_at = tuple(pose.look_at)
    client.flush()


def _fvc(pattern):
    fev1 = getattr(pattern, "fev1_ml", None)
    fvc = getattr(pattern, "fvc_ml", None)
    return (float(fev1), float(fvc)) if fev1 is not None and fvc is not None else None


def _volumes_table(pattern) -> str:
    v = pattern.volumes
    rows = [
        ("RV", v.rv_ml, "residual volume"),
        ("ERV", v.erv_ml, "expiratory reserve"),
        ("VT", v.vt_ml, "tidal volume at rest"),
        ("IRV", v.irv_ml, "inspiratory reserve"),
        ("FRC", v.frc_ml, "RV + ERV"),
        ("IC", v.ic_ml, "VT + IRV"),
        ("VC", v.vc_ml, "ERV + VT + IRV"),
        ("TLC", v.tlc_ml, "VC + RV"),
    ]
    fvc = _fvc(pattern)
    if fvc is not None:
        rows += [
            ("FEV1", fvc[0], "forced expiratory volume in 1 s"),
            ("FVC", fvc[1], "forced vital capacity"),
        ]
    table = "| Volume | L | |\n|---|---|---|\n" + "\n".join(
        f"| {name} | {ml / 1000:.2f} | {escape_markdown(what)} |" for name, ml, what in rows
    )
    if fvc is not None:
        table += f"\n\n**FEV1/FVC** {fvc[0] / fvc[1]:.2f}"
    return table


@contextlib.contextmanager
def _quiet(enabled: bool):
    """viser prints a banner and "Server stopped" with rich even when not verbose."""
    if not enabled:
        yield
        return
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def create_app(thorax=None, host: str = "127.0.0.1", port: int = 8080, **options) -> RibcageApp:
    """Build and start the viewer for ``thorax`` (dependency injection: any contract object), or
    for ``simulation=`` a prepared :class:`~server.sim_process.SimProcess`."""
    return RibcageApp(thorax, host=host, port=port, **options).start()
