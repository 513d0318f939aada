"""The names a lesson may use, read from the modules that define them, loaded on first use.

Importing ``server.lessons`` must stay cheap (the command line and the runtime both import it), so
nothing here is imported at module level: the organ table is pure Python, but the camera presets and
patterns pull in numpy, the lobe and diaphragm regions and the exaggeration range pull in the
geometry and simulation packages (numba). Each loader runs once, when a lesson first needs it.
"""

from __future__ import annotations

import ast
import difflib
import importlib.util
from functools import cache
from pathlib import Path

__all__ = [
    "DEFAULT_EASING",
    "DEFAULT_PATTERN",
    "LABEL_SETS",
    "camera_presets",
    "canonical_pattern",
    "charts",
    "default_transition_s",
    "exaggeration_range",
    "group_of",
    "groups",
    "organ_ids",
    "organs_in_group",
    "pattern_names",
    "pattern_specs",
    "readout_names",
    "region_owner",
    "regions",
    "regions_of",
    "speed_range",
    "suggestion",
]

# Every lesson starts from the viewer's defaults and this pattern at its default parameters, so a
# step's state depends only on the steps before it, never on what a presenter did before the lesson.
DEFAULT_PATTERN = "quiet"
DEFAULT_EASING = "ease-in-out"
# ViewState.__post_init__ accepts exactly these (tests/test_lessons_format.py checks it does).
LABEL_SETS: tuple[str, ...] = ("key", "all")


def suggestion(value: object, known, *, list_up_to: int = 12) -> str:
    """ "; did you mean 'x'?" for a close name, else the known names when there are few, else ""."""
    known = list(known)
    if isinstance(value, str):
        close = difflib.get_close_matches(value, known, n=1, cutoff=0.6)
        if close:
            return f"; did you mean {close[0]!r}?"
    if len(known) <= list_up_to:
        return "; known: " + ", ".join(known)
    return ""


# --- Anatomy -------------------------------------------------------------------------------------


@cache
def organ_ids() -> tuple[str, ...]:
    from anatomy.ids import ORGAN_IDS

    return ORGAN_IDS


@cache
def groups() -> tuple[str, ...]:
    from anatomy.ids import GROUPS

    return GROUPS


@cache
def _group_table() -> dict[str, str]:
    from anatomy.ids import ORGAN_IDENTITIES

    return {organ_id: identity.group for organ_id, identity in ORGAN_IDENTITIES.items()}


def group_of(organ_id: str) -> str:
    return _group_table()[organ_id]


@cache
def organs_in_group(group: str) -> tuple[str, ...]:
    return tuple(organ_id for organ_id, owner in _group_table().items() if owner == group)


@cache
def _region_table() -> dict[str, str]:
    # The viewer draws each face region of an organ as its own node (server/scene.py), so these are
    # exactly the names ViewState.hidden_regions can hold for the procedural thorax.
    from anatomy.geometry.diaphragm import REGION_NAMES as DIAPHRAGM_REGIONS
    from anatomy.geometry.relabel import LOBE_NAMES

    table = {region: f"lung_{side}" for side, names in LOBE_NAMES.items() for region in names}
    table.update({region: "diaphragm" for region in DIAPHRAGM_REGIONS})
    return table


def regions() -> tuple[str, ...]:
    return tuple(_region_table())


def region_owner(region: str) -> str:
    """The organ id a face region belongs to."""
    return _region_table()[region]


@cache
def regions_of(organ_id: str) -> tuple[str, ...]:
    """The face regions of an organ; () for an organ drawn in one piece."""
    return tuple(region for region, owner in _region_table().items() if owner == organ_id)


# --- Viewer --------------------------------------------------------------------------------------


@cache
def camera_presets() -> dict[str, tuple[float, float, float]]:
    from server.camera import PRESETS

    return dict(PRESETS)


@cache
def default_transition_s() -> float:
    from server.camera import TRANSITION_S

    return float(TRANSITION_S)


@cache
def charts() -> tuple[str, ...]:
    from server.readouts import CHARTS

    return tuple(CHARTS)


@cache
def readout_names() -> tuple[str, ...]:
    """The keys of ``Thorax.readouts()``.

    They exist only as the dict that method returns, and a Thorax takes seconds to build (numba,
    the meshes), so the keys are read from the method's source instead of from a running one.
    """
    spec = importlib.util.find_spec("anatomy.thorax")
    if spec is None or spec.origin is None:
        raise RuntimeError("anatomy.thorax is not importable, so its readout names are unknown")
    tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if not (isinstance(node, ast.ClassDef) and node.name == "Thorax"):
            continue
        for method in node.body:
            if not (isinstance(method, ast.FunctionDef) and method.name == "readouts"):
                continue
            for statement in ast.walk(method):
                if isinstance(statement, ast.Return) and isinstance(statement.value, ast.Dict):
                    names = tuple(
                        key.value
                        for key in statement.value.keys
                        if isinstance(key, ast.Constant) and isinstance(key.value, str)
                    )
                    if names:
                        return names
    raise RuntimeError(f"found no dict literal returned by Thorax.readouts() in {spec.origin}")


@cache
def exaggeration_range() -> tuple[float, float]:
    from anatomy.thorax import EXAGGERATION_RANGE

    low, high = EXAGGERATION_RANGE
    return float(low), float(high)


@cache
def speed_range() -> tuple[float, float]:
    from server.sim_loop import SPEED_RANGE

    low, high = SPEED_RANGE
    return float(low), float(high)


# --- Breathing patterns --------------------------------------------------------------------------


@cache
def pattern_names() -> tuple[str, ...]:
    from anatomy.patterns import PATTERN_IDS

    return PATTERN_IDS


@cache
def _pattern_aliases() -> dict[str, str]:
    from anatomy.patterns import PATTERN_ALIASES

    return dict(PATTERN_ALIASES)


def canonical_pattern(name: str) -> str | None:
    """The pattern id for ``name`` (an id or one of anatomy.patterns' aliases), or None."""
    if name in pattern_names():
        return name
    return _pattern_aliases().get(name)


@cache
def pattern_specs(pattern: str) -> dict:
    """Parameter name -> ``anatomy.patterns.ParamSpec`` for a pattern id, style parameters included."""
    from anatomy.patterns import parameter_specs

    return {spec.name: spec for spec in parameter_specs(pattern)}
