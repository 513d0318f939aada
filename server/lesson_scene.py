"""What a lesson step puts in one browser's 3-D view: where its camera goes, and its annotations.

A lesson names places as *targets*: a point (RAS metres, fixed in space) or an organ id, meaning the
point that organ's label sits on, which moves with the organ (``docs/lessons.md``). This module turns
targets into points in a given frame, camera moves into poses, and draws the step's annotations (a
one-line label, an optional arrow) in a browser's own ``client.scene``, so each browser can have its
own text size and, self-paced, its own simulation. Labels are viser's WebGL text, never HTML.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .camera import PRESETS, CameraPose
from .lessons import EASINGS, Annotation, CameraMove
from .scene import SceneModel, rotate

__all__ = ["ANNOTATION_ROOT", "AnnotationLayer", "CameraShot", "camera_shot", "target_point"]

log = logging.getLogger(__name__)

ANNOTATION_ROOT = "/lesson/annotations"
# Distance from the look-at point, in bounding radii, when a preset names none (server/camera.py's).
_PRESET_DISTANCE_RADII = 1.9
# Move an annotation only when its target moved this far (m): half a millimetre is invisible.
_MOVE_TOLERANCE_M = 5e-4
# Okabe & Ito vermillion: distinct from every tissue colour and from the highlight palette's first.
_ARROW_COLOUR = (213, 94, 0)
_ARROW_SHAFT_M = 0.0015
_ARROW_HEAD_M = 0.005
_ARROW_HEAD_LENGTH_M = 0.012


def target_point(model: SceneModel, frame, target) -> np.ndarray:
    """Where ``target`` is in ``frame`` (None: at rest). An organ the model lacks (a lesson written
    for another manifest) raises ``KeyError`` naming it."""
    if not isinstance(target, str):
        return np.asarray(target, dtype=float)
    spec = model.specs.get(target)
    if spec is None:
        raise KeyError(f"the model has no organ {target!r}")
    if frame is not None and spec.kind == "rigid":
        wxyz = frame.rigid_wxyz[spec.index]
        # A rigid pose maps rest points p to R p + t (the scene nodes split t around their anchors).
        return rotate(wxyz[None], spec.label_point[None])[0] + frame.rigid_position[spec.index]
    if frame is not None and spec.kind == "deformable" and target in frame.deformed:
        return np.asarray(frame.deformed[target][spec.label_vertex], dtype=float)
    return np.asarray(spec.label_point, dtype=float)


@dataclass(frozen=True)
class CameraShot:
    """A resolved camera move: the pose to reach, how, and the lens and up to set on the way."""

    pose: CameraPose
    duration_s: float
    easing: object
    """The curve (``server.lessons.EASINGS`` value) for ``CameraTween``."""
    up: tuple[float, float, float]
    fov_rad: float | None


def camera_shot(move: CameraMove, model: SceneModel, frame, centre: np.ndarray, radius: float) -> CameraShot:
    """The pose ``move`` asks for with the thorax as it is in ``frame``."""
    look_at = target_point(model, frame, move.look_at) if move.look_at is not None else np.asarray(centre)
    if move.preset is not None:
        direction = np.asarray(PRESETS[move.preset], dtype=float)
        direction /= np.linalg.norm(direction)
        distance = move.distance_m if move.distance_m is not None else _PRESET_DISTANCE_RADII * radius
        position = look_at + distance * direction
    else:
        position = np.asarray(move.position, dtype=float)
    return CameraShot(
        CameraPose(np.asarray(position, dtype=float), np.asarray(look_at, dtype=float)),
        float(move.duration_s),
        EASINGS[move.easing],
        tuple(float(v) for v in move.up),
        math.radians(move.fov_deg) if move.fov_deg is not None else None,
    )


@dataclass
class _Shown:
    annotation: Annotation
    label: object
    arrow: object | None
    at: np.ndarray
    to: np.ndarray | None


class AnnotationLayer:
    """One browser's lesson annotations, in its ``client.scene`` (UI thread only)."""

    def __init__(self, api, model: SceneModel, scale: float = 1.0) -> None:
        self.api = api
        self.model = model
        self.scale = float(scale)
        self._shown: list[_Shown] = []

    @property
    def shown(self) -> tuple[Annotation, ...]:
        return tuple(item.annotation for item in self._shown)

    def _ends(self, annotation: Annotation, frame) -> tuple[np.ndarray, np.ndarray | None]:
        at = target_point(self.model, frame, annotation.at)
        to = target_point(self.model, frame, annotation.arrow_to) if annotation.arrow_to is not None else None
        return at, to

    def show(self, annotations: tuple[Annotation, ...], frame) -> None:
        """Replace what is shown by ``annotations``; a target the model lacks is skipped and logged."""
        self.clear()
        for index, annotation in enumerate(annotations):
            try:
                at, to = self._ends(annotation, frame)
            except KeyError as error:
                log.warning("annotation %r not shown: %s", annotation.text, error)
                continue
            name = f"{ANNOTATION_ROOT}/{index:02d}"
            label = self.api.add_label(
                f"{name}/label",
                annotation.text,
                font_size_mode="screen",
                font_screen_scale=self.scale,
                depth_test=False,
                anchor="bottom-center",
                position=tuple(at),
            )
            arrow = None
            if to is not None:
                arrow = self.api.add_arrows(
                    f"{name}/arrow",
                    np.array([[at, to]], dtype=np.float32),
                    _ARROW_COLOUR,
                    shaft_radius=_ARROW_SHAFT_M,
                    head_radius=_ARROW_HEAD_M,
                    head_length=_ARROW_HEAD_LENGTH_M,
                )
            self._shown.append(_Shown(annotation, label, arrow, at, to))

    def follow(self, frame) -> None:
        """Move annotations whose organ targets moved in ``frame`` (points stay where they are)."""
        for item in self._shown:
            at, to = self._ends(item.annotation, frame)
            moved_at = np.abs(at - item.at).max() > _MOVE_TOLERANCE_M
            moved_to = to is not None and np.abs(to - item.to).max() > _MOVE_TOLERANCE_M
            if moved_at:
                item.label.position = tuple(at)
                item.at = at
            if moved_to:
                item.to = to
            if item.arrow is not None and (moved_at or moved_to):
                item.arrow.points = np.array([[item.at, item.to]], dtype=np.float32)

    def clear(self) -> None:
        for item in self._shown:
            for handle in (item.label, item.arrow):
                if handle is None:
                    continue
                try:
                    handle.remove()
                except Exception:  # the browser may have gone; nothing to undo
                    log.debug("removing an annotation failed", exc_info=True)
        self._shown.clear()
