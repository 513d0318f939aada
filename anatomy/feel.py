"""How each tissue feels under a haptic stylus: stiffness, damping, friction and a pseudo-haptic lag.

Keyed by the organ ``tissue`` strings of :mod:`anatomy.ids`. Stiffness and damping are fractions of the
device's maximum (HAPI, CHAI3D and OpenHaptics all state surface stiffness relative to what the device
can render, so one table suits a 400 N/m Touch and a 5000 N/m delta alike); the force loop multiplies
them by the device's limits. Friction coefficients are the static and dynamic half-angles (as tangents)
of the friction cone. The lag factor is for mouse users, who cannot be pushed back: 0 draws the stylus
where the hand put it, 1 holds it on the surface, so stiff tissue is *seen* to resist.

Every number here is a tunable design value chosen so that organs are told apart by feel (bone and
cartilage stiff, the diaphragm firmer than lung, lung soft, pleura and pericardium slippery), following
the presets convention above; none is a measurement of living tissue.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType

from .ids import TISSUES

__all__ = ["TISSUE_FEEL", "TissueFeel", "tissue_feel"]


@dataclass(frozen=True)
class TissueFeel:
    """The haptic properties of one tissue (see the module docstring for units and conventions)."""

    tissue: str
    """One of `anatomy.ids.TISSUES`."""
    stiffness: float
    """Fraction of the device's maximum stiffness, in (0, 1]."""
    damping: float
    """Fraction of the device's maximum damping, in [0, 1]."""
    static_friction: float
    """Static friction coefficient (tangent of the cone the proxy sticks inside), >= 0."""
    dynamic_friction: float
    """Dynamic friction coefficient while sliding, 0 <= dynamic <= static."""
    lag: float
    """Pseudo-haptic lag in [0, 1]: the share of the penetration the drawn stylus gives back."""

    def __post_init__(self) -> None:
        where = f"TissueFeel({self.tissue!r})"
        if self.tissue not in TISSUES:
            raise ValueError(f"{where}: tissue is not one of {TISSUES}")
        for item in fields(self)[1:]:
            value = getattr(self, item.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{where}: {item.name} must be a finite number, got {value!r}")
        if not 0.0 < self.stiffness <= 1.0:
            raise ValueError(f"{where}: stiffness {self.stiffness!r} is not a fraction in (0, 1]")
        for name in ("damping", "lag"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{where}: {name} {getattr(self, name)!r} is not a fraction in [0, 1]")
        if not 0.0 <= self.dynamic_friction <= self.static_friction:
            raise ValueError(
                f"{where}: friction must satisfy 0 <= dynamic ({self.dynamic_friction!r}) "
                f"<= static ({self.static_friction!r})"
            )


def _table() -> Mapping[str, TissueFeel]:
    rows = (
        # tissue,     stiffness, damping, static, dynamic, lag
        # Cortical bone: the stiffest thing in the chest, rendered near the device's limit.
        ("bone",       0.90, 0.10, 0.20, 0.15, 0.95),
        # Hyaline cartilage: firm but visibly less than bone; smooth, so little friction.
        ("cartilage",  0.60, 0.15, 0.12, 0.08, 0.70),
        # Central tendon of the diaphragm: firmer than its muscle.
        ("tendon",     0.50, 0.20, 0.30, 0.20, 0.60),
        # The trachea's cartilage rings make it firmer than muscle.
        ("airway",     0.45, 0.20, 0.25, 0.18, 0.55),
        ("disc",       0.50, 0.25, 0.30, 0.20, 0.60),
        # Diaphragm and intercostals: the thesis could not tell the diaphragm from the lung; here it
        # is more than twice as stiff.
        ("muscle",     0.35, 0.30, 0.35, 0.25, 0.45),
        # Heart in its pericardium: muscle-like, but the serous layer slides.
        ("heart",      0.30, 0.30, 0.10, 0.07, 0.40),
        # Lung: soft and viscous under a lubricated pleura.
        ("lung",       0.15, 0.40, 0.05, 0.03, 0.20),
    )
    table = {row[0]: TissueFeel(*row) for row in rows}
    missing = set(TISSUES) - set(table)
    assert not missing, f"no feel for tissues {sorted(missing)}"
    return MappingProxyType({tissue: table[tissue] for tissue in TISSUES})


TISSUE_FEEL: Mapping[str, TissueFeel] = _table()
"""Tissue -> its feel, in the order of `anatomy.ids.TISSUES` (read-only)."""


def tissue_feel(tissue: str) -> TissueFeel:
    """The feel of ``tissue``; ValueError naming the known tissues (and the closest) if unknown."""
    try:
        return TISSUE_FEEL[tissue]
    except (KeyError, TypeError):
        close = difflib.get_close_matches(str(tissue), list(TISSUE_FEEL), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown tissue {tissue!r}{hint} (known: {', '.join(TISSUE_FEEL)})") from None
