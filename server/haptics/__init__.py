"""The simulated haptic stylus's core: devices, touchable surfaces, proxy rendering and the 1 kHz loop.

Knows nothing of viser. The viewer wires it up:

* each simulation frame: ``surfaces.update(positions_from_frame(frame, organs, rigid_ids))`` with the
  organs *without* the stylus's dent;
* each browser's stylus: a :class:`MouseStylus` attached to a loop slot (``loop.attach(slot, stylus)``),
  fed by ``stylus.set_target(point, t)`` / ``stylus.lift()`` from the UI thread;
* per slot, ``loop.contact(slot)`` (proxy, force, organ, face, barycentric weights, depth, normal,
  pseudo-haptic display position) and ``loop.stats()`` for the GUI.
"""

from .devices import DeviceLimits as DeviceLimits
from .devices import DeviceState as DeviceState
from .devices import DeviceUnavailable as DeviceUnavailable
from .devices import HapticDevice as HapticDevice
from .devices import MouseStylus as MouseStylus
from .devices import OpenHapticsDevice as OpenHapticsDevice
from .devices import ScriptedStylus as ScriptedStylus
from .loop import DEFAULT_MODE as DEFAULT_MODE
from .loop import MAX_SLOTS as MAX_SLOTS
from .loop import HapticLoop as HapticLoop
from .loop import LoopSnapshot as LoopSnapshot
from .loop import LoopStats as LoopStats
from .proxy import Contact as Contact
from .proxy import Probe as Probe
from .surfaces import SurfaceSet as SurfaceSet
from .surfaces import TouchableMesh as TouchableMesh
from .surfaces import positions_from_frame as positions_from_frame

__all__ = [
    "DEFAULT_MODE",
    "MAX_SLOTS",
    "Contact",
    "DeviceLimits",
    "DeviceState",
    "DeviceUnavailable",
    "HapticDevice",
    "HapticLoop",
    "LoopSnapshot",
    "LoopStats",
    "MouseStylus",
    "OpenHapticsDevice",
    "Probe",
    "ScriptedStylus",
    "SurfaceSet",
    "TouchableMesh",
    "positions_from_frame",
]
