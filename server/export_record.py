"""Records lesson steps as viser scene recordings (``.viser`` files) from the real simulation.

The scene is built exactly as the live viewer builds it for its followers: a
:class:`~server.scene.SceneTier` at the bounded level of detail in ``server.scene`` of a viser
server bound to 127.0.0.1 on a free port, which no browser ever visits. viser's scene serializer
snapshots that scope and then records every later scene message; the thorax is stepped by hand,
one recorded frame at a time, so the file does not depend on how fast the machine is.

Why the bounded tier: its coarse meshes are moved by a few fitted bones, about 200 bytes a frame
per organ against 12 bytes per vertex, so a breath costs kilobytes instead of megabytes (measured
on the procedural thorax, 5 s at 20 fps: 1.5 MB bounded, 19 MB coarse, 26 MB full).

A periodic pattern is recorded for exactly one period from the beginning of a breath, so viser's
looping playback joins end to start without a jump (measured: under 0.5 mm on the first cycle
after a pattern change). The camera travels as viser's *initial camera*: part of the snapshot, so
the player starts at the step's view and "Reset view" returns to it, while the reader can still
orbit freely as the breath loops. (viser also records ordinary camera moves, but they would pull
the reader's view back at every loop.)
"""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import dataclass, replace
from typing import Self

from .camera import scene_bounds
from .export_lesson import ExportStep
from .labels import LabelLayer
from .lesson_scene import AnnotationLayer, camera_shot
from .scene import SceneModel, SceneTier
from .sim_loop import SETTLE_STEPS, SimLoop

__all__ = ["FPS_RANGE", "LessonRecorder", "StepRecording", "recording_seconds"]

FPS_RANGE = (1.0, 60.0)
# The recording detail: the followers' level (see the module docstring).
DETAIL = "bounded"
# A still step (a held breath, a pause, apnoea) is a short loop: there is nothing to play, only a view.
STILL_SECONDS = 2.0
# The simulation thread only publishes here (it never advances by itself while paused); a fast
# loop answers each hand-made step within a millisecond.
_SIM_RATE_HZ = 1000.0
_FRAME_TIMEOUT_S = 30.0
_DEFAULT_FOV_DEG = 75.0


@dataclass(frozen=True)
class StepRecording:
    data: bytes
    """The ``.viser`` file."""
    seconds: float
    frames: int
    looped: bool
    """True when the recording is one whole period of the pattern, so it loops seamlessly."""
    still: bool
    """Nothing moves: a held breath, a pause, or a pattern that does not breathe (apnoea)."""
    camera: dict
    """position, look_at, up (RAS metres) and fov_deg: the view the recording starts with."""


def recording_seconds(step: ExportStep, period_s: float | None, max_seconds: float) -> tuple[float, bool]:
    """Playback seconds to record for ``step``, and whether that is one whole breathing period.

    One breath, whatever the step's own duration: it loops without a seam for as long as the
    reader stays on the step.
    """
    breathing = step.breathing
    if breathing.still or period_s is None:
        return min(STILL_SECONDS, max_seconds), False
    seconds = float(period_s) / breathing.speed
    if seconds <= max_seconds:
        return seconds, True
    return float(max_seconds), False


class LessonRecorder:
    """One thorax, one private viser server, one scene tier; records steps one after another.

    Use as a context manager. ``thorax`` is ``anatomy.build_thorax()`` or anything honouring the
    same contract (the tests' double).
    """

    def __init__(self, thorax, *, fps: float = 20.0, max_seconds: float = 60.0) -> None:
        low, high = FPS_RANGE
        if not (math.isfinite(fps) and low <= fps <= high):
            raise ValueError(f"--fps {fps!r} is out of range; allowed {low:g} to {high:g}")
        if not (math.isfinite(max_seconds) and 0.0 < max_seconds <= 600.0):
            raise ValueError(f"--max-seconds-per-step {max_seconds!r} is out of range; allowed (0, 600]")
        self.fps = float(fps)
        self.max_seconds = float(max_seconds)
        self.sim = SimLoop(thorax, rate_hz=_SIM_RATE_HZ)
        self.model = SceneModel(thorax.organs, self.sim.rigid_ids, self.sim.deformable_ids)
        self.centre, self.radius = scene_bounds(thorax.organs)
        self._recorded_s = 0.0
        self._view_version = 0
        self.server = None
        self._tier: SceneTier | None = None
        self._labels: LabelLayer | None = None
        self._annotations: AnnotationLayer | None = None
        self._recorded: dict[tuple, StepRecording] = {}

    # --- lifecycle ---------------------------------------------------------------------------

    def __enter__(self) -> Self:
        import viser

        self.model.lod(DETAIL)  # decimate and fit skins before the first step (about a second)
        self.sim.set_paused(True)
        self.sim.start()
        try:
            with _quiet():
                self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        except BaseException:
            self.sim.stop()
            raise
        self.server.scene.set_up_direction("+z")
        # The tier's keyframe budget follows the recording's own time (see SceneTier's clock).
        self._tier = SceneTier(self.server.scene, self.model, DETAIL, clock=lambda: self._recorded_s)
        self._labels = LabelLayer(self.server.scene, self.model)
        self._annotations = AnnotationLayer(self.server.scene, self.model)
        return self

    def __exit__(self, *exc) -> None:
        self.sim.stop()
        if self.server is not None:
            with _quiet():
                self.server.stop()

    # --- recording ---------------------------------------------------------------------------

    def record(self, step: ExportStep) -> StepRecording:
        """The step's recording; a step that shows exactly what an earlier one showed (a quiz
        after the explanation, say) gets that step's recording, the same object."""
        from anatomy.patterns import make_pattern

        breathing = step.breathing
        period = make_pattern(breathing.pattern, **dict(breathing.params)).period_s
        seconds, looped = recording_seconds(step, period, self.max_seconds)
        # At rest for the key; the recording aims at the target where the step's first frame has it.
        camera = self.camera_pose(step, None)
        key = (
            breathing,
            replace(step.view, version=0),
            step.annotations,
            tuple(
                (name, tuple(value) if isinstance(value, list) else value) for name, value in camera.items()
            ),
            seconds,
        )
        if key not in self._recorded:
            still = breathing.still or period is None
            self._recorded[key] = self._record(step, seconds, looped, still)
        return self._recorded[key]

    def _record(self, step: ExportStep, seconds: float, looped: bool, still: bool) -> StepRecording:
        frame = self._prepare(step)
        frames = max(1, round(seconds * self.fps))
        dt = seconds / frames
        camera = self.camera_pose(step, frame)
        view = self._show(step, frame, camera)
        serializer = self.server.get_scene_serializer()
        simulated_dt = dt * step.breathing.speed
        for _ in range(1, frames):
            serializer.insert_sleep(dt)
            self._recorded_s += dt
            if not still:
                frame = self._latest_after(lambda thorax: thorax.advance(simulated_dt))
                self._tier.apply_frame(frame)
                self._labels.apply(view, frame)
                self._annotations.follow(frame)
        # The last sleep makes the file exactly one period long: the loop restarts on the beat.
        serializer.insert_sleep(dt)
        self._recorded_s += dt
        return StepRecording(serializer.serialize(), seconds, frames, looped, still, camera)

    def camera_pose(self, step: ExportStep, frame) -> dict:
        """The step's camera as it aims with the thorax in ``frame`` (None: at rest)."""
        shot = camera_shot(step.camera, self.model, frame, self.centre, self.radius)
        return {
            "position": [round(float(v), 4) for v in shot.pose.position],
            "look_at": [round(float(v), 4) for v in shot.pose.look_at],
            "up": [float(v) for v in shot.up],
            "fov_deg": round(math.degrees(shot.fov_rad), 3) if shot.fov_rad is not None else _DEFAULT_FOV_DEG,
        }

    # --- helpers -----------------------------------------------------------------------------

    def _prepare(self, step: ExportStep):
        """Put the simulation into the step's breathing, at the start of a breath; the first frame."""
        breathing = step.breathing
        sim = self.sim
        sim.command("set_pattern", breathing.pattern, **dict(breathing.params))
        sim.command("set_exaggeration", float(breathing.exaggeration))
        if breathing.inspiration is not None:
            sim.command("set_inspiration", float(breathing.inspiration))
            # A held breath does not move time; these steps let the soft tissue reach the held shape.
            for _ in range(SETTLE_STEPS - 1):
                self._latest_after(lambda thorax: thorax.advance(1.0 / self.fps))
            return self._latest_after(lambda thorax: thorax.advance(1.0 / self.fps))

        def restart(thorax) -> None:
            # A one-period recording must begin where a breath begins; advance(0) solves that pose.
            thorax.time = 0.0
            thorax.advance(0.0)

        return self._latest_after(restart)

    def _latest_after(self, change):
        """The first frame published after ``change(thorax)``."""
        # The loop publishes only under its lock, so any frame newer than the one current when the
        # change is made (under the same lock) shows it; a frame from an earlier command cannot.
        with self.sim.lock:
            self.sim.apply(change)
            seq = self.sim.bus.latest().seq
        frame = self.sim.bus.wait_newer(seq, _FRAME_TIMEOUT_S)
        if frame is None:
            raise RuntimeError(f"the simulation published no frame within {_FRAME_TIMEOUT_S:g} s")
        return frame

    def _show(self, step: ExportStep, frame, camera: dict):
        # A tier skips a view whose version it has seen; steps' views are made independently.
        self._view_version += 1
        view = replace(step.view, version=self._view_version)
        tier = self._tier
        if not tier.built:
            tier.build(view, frame)
        else:
            tier.apply_view(view)
            tier.apply_frame(frame)
        self._labels.apply(view, frame)
        self._annotations.show(step.annotations, frame)
        initial = self.server.initial_camera
        initial.position = tuple(camera["position"])
        initial.look_at = tuple(camera["look_at"])
        initial.up = tuple(camera["up"])
        initial.fov = math.radians(camera["fov_deg"])
        return view


@contextlib.contextmanager
def _quiet():
    # viser prints a banner and "Server stopped" even when not verbose; the export has its own output.
    with contextlib.redirect_stdout(io.StringIO()):
        yield
