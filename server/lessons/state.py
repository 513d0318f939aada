"""What is in force at each step: the view, the breathing and the readouts, folded over the steps.

A step says only what changes; this module works out the whole state at every step, so a presenter
can jump to any step (forward or back) and get the same picture, and so the checks that depend on
earlier steps (a parameter of the pattern in effect, the volume range of its subject, a highlight of
something an earlier step hid) can be made. Every lesson starts from ``ViewState()`` and the
default pattern at its defaults, breathing, unexaggerated, at normal speed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import TYPE_CHECKING

from . import vocabulary
from .fields import Reporter, join_key
from .model import Step, Target

if TYPE_CHECKING:
    # server.view_state imports the anatomy package (numpy); it is loaded when states are resolved.
    from server.view_state import ViewState

__all__ = ["BreathingState", "StepState", "resolve_states"]


@dataclass(frozen=True)
class BreathingState:
    """The simulation a step runs: ``make_pattern(pattern, **params)`` (``params`` are the explicit
    ones, the rest default), then pause, hold at ``held_inspiration`` (``Thorax.set_inspiration``)
    when it is set, exaggeration and speed."""

    pattern: str
    params: Mapping[str, object]
    paused: bool
    held_inspiration: float | None
    exaggeration: float
    speed: float


@dataclass(frozen=True)
class StepState:
    view: ViewState
    """The whole view, this step's highlights included (``version`` is 0: use :meth:`view_changes`)."""
    breathing: BreathingState
    charts: tuple[str, ...]
    """Charts the step shows, in order; () leaves the viewer's choice alone."""
    numbers: tuple[str, ...]
    """``Thorax.readouts()`` keys the step shows; () shows none beyond the usual panel."""

    def view_changes(self) -> dict:
        """Keyword arguments for ``ViewState.with_changes`` that give exactly this view."""
        return {f.name: getattr(self.view, f.name) for f in fields(self.view) if f.name != "version"}


def _level(name: str) -> int:
    """Groups apply before organs, organs before regions: the more specific name wins."""
    if name in vocabulary.groups():
        return 0
    if name in vocabulary.organ_ids():
        return 1
    return 2


class _Visibility:
    """Hidden organs and regions, one entry per organ (groups are folded in and out at the edges)."""

    def __init__(self, view: ViewState) -> None:
        self.organs = set(view.hidden_organs)
        for group in view.hidden_groups:
            self.organs.update(vocabulary.organs_in_group(group))
        self.regions = set(view.hidden_regions)

    def _show_organ(self, organ_id: str) -> None:
        self.organs.discard(organ_id)
        self.regions.difference_update(vocabulary.regions_of(organ_id))

    def show(self, name: str) -> None:
        # "diaphragm" and "heart" are both a group and that group's only organ: either reading gives
        # the same result, so the group one is taken.
        level = _level(name)
        if level == 0:
            for organ_id in vocabulary.organs_in_group(name):
                self._show_organ(organ_id)
        elif level == 1:
            self._show_organ(name)
        else:
            owner = vocabulary.region_owner(name)
            if owner in self.organs:
                # Showing one lobe of a hidden lung shows that lobe alone.
                self.organs.discard(owner)
                self.regions.update(vocabulary.regions_of(owner))
            self.regions.discard(name)

    def hide(self, name: str) -> None:
        level = _level(name)
        if level == 0:
            self.organs.update(vocabulary.organs_in_group(name))
        elif level == 1:
            self.organs.add(name)
        else:
            self.regions.add(name)

    def hide_everything(self) -> None:
        self.organs = set(vocabulary.organ_ids())
        self.regions = set()

    def organ_hidden(self, organ_id: str) -> bool:
        return organ_id in self.organs

    def region_hidden(self, region: str) -> bool:
        return region in self.regions or vocabulary.region_owner(region) in self.organs

    def view_fields(self) -> dict:
        hidden_groups = {
            group
            for group in vocabulary.groups()
            if vocabulary.organs_in_group(group) and self.organs.issuperset(vocabulary.organs_in_group(group))
        }
        covered = {organ_id for group in hidden_groups for organ_id in vocabulary.organs_in_group(group)}
        return {
            "hidden_groups": frozenset(hidden_groups),
            "hidden_organs": frozenset(self.organs - covered),
            "hidden_regions": frozenset(self.regions),
        }


class _Resolver:
    def __init__(self, report_for: Callable[[int], Reporter]) -> None:
        from server.view_state import ViewState

        self.view_type = ViewState
        self.report_for = report_for
        self.view = ViewState()
        self.visibility = _Visibility(self.view)
        self.pattern = vocabulary.DEFAULT_PATTERN
        self.params: dict[str, object] = {}
        self.volumes = self._make(self.pattern, {}).volumes
        self.paused = False
        self.held: float | None = None
        self.exaggeration = 1.0
        self.speed = 1.0
        self.charts: tuple[str, ...] = ()
        self.numbers: tuple[str, ...] = ()

    @staticmethod
    def _make(pattern: str, params: Mapping):
        from anatomy.patterns import make_pattern

        return make_pattern(pattern, **params)

    def step(self, step: Step) -> StepState:
        report = self.report_for(step.number)
        highlights = self._apply_view(step, report)
        self._apply_breathing(step, report)
        if step.readouts is not None:
            if step.readouts.charts is not None:
                self.charts = step.readouts.charts
            if step.readouts.numbers is not None:
                self.numbers = step.readouts.numbers
        self._check_targets(step, report)
        view = self.view_type(**{**self._view_fields(), "highlights": highlights})
        breathing = BreathingState(
            self.pattern,
            MappingProxyType(dict(self.params)),
            self.paused,
            self.held,
            self.exaggeration,
            self.speed,
        )
        return StepState(view, breathing, self.charts, self.numbers)

    # --- view ----------------------------------------------------------------------------------

    def _view_fields(self) -> dict:
        kept = {
            f.name: getattr(self.view, f.name)
            for f in fields(self.view)
            if f.name not in ("version", "highlights")
        }
        return {**kept, **self.visibility.view_fields()}

    def _apply_view(self, step: Step, report: Reporter) -> tuple[str, ...]:
        change = step.view
        if change is None:
            return ()
        if change.reset:
            self.view = self.view_type()
            self.visibility = _Visibility(self.view)
        if change.only is not None:
            self.visibility.hide_everything()
            for name in sorted(change.only, key=_level):
                self.visibility.show(name)
        operations = [(name, True) for name in change.show] + [(name, False) for name in change.hide]
        for name, shown in sorted(operations, key=lambda operation: _level(operation[0])):
            (self.visibility.show if shown else self.visibility.hide)(name)
        updates = {
            name: value
            for name, value in (
                ("chest_wall_opacity", change.chest_wall_opacity),
                ("lung_opacity", change.lung_opacity),
                ("xray", change.xray),
                ("labels", change.labels),
                ("label_set", change.label_set),
            )
            if value is not None
        }
        if updates:
            self.view = self.view_type(**{**self._view_fields(), **updates})
        return self._highlights(change.highlight, report)

    def _highlights(self, names: tuple[str, ...], report: Reporter) -> tuple[str, ...]:
        chosen: list[str] = []
        for index, name in enumerate(names, start=1):
            if name in vocabulary.groups():
                visible = [o for o in vocabulary.organs_in_group(name) if not self.visibility.organ_hidden(o)]
                if not visible:
                    report(
                        f"view.highlight[{index}]",
                        f"every organ of {name!r} is hidden at this step; show it first",
                    )
                chosen += [organ_id for organ_id in visible if organ_id not in chosen]
            elif self.visibility.organ_hidden(name):
                report(f"view.highlight[{index}]", f"{name!r} is hidden at this step; show it first")
            elif name not in chosen:
                chosen.append(name)
        return tuple(chosen)

    def _hidden(self, name: str) -> bool:
        if (
            name not in vocabulary.organ_ids()
            and name not in vocabulary.groups()
            and name not in vocabulary.regions()
        ):
            return False  # already reported as unknown while parsing
        level = _level(name)
        if level == 0:
            return all(self.visibility.organ_hidden(o) for o in vocabulary.organs_in_group(name))
        if level == 1:
            return self.visibility.organ_hidden(name)
        return self.visibility.region_hidden(name)

    def _check_targets(self, step: Step, report: Reporter) -> None:
        def check(key: str, target: Target | None, what: str) -> None:
            if isinstance(target, str) and target != "centre" and self._hidden(target):
                report(key, f"{target!r} is hidden at this step, so {what}; show it first")

        for index, annotation in enumerate(step.annotations, start=1):
            check(f"annotation[{index}].at", annotation.at, "its label would not show")
            check(f"annotation[{index}].arrow_to", annotation.arrow_to, "the arrow would point at nothing")
        if step.stylus is not None:
            check("stylus.organ", step.stylus.organ, "the stylus cannot touch it")
        if step.quiz is not None and step.quiz.kind == "click":
            for index, answer in enumerate(step.quiz.answers, start=1):
                check(f"quiz.answers[{index}]", answer, "no student can click it")

    # --- breathing -----------------------------------------------------------------------------

    def _apply_breathing(self, step: Step, report: Reporter) -> None:
        change = step.breathing
        if change is None:
            return
        if change.pattern is not None or change.params:
            pattern = change.pattern or self.pattern
            params = dict(change.params) if change.pattern is not None else {**self.params, **change.params}
            self._set_pattern(pattern, params, change, report)
        if change.paused is not None:
            if change.paused is False and change.inspiration is not None:
                report(
                    "breathing.inspiration",
                    "cannot hold the breath in a step that resumes breathing (paused = false); "
                    "use one of them",
                )
            self.paused = change.paused
            if not change.paused:
                self.held = None
        if change.inspiration is not None:
            self._hold(change.inspiration, report)
        if change.exaggeration is not None:
            self.exaggeration = change.exaggeration
        if change.speed is not None:
            self.speed = change.speed

    def _set_pattern(self, pattern: str, params: dict, change, report: Reporter) -> None:
        specs = vocabulary.pattern_specs(pattern)
        valid = True
        for name in change.params:
            key = join_key("breathing.params", name)
            if name not in specs:
                hint = vocabulary.suggestion(name, specs, list_up_to=0) or "; allowed: " + ", ".join(specs)
                report(key, f"unknown parameter of the {pattern} pattern{hint}")
                valid = False
                continue
            spec = specs[name]
            value = params[name]
            if value == "none" and spec.choices is not None and None in spec.choices:
                # TOML has no null; "none" stands for the None choice (no paralysed hemidiaphragm).
                value = params[name] = None
            try:
                params[name] = spec.validate(pattern, value)
            except ValueError as error:
                report(key, _without_prefix(str(error), pattern))
                valid = False
        if not valid:
            return
        try:
            made = self._make(pattern, params)
        except ValueError as error:
            report(
                "breathing.params" if change.params else "breathing.pattern",
                _without_prefix(str(error), pattern),
            )
            return
        self.pattern, self.params, self.volumes = pattern, params, made.volumes
        # Thorax.set_pattern releases a held breath; the new pattern breathes unless paused.
        self.held = None

    def _hold(self, fraction: float, report: Reporter) -> None:
        low = -self.volumes.erv_ml / self.volumes.ic_ml
        if not low <= fraction <= 1.0:
            specs = vocabulary.pattern_specs(self.pattern)
            sex = self.params.get("sex", specs["sex"].default)
            posture = self.params.get("posture", specs["posture"].default)
            report(
                "breathing.inspiration",
                f"{fraction:g} is out of range; allowed {low:.3f} (residual volume) <= inspiration <= 1 "
                f"(total lung capacity) for the {sex}, {posture} subject of the {self.pattern} pattern",
            )
            return
        self.held = fraction
        self.paused = True


def _without_prefix(message: str, pattern: str) -> str:
    """anatomy.patterns starts its messages with the pattern's name, which the key path already gives."""
    return message.removeprefix(f"{pattern}: ")


def resolve_states(steps, report_for: Callable[[int], Reporter]) -> tuple[StepState, ...]:
    """The state in force at each step, reporting through ``report_for(step_number)`` what is
    impossible only in the light of earlier steps."""
    resolver = _Resolver(report_for)
    return tuple(resolver.step(step) for step in steps)
