"""Respiration patterns as lung-volume waveforms, plus the breathing style the simulation needs.

A pattern maps time (s) to the lung volume above FRC (mL) and its analytic flow (mL/s, positive on
inspiration). Each one is compiled once into a schedule of segments covering one repeat period:

* inspiration: half-cosine, V = V0 + (V1 − V0)(1 − cos(π t/Ti))/2, so flow is a half-sine that
  starts and ends at zero (thorax-data §6.2);
* passive expiration: exponential with time constant τ, renormalised so it lands exactly on its
  target at the end of Te: V = V1 + (V0 − V1)(e^(−t/τ) − e^(−Te/τ))/(1 − e^(−Te/τ)) (§6.2). Volume
  is continuous everywhere; flow jumps from 0 to its expiratory peak at end-inspiration, as in
  the textbook passive model;
* holds: pauses, apnoeas and rests at a constant volume.

Every regular breath goes 0 -> tidal volume -> 0, so cycles close exactly. Volumes stay within
[−ERV, IC] of the subject's :class:`~anatomy.physiology.LungVolumes` (validated at construction).

``ie_ratio`` is expiratory over inspiratory *flow* time (2.0 means I:E 1:2); pauses are extra.

Breathing style, accepted by every pattern:

* ``ribcage_share``: the rib cage's share of a quiet breath at FRC, the rest being diaphragm and
  abdomen; default by posture, upright 0.6, supine 0.35 (§6.4). See :func:`split_volume` for how the
  share evolves toward TLC.
* ``posture``: "upright" | "supine"; also lowers FRC supine (:meth:`LungVolumes.for_subject`).
* ``paralysis``: None | "left" | "right": that hemidiaphragm moves paradoxically on inspiration
  (:func:`split_diaphragm_volume`).
* ``sex``: "male" | "female"; female volumes, and volume defaults, are 22 % lower.
"""

from __future__ import annotations

import difflib
import math
import random
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np

from .physiology import (
    DEFAULT_RIBCAGE_SHARE,
    FEMALE_VOLUME_SCALE,
    POSTURES,
    SEXES,
    LungVolumes,
    inspiration_fraction,
    ribcage_volume_ml,
)

__all__ = [
    "PATTERN_ALIASES",
    "PATTERN_IDS",
    "PHASES",
    "ForcedVitalCapacityPattern",
    "FrozenParams",
    "ParamSpec",
    "Pattern",
    "inspiration_fraction",
    "make_pattern",
    "parameter_specs",
    "split_diaphragm_volume",
    "split_volume",
]

PHASES: tuple[str, ...] = (
    "inspiration",
    "end-inspiratory pause",
    "expiration",
    "end-expiratory pause",
    "apnoea",
    "forced expiration",
)
_INSPIRATION, _END_INSPIRATORY_PAUSE, _EXPIRATION, _END_EXPIRATORY_PAUSE, _APNOEA, _FORCED = PHASES

# A breath needs some time to inspire and to expire; anything shorter is a parameter mistake.
MIN_FLOW_PHASE_S = 0.1

# A sigh breath is slower than its neighbours as well as deeper [estimate: design choice]: it lasts
# this many regular breath periods, with the same I:E ratio.
SIGH_BREATH_PERIODS = 2.0

# Biot's apnoeas are irregular; one repeat period holds this many clusters with seeded apnoea lengths.
BIOT_CLUSTERS_PER_PERIOD = 6

# Cheyne–Stokes waxing and waning needs a few breaths to be recognisable.
CHEYNE_STOKES_MIN_BREATHS = 3

# Right lung ≈55 % of the total (thorax-data §4.5 [textbook]); we let the right dome carry the same
# share of the diaphragmatic volume [estimate].
RIGHT_HEMIDIAPHRAGM_SHARE = 0.55
# A paralysed hemidiaphragm is sucked up by the falling pleural pressure on inspiration. Its volume
# change is taken as this fraction of what that side would normally move, with the opposite sign
# [estimate: teaching choice; sniff-test fluoroscopy shows paradoxical rises a fraction of the healthy
# descent]. Below FRC expiration is active: the abdominal muscles push the abdominal contents, and with
# them both domes, up, the flaccid one as far as the other (a passive diaphragm holds no pressure across
# it), so there it moves as a healthy one does.
PARADOXICAL_DIAPHRAGM_FRACTION = 0.3


# --- Parameters ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ParamSpec:
    """One pattern parameter: its default for the male reference subject, unit, allowed range or
    choices, and a one-line description (for the viewer's sliders and for error messages).

    ``scales_with_body``: the default is a volume and is scaled by ``FEMALE_VOLUME_SCALE`` for a
    female subject. ``default=None`` on ``ribcage_share`` means "from posture". Tidal volumes are
    additionally limited to the subject's inspiratory capacity when the pattern is made.
    """

    name: str
    default: object
    unit: str
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple | None = None
    integer: bool = False
    scales_with_body: bool = False

    def allowed_text(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(repr(choice) for choice in self.choices)
        low_op = "<" if self.low_open else "<="
        high_op = "<" if self.high_open else "<="
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.low:g} {low_op} {self.name} {high_op} {self.high:g}{unit}"

    def validate(self, pattern: str, value: object) -> object:
        """Return ``value`` normalised (float, int or choice), or raise ``ValueError`` naming it."""
        if self.choices is not None:
            if value not in self.choices:
                raise ValueError(
                    f"{pattern}: {self.name}={value!r} is not allowed; allowed {self.allowed_text()}"
                )
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            # ValueError, not TypeError: callers catch ValueError for any bad parameter.
            raise ValueError(  # noqa: TRY004
                f"{pattern}: {self.name}={value!r} must be a number; allowed {self.allowed_text()}"
            )
        number = float(value)
        if self.integer:
            if not number.is_integer():
                raise ValueError(
                    f"{pattern}: {self.name}={value!r} must be a whole number; allowed {self.allowed_text()}"
                )
            number = int(number)
        too_low = number <= self.low if self.low_open else number < self.low
        too_high = number >= self.high if self.high_open else number > self.high
        if not math.isfinite(number) or too_low or too_high:
            raise ValueError(
                f"{pattern}: {self.name}={value!r} is out of range; allowed {self.allowed_text()}"
            )
        return number


def _rate(default: float, low: float, high: float, *, low_open=False, high_open=False) -> ParamSpec:
    return ParamSpec("rate_bpm", default, "breaths/min", "breathing rate", low, high, low_open, high_open)


def _tidal(default: float, description: str = "tidal volume, FRC to end-inspiration") -> ParamSpec:
    # The upper bound is the subject's inspiratory capacity, checked when the pattern is made; this
    # static bound only keeps the error message meaningful for absurd inputs.
    return ParamSpec(
        "tidal_volume_ml", default, "mL", description, 0.0, 8000.0, low_open=True, scales_with_body=True
    )


def _ie(default: float) -> ParamSpec:
    return ParamSpec(
        "ie_ratio", default, "", "expiratory over inspiratory time (2.0 means I:E 1:2)", 0.25, 6.0
    )


def _tau(default: float) -> ParamSpec:
    # §6.2 [textbook]: τ = R·C ≈ 0.4–0.8 s for passive expiration.
    return ParamSpec("expiratory_tau_s", default, "s", "time constant of passive expiration", 0.1, 3.0)


def _end_inspiratory_pause(default: float = 0.0, low: float = 0.0, high: float = 30.0) -> ParamSpec:
    return ParamSpec("end_inspiratory_pause_s", default, "s", "breath hold at end-inspiration", low, high)


def _end_expiratory_pause(default: float = 0.0) -> ParamSpec:
    return ParamSpec("end_expiratory_pause_s", default, "s", "rest at FRC after each expiration", 0.0, 30.0)


_STYLE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "ribcage_share",
        None,
        "",
        "rib cage's share of a quiet breath (rest: diaphragm); default by posture",
        0.0,
        1.0,
    ),
    ParamSpec("posture", "upright", "", "body position", choices=POSTURES),
    ParamSpec(
        "paralysis",
        None,
        "",
        "paralysed hemidiaphragm, moving paradoxically",
        choices=(None, "left", "right"),
    ),
    ParamSpec("sex", "male", "", "subject (sets the lung volumes)", choices=SEXES),
)


def _regular(rate: ParamSpec, tidal_ml: float, ie: float, tau: float = 0.5, *, hold: ParamSpec | None = None):
    return (
        rate,
        _tidal(tidal_ml),
        _ie(ie),
        _tau(tau),
        hold or _end_inspiratory_pause(),
        _end_expiratory_pause(),
    )


# --- Schedules: piecewise waveforms over one period ----------------------------------------------

_HOLD, _COSINE, _EXPONENTIAL = 0, 1, 2


@dataclass(frozen=True)
class _Segment:
    start_s: float
    duration_s: float
    shape: int
    start_ml: float
    end_ml: float
    tau_s: float
    phase: str


class _ScheduleBuilder:
    """Appends segments end to end; each starts where the previous one ended, so V is continuous."""

    def __init__(self) -> None:
        self.segments: list[_Segment] = []
        self.time_s = 0.0
        self.volume_ml = 0.0

    def _append(self, duration: float, shape: int, target: float, tau: float, phase: str) -> None:
        if duration <= 0.0:
            return
        self.segments.append(_Segment(self.time_s, duration, shape, self.volume_ml, target, tau, phase))
        self.time_s += duration
        self.volume_ml = target

    def hold(self, duration: float, phase: str) -> None:
        self._append(duration, _HOLD, self.volume_ml, 1.0, phase)

    def cosine_to(self, duration: float, target_ml: float, phase: str) -> None:
        self._append(duration, _COSINE, target_ml, 1.0, phase)

    def exponential_to(self, duration: float, target_ml: float, tau: float, phase: str) -> None:
        self._append(duration, _EXPONENTIAL, target_ml, tau, phase)

    def breath(self, amplitude_ml: float, timing: _BreathTiming) -> None:
        self.cosine_to(timing.inspiration_s, amplitude_ml, _INSPIRATION)
        self.hold(timing.end_inspiratory_pause_s, _END_INSPIRATORY_PAUSE)
        self.exponential_to(timing.expiration_s, 0.0, timing.expiratory_tau_s, _EXPIRATION)
        self.hold(timing.end_expiratory_pause_s, _END_EXPIRATORY_PAUSE)

    def build(self, periodic: bool = True) -> _Schedule:
        return _Schedule(tuple(self.segments), periodic)


class _Schedule:
    """Vectorised evaluation of a segment list, repeated with period = its total duration."""

    def __init__(self, segments: tuple[_Segment, ...], periodic: bool) -> None:
        if not segments:
            raise ValueError("a schedule needs at least one segment")
        if periodic and abs(segments[-1].end_ml - segments[0].start_ml) > 1e-9:
            raise AssertionError("a periodic schedule must end at the volume it starts from")
        self.segments = segments
        self.periodic = periodic
        self.length_s = segments[-1].start_s + segments[-1].duration_s
        self._start = np.array([s.start_s for s in segments])
        self._duration = np.array([s.duration_s for s in segments])
        self._shape = np.array([s.shape for s in segments])
        self._v0 = np.array([s.start_ml for s in segments])
        self._v1 = np.array([s.end_ml for s in segments])
        self._tau = np.array([s.tau_s for s in segments])

    def _locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        local = np.mod(t, self.length_s)
        index = np.clip(np.searchsorted(self._start, local, side="right") - 1, 0, len(self.segments) - 1)
        return index, local - self._start[index]

    def volume(self, t: np.ndarray) -> np.ndarray:
        index, elapsed = self._locate(t)
        v0, v1, duration, tau = self._v0[index], self._v1[index], self._duration[index], self._tau[index]
        shape = self._shape[index]
        cosine = v0 + (v1 - v0) * 0.5 * (1.0 - np.cos(np.pi * elapsed / duration))
        # e^(−s/τ) − e^(−Te/τ) written as −e^(−s/τ)·expm1(−(Te − s)/τ): no cancellation near s = Te.
        remaining = -np.exp(-elapsed / tau) * np.expm1(-(duration - elapsed) / tau)
        exponential = v1 + (v0 - v1) * remaining / -np.expm1(-duration / tau)
        return np.where(shape == _HOLD, v0, np.where(shape == _COSINE, cosine, exponential))

    def flow(self, t: np.ndarray) -> np.ndarray:
        index, elapsed = self._locate(t)
        v0, v1, duration, tau = self._v0[index], self._v1[index], self._duration[index], self._tau[index]
        shape = self._shape[index]
        cosine = (v1 - v0) * (np.pi / (2.0 * duration)) * np.sin(np.pi * elapsed / duration)
        exponential = (v1 - v0) * np.exp(-elapsed / tau) / (tau * -np.expm1(-duration / tau))
        return np.where(shape == _HOLD, 0.0, np.where(shape == _COSINE, cosine, exponential))

    def phase(self, t: float) -> str:
        index, _ = self._locate(np.asarray(float(t)))
        return self.segments[int(index)].phase

    def volume_range(self) -> tuple[float, float]:
        # Every segment is monotonic between its end points, so the extremes are among them.
        ends = np.concatenate([self._v0, self._v1])
        return float(ends.min()), float(ends.max())


@dataclass(frozen=True)
class _BreathTiming:
    inspiration_s: float
    end_inspiratory_pause_s: float
    expiration_s: float
    end_expiratory_pause_s: float
    expiratory_tau_s: float

    @property
    def period_s(self) -> float:
        return (
            self.inspiration_s
            + self.end_inspiratory_pause_s
            + self.expiration_s
            + self.end_expiratory_pause_s
        )


def _breath_timing(pattern: str, params: Mapping, period_s: float | None = None) -> _BreathTiming:
    """Split one breath period (60/rate unless given) into inspiration, pauses and expiration."""
    period = 60.0 / params["rate_bpm"] if period_s is None else period_s
    pause_in = params.get("end_inspiratory_pause_s", 0.0)
    pause_out = params.get("end_expiratory_pause_s", 0.0)
    flowing = period - pause_in - pause_out
    inspiration = flowing / (1.0 + params["ie_ratio"])
    expiration = flowing - inspiration
    if min(inspiration, expiration) < MIN_FLOW_PHASE_S:
        raise ValueError(
            f"{pattern}: rate_bpm={params['rate_bpm']:g}, ie_ratio={params['ie_ratio']:g} and pauses of "
            f"{pause_in:g} s + {pause_out:g} s leave {max(inspiration, 0):.3g} s to breathe in and "
            f"{max(expiration, 0):.3g} s to breathe out; each needs at least {MIN_FLOW_PHASE_S:g} s "
            f"(lower rate_bpm or the pauses)"
        )
    return _BreathTiming(inspiration, pause_in, expiration, pause_out, params["expiratory_tau_s"])


def _check_peak_volume(pattern: str, peak_ml: float, volumes: LungVolumes, what: str, limited: str) -> None:
    """No breath may go past TLC: ``what`` (the offending values) and ``limited`` (the expression that
    must stay within the inspiratory capacity) name the parameters in the message."""
    if peak_ml > volumes.ic_ml + 1e-9:
        raise ValueError(
            f"{pattern}: {what} reaches {peak_ml:g} mL above FRC, beyond the inspiratory capacity "
            f"{volumes.ic_ml:g} mL of this subject; allowed 0 < {limited} <= {volumes.ic_ml:g} mL"
        )


def _check_tidal_volume(pattern: str, p: Mapping, volumes: LungVolumes) -> None:
    tidal = p["tidal_volume_ml"]
    _check_peak_volume(pattern, tidal, volumes, f"tidal_volume_ml={tidal:g}", "tidal_volume_ml")


# --- Pattern builders ----------------------------------------------------------------------------


def _build_regular(name: str, p: Mapping, volumes: LungVolumes) -> _Schedule:
    _check_tidal_volume(name, p, volumes)
    builder = _ScheduleBuilder()
    builder.breath(p["tidal_volume_ml"], _breath_timing(name, p))
    return builder.build()


def _build_apnoea(name: str, p: Mapping, volumes: LungVolumes) -> _Schedule:
    builder = _ScheduleBuilder()
    builder.hold(60.0, _APNOEA)
    return builder.build(periodic=False)


def _build_sigh(name: str, p: Mapping, volumes: LungVolumes) -> _Schedule:
    tidal = p["tidal_volume_ml"]
    _check_peak_volume(
        name,
        tidal * p["sigh_multiple"],
        volumes,
        f"the sigh (sigh_multiple={p['sigh_multiple']:g} × tidal_volume_ml={tidal:g})",
        "sigh_multiple × tidal_volume_ml",
    )
    regular = _breath_timing(name, p)
    sigh = _breath_timing(name, p, period_s=SIGH_BREATH_PERIODS * regular.period_s)
    # The interval is rounded to whole breaths so the pattern stays periodic; period_s reports the
    # exact value. The sigh comes first so it is seen as soon as the pattern is chosen.
    regular_breaths = max(1, round((p["sigh_interval_s"] - sigh.period_s) / regular.period_s))
    builder = _ScheduleBuilder()
    builder.breath(tidal * p["sigh_multiple"], sigh)
    for _ in range(regular_breaths):
        builder.breath(tidal, regular)
    return builder.build()


def _build_cheyne_stokes(name: str, p: Mapping, volumes: LungVolumes) -> _Schedule:
    _check_tidal_volume(name, p, volumes)
    breathing_s = p["cycle_s"] - p["apnoea_s"]
    # Whole breaths fill the breathing part of the cycle, so the rate within it is rate_bpm rounded.
    count = max(CHEYNE_STOKES_MIN_BREATHS, round(breathing_s * p["rate_bpm"] / 60.0))
    timing = _breath_timing(name, p, period_s=breathing_s / count)
    # Crescendo–decrescendo: a half-sine envelope sampled at breath centres, scaled so the largest
    # breath is exactly the tidal-volume parameter.
    envelope = [math.sin(math.pi * (k + 0.5) / count) for k in range(count)]
    largest = max(envelope)
    builder = _ScheduleBuilder()
    for weight in envelope:
        builder.breath(p["tidal_volume_ml"] * weight / largest, timing)
    builder.hold(p["apnoea_s"], _APNOEA)
    return builder.build()


def _build_biot(name: str, p: Mapping, volumes: LungVolumes) -> _Schedule:
    _check_tidal_volume(name, p, volumes)
    if p["apnoea_min_s"] > p["apnoea_max_s"]:
        raise ValueError(
            f"{name}: apnoea_min_s={p['apnoea_min_s']:g} exceeds apnoea_max_s={p['apnoea_max_s']:g}; "
            f"allowed apnoea_min_s <= apnoea_max_s"
        )
    timing = _breath_timing(name, p)
    # random.Random's random() sequence for an int seed is guaranteed stable across Python versions,
    # so a saved lesson replays the same apnoeas.
    generator = random.Random(p["seed"])
    builder = _ScheduleBuilder()
    for _ in range(BIOT_CLUSTERS_PER_PERIOD):
        for _ in range(p["cluster_breaths"]):
            builder.breath(p["tidal_volume_ml"], timing)
        spread = p["apnoea_max_s"] - p["apnoea_min_s"]
        builder.hold(p["apnoea_min_s"] + spread * generator.random(), _APNOEA)
    return builder.build()


def _build_forced_vital_capacity(name: str, p: Mapping, volumes: LungVolumes) -> _Schedule:
    builder = _ScheduleBuilder()
    builder.hold(p["rest_s"], _END_EXPIRATORY_PAUSE)
    builder.cosine_to(p["inspiration_s"], volumes.ic_ml, _INSPIRATION)
    builder.hold(p["hold_s"], _END_INSPIRATORY_PAUSE)
    # §6.5: V(t) = TLC − FVC(1 − e^(−t/τ)), renormalised to reach RV exactly at the end.
    builder.exponential_to(p["expiration_s"], -volumes.erv_ml, p["forced_tau_s"], _FORCED)
    builder.cosine_to(p["recovery_s"], 0.0, _INSPIRATION)
    return builder.build()


# --- Descriptions (one plain sentence for teachers) ----------------------------------------------


def _describe(name: str, p: Mapping, volumes: LungVolumes) -> str:
    rate, tidal, ie = p.get("rate_bpm"), p.get("tidal_volume_ml"), p.get("ie_ratio")
    if name == "quiet":
        return (
            f"Quiet breathing at rest (eupnoea): {rate:g} breaths a minute of {tidal:.0f} mL, "
            f"breathing out taking {ie:g} times as long as breathing in."
        )
    if name == "deep":
        return (
            f"Slow deep breathing: {rate:g} breaths a minute of {tidal:.0f} mL, pulling the diaphragm "
            f"down several centimetres and swinging the ribs up and out."
        )
    if name == "tachypnoea":
        return f"Tachypnoea: fast, shallow breathing at {rate:g} breaths a minute of {tidal:.0f} mL."
    if name == "bradypnoea":
        return f"Bradypnoea: slow breathing at {rate:g} breaths a minute of {tidal:.0f} mL."
    if name == "hyperpnoea":
        return (
            f"Hyperpnoea: deeper and faster breathing, as in exercise, {rate:g} breaths a minute of "
            f"{tidal:.0f} mL."
        )
    if name == "apnoea":
        return "Apnoea: no breathing at all; the lungs rest at their functional residual capacity."
    if name == "sigh":
        return (
            f"Quiet breathing interrupted about every {p['sigh_interval_s']:g} s by a sigh, one slow breath "
            f"{p['sigh_multiple']:g} times deeper than the others."
        )
    if name == "cheyne_stokes":
        return (
            f"Cheyne–Stokes breathing: breaths grow to {tidal:.0f} mL and fade again over "
            f"{p['cycle_s'] - p['apnoea_s']:g} s, then stop for {p['apnoea_s']:g} s, as in heart failure."
        )
    if name == "kussmaul":
        return (
            f"Kussmaul breathing: deep, laboured, regular breaths of {tidal:.0f} mL at {rate:g} a minute, "
            f"the body's answer to metabolic acidosis such as diabetic ketoacidosis."
        )
    if name == "biot":
        return (
            f"Biot (cluster) breathing: groups of {p['cluster_breaths']} quick, equal breaths separated by "
            f"irregular stops of {p['apnoea_min_s']:g}–{p['apnoea_max_s']:g} s, a sign of brainstem damage."
        )
    if name == "apneustic":
        return (
            f"Apneustic breathing: slow, deep breaths, each held at full inspiration for "
            f"{p['end_inspiratory_pause_s']:g} s, a sign of damage to the pons."
        )
    if name == "forced_vital_capacity":
        ratio = _fev1_ml(p, volumes) / volumes.vc_ml
        return (
            f"Forced vital capacity test: a full breath in to total lung capacity, then a maximal blast out "
            f"to residual volume, {_fev1_ml(p, volumes):.0f} of {volumes.vc_ml:.0f} mL in the first second "
            f"(FEV1/FVC {ratio:.2f})."
        )
    raise AssertionError(f"no description for {name}")


def _fev1_ml(p: Mapping, volumes: LungVolumes) -> float:
    # Volume out in the first second of the renormalised exponential: FVC(1 − e^(−1/τ))/(1 − e^(−T/τ)).
    tau, duration = p["forced_tau_s"], p["expiration_s"]
    return volumes.vc_ml * math.expm1(-min(1.0, duration) / tau) / math.expm1(-duration / tau)


# --- The pattern catalogue -----------------------------------------------------------------------


@dataclass(frozen=True)
class _Kind:
    specs: tuple[ParamSpec, ...]
    build: Callable[[str, Mapping, LungVolumes], _Schedule]


# Defaults are thorax-data §6.5 presets [textbook] for the male reference subject unless noted;
# ranges follow the definitions (tachypnoea is > 20/min, bradypnoea < 12/min, ...).
_KINDS: dict[str, _Kind] = {
    # Eupnoea 12–16/min, ≈0.5 L, I:E 1:2 (§6.2, §6.5); 12/min × 0.5 L = 6 L/min, §6.2's minute ventilation.
    "quiet": _Kind(_regular(_rate(12.0, 10.0, 20.0), 500.0, 2.0), _build_regular),
    # Slow vital breaths of 3 L; expiration of a big breath is slower than of a quiet one, so τ at the
    # top of §6.2's 0.4–0.8 s [estimate].
    "deep": _Kind(_regular(_rate(6.0, 2.0, 20.0), 3000.0, 1.5, tau=0.8), _build_regular),
    "tachypnoea": _Kind(_regular(_rate(30.0, 20.0, 60.0, low_open=True), 300.0, 1.5), _build_regular),
    "bradypnoea": _Kind(_regular(_rate(8.0, 2.0, 12.0, high_open=True), 600.0, 2.0), _build_regular),
    "hyperpnoea": _Kind(_regular(_rate(20.0, 12.0, 40.0), 1500.0, 1.5), _build_regular),
    "apnoea": _Kind((), _build_apnoea),
    "sigh": _Kind(
        _regular(_rate(12.0, 10.0, 20.0), 500.0, 2.0)
        + (
            ParamSpec("sigh_multiple", 2.5, "× tidal volume", "depth of the sigh breath", 1.5, 4.0),
            # §6.5: every ≈5–10 min. Allowed down to 15 s so a class need not wait five minutes.
            ParamSpec("sigh_interval_s", 300.0, "s", "time from one sigh to the next", 15.0, 900.0),
        ),
        _build_sigh,
    ),
    "cheyne_stokes": _Kind(
        (
            _rate(20.0, 8.0, 40.0),
            _tidal(1200.0, "largest breath of the crescendo"),
            _ie(1.5),
            _tau(0.5),
            # §6.5: cycle ≈45–90 s, apnoea ≈10–30 s [published for the cycle].
            ParamSpec("cycle_s", 60.0, "s", "one crescendo–decrescendo plus its apnoea", 45.0, 90.0),
            ParamSpec("apnoea_s", 20.0, "s", "central apnoea at the end of each cycle", 10.0, 30.0),
        ),
        _build_cheyne_stokes,
    ),
    # Deep (1–2 L), regular, no pauses, ≈20–30/min (§6.5).
    "kussmaul": _Kind((_rate(24.0, 12.0, 40.0), _tidal(1800.0), _ie(1.5), _tau(0.5)), _build_regular),
    "biot": _Kind(
        (
            _rate(24.0, 10.0, 60.0),
            _tidal(400.0),
            _ie(1.5),
            _tau(0.5),
            # §6.5: clusters of 2–6 quick, equal breaths; apnoeas ≈10–30 s, irregular.
            ParamSpec("cluster_breaths", 4, "breaths", "breaths in each cluster", 1, 10, integer=True),
            ParamSpec("apnoea_min_s", 10.0, "s", "shortest apnoea between clusters", 2.0, 60.0),
            ParamSpec("apnoea_max_s", 30.0, "s", "longest apnoea between clusters", 2.0, 60.0),
            ParamSpec("seed", 0, "", "seed of the apnoea lengths", 0, 2**31 - 1, integer=True),
        ),
        _build_biot,
    ),
    # Slow, deep, with a 2–3 s end-inspiratory hold (§6.5).
    "apneustic": _Kind(
        _regular(_rate(6.0, 2.0, 15.0), 1000.0, 1.5, hold=_end_inspiratory_pause(2.5, 1.0, 10.0)),
        _build_regular,
    ),
    "forced_vital_capacity": _Kind(
        (
            ParamSpec("rest_s", 2.0, "s", "quiet rest at FRC before the manoeuvre", 0.0, 30.0),
            ParamSpec("inspiration_s", 2.5, "s", "full inspiration, FRC to TLC", 0.5, 10.0),
            ParamSpec("hold_s", 1.0, "s", "hold at TLC", 0.0, 10.0),
            # §6.5: τ ≈ 0.6 s gives FEV1/FVC = 1 − e^(−1/0.6) = 0.81.
            ParamSpec("forced_tau_s", 0.6, "s", "time constant of the forced expiration", 0.2, 2.0),
            # §6.5: expiration lasts at least 6 s.
            ParamSpec("expiration_s", 6.0, "s", "forced expiration, TLC to RV", 3.0, 15.0),
            ParamSpec("recovery_s", 4.0, "s", "breath back in from RV to FRC", 1.0, 20.0),
        ),
        _build_forced_vital_capacity,
    ),
}

PATTERN_IDS: tuple[str, ...] = tuple(_KINDS)

PATTERN_ALIASES: dict[str, str] = {
    "eupnoea": "quiet",
    "eupnea": "quiet",
    "tachypnea": "tachypnoea",
    "bradypnea": "bradypnoea",
    "hyperpnea": "hyperpnoea",
    "apnea": "apnoea",
    "cheynestokes": "cheyne_stokes",
    "cluster": "biot",
    "fvc": "forced_vital_capacity",
}


def parameter_specs(name: str) -> tuple[ParamSpec, ...]:
    """Every parameter pattern ``name`` accepts, pattern-specific first, then the style ones."""
    return _KINDS[_canonical_name(name)].specs + _STYLE_SPECS


def _canonical_name(name: object) -> str:
    if not isinstance(name, str):
        # ValueError, not TypeError: callers catch ValueError for any bad parameter.
        known = ", ".join(PATTERN_IDS)
        raise ValueError(f"pattern name must be a string, got {name!r}; known: {known}")  # noqa: TRY004
    key = name.strip().lower().replace("–", "_").replace("-", "_").replace(" ", "_")
    key = PATTERN_ALIASES.get(key, key)
    if key in _KINDS:
        return key
    close = difflib.get_close_matches(key, list(PATTERN_IDS) + list(PATTERN_ALIASES), n=1, cutoff=0.6)
    hint = f"; did you mean {PATTERN_ALIASES.get(close[0], close[0])!r}?" if close else ""
    raise ValueError(f"unknown breathing pattern {name!r}{hint} Known: {', '.join(PATTERN_IDS)}")


# --- Public API ----------------------------------------------------------------------------------


class FrozenParams(Mapping):
    """Read-only, hashable parameter mapping."""

    __slots__ = ("_items",)

    def __init__(self, items: Mapping) -> None:
        self._items = dict(items)

    def __getitem__(self, key: str) -> object:
        return self._items[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._items.items(), key=lambda item: item[0])))

    def __repr__(self) -> str:
        return f"FrozenParams({self._items!r})"


@dataclass(frozen=True)
class Pattern:
    """A breathing pattern: a lung-volume waveform with its parameters and breathing style.

    Make one with :func:`make_pattern`. Times in s (any real t; periodic patterns repeat), volumes
    above FRC in mL, flows in mL/s positive on inspiration. ``volume_above_frc_ml`` and ``flow_ml_s``
    take a float (return a float) or an array (return an array of the same shape).
    """

    name: str
    params: FrozenParams
    volumes: LungVolumes
    description: str
    _schedule: _Schedule = field(repr=False, compare=False)
    _explicit: FrozenParams = field(repr=False, compare=False)

    def volume_above_frc_ml(self, t):
        """Lung volume above FRC (mL) at time ``t`` (s): 0 at FRC, IC at TLC, −ERV at RV."""
        return self._evaluate(self._schedule.volume, t)

    def flow_ml_s(self, t):
        """Analytic d(volume)/dt (mL/s), positive on inspiration."""
        return self._evaluate(self._schedule.flow, t)

    def phase(self, t: float) -> str:
        """Phase of breathing at time ``t`` (s), one of :data:`PHASES`."""
        return self._schedule.phase(t)

    @property
    def period_s(self) -> float | None:
        """Repeat period (s), so one cycle can be cached; None for a pattern that does not cycle
        (apnoea, which is constant)."""
        return self._schedule.length_s if self._schedule.periodic else None

    @property
    def phase_boundaries_s(self) -> tuple[float, ...]:
        """Start times (s) of the waveform's segments within one period: where phases change and
        where the flow may jump (e.g. from 0 to the expiratory peak at end-inspiration)."""
        return tuple(segment.start_s for segment in self._schedule.segments)

    @property
    def volume_range_ml(self) -> tuple[float, float]:
        """Lowest and highest volume above FRC (mL) the pattern reaches."""
        return self._schedule.volume_range()

    @property
    def ribcage_share(self) -> float:
        return self.params["ribcage_share"]

    @property
    def posture(self) -> str:
        return self.params["posture"]

    @property
    def paralysis(self) -> str | None:
        return self.params["paralysis"]

    @property
    def sex(self) -> str:
        return self.params["sex"]

    def with_params(self, **params) -> Pattern:
        """A copy with some parameters changed; defaults that depend on others (the posture's rib-cage
        share, the sex's tidal volume) follow the new values unless they were set explicitly."""
        return make_pattern(self.name, **{**self._explicit, **params})

    @staticmethod
    def _evaluate(function: Callable[[np.ndarray], np.ndarray], t):
        times = np.asarray(t, dtype=float)
        values = function(times)
        return float(values) if times.ndim == 0 else values


@dataclass(frozen=True)
class ForcedVitalCapacityPattern(Pattern):
    """The forced vital capacity manoeuvre: rest, full inspiration to TLC, hold, maximal expiration
    to RV, V = TLC − FVC(1 − e^(−t/τ)) renormalised to reach RV at its end, then back to FRC. It
    repeats with ``period_s`` so a viewer can loop it.

    The single exponential puts the peak expiratory flow at t = 0 and at FVC/τ (7.7 L/s for the male
    reference), a little below the 9–10 L/s of thorax-data §6.5; FEV1/FVC is the quantity it gets
    right (0.81 at τ = 0.6 s)."""

    @property
    def fvc_ml(self) -> float:
        """Forced vital capacity (mL): the whole vital capacity, TLC to RV."""
        return self.volumes.vc_ml

    @property
    def fev1_ml(self) -> float:
        """Forced expiratory volume in the first second (mL)."""
        return _fev1_ml(self.params, self.volumes)

    @property
    def fev1_fvc_ratio(self) -> float:
        return self.fev1_ml / self.fvc_ml

    @property
    def forced_expiration_start_s(self) -> float:
        """Time (s) within the period at which the forced expiration begins."""
        return self.params["rest_s"] + self.params["inspiration_s"] + self.params["hold_s"]

    @property
    def peak_expiratory_flow_ml_s(self) -> float:
        """Peak expiratory flow (mL/s, positive number), at the start of the blast."""
        return -self.flow_ml_s(self.forced_expiration_start_s)


def make_pattern(name: str, **params) -> Pattern:
    """Build breathing pattern ``name`` (one of :data:`PATTERN_IDS`, or an alias such as "eupnoea"),
    overriding any of its defaults by keyword (see :func:`parameter_specs`).

    Raises ``ValueError`` for an unknown name (with the closest id suggested), an unknown parameter
    (with the allowed ones), or a value out of range (naming the parameter, the value and the allowed
    range), including a tidal volume beyond the subject's inspiratory capacity.
    """
    canonical = _canonical_name(name)
    kind = _KINDS[canonical]
    specs = {spec.name: spec for spec in kind.specs + _STYLE_SPECS}
    for key in params:
        if key not in specs:
            close = difflib.get_close_matches(key, list(specs), n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{canonical}: unknown parameter {key!r}{hint} Allowed: {', '.join(specs)}")

    resolved: dict[str, object] = {}
    for key in ("sex", "posture", "paralysis"):
        resolved[key] = specs[key].validate(canonical, params.get(key, specs[key].default))
    volumes = LungVolumes.for_subject(resolved["sex"], resolved["posture"])
    body_scale = FEMALE_VOLUME_SCALE if resolved["sex"] == "female" else 1.0

    for spec in specs.values():
        if spec.name in resolved:
            continue
        if spec.name in params:
            resolved[spec.name] = spec.validate(canonical, params[spec.name])
        elif spec.name == "ribcage_share":
            resolved[spec.name] = DEFAULT_RIBCAGE_SHARE[resolved["posture"]]
        else:
            default = spec.default * body_scale if spec.scales_with_body else spec.default
            resolved[spec.name] = spec.validate(canonical, default)

    ordered = {key: resolved[key] for key in specs}
    schedule = kind.build(canonical, ordered, volumes)
    cls = ForcedVitalCapacityPattern if canonical == "forced_vital_capacity" else Pattern
    return cls(
        name=canonical,
        params=FrozenParams(ordered),
        volumes=volumes,
        description=_describe(canonical, ordered, volumes),
        _schedule=schedule,
        _explicit=FrozenParams(params),
    )


# --- Style helpers for the simulation ------------------------------------------------------------


def split_volume(pattern: Pattern, volume_above_frc_ml):
    """(ribcage_ml, diaphragm_ml): the parts of the volume above FRC moved by the rib cage and by the
    diaphragm (with the abdomen). They always add up to the volume.

    The pattern's ``ribcage_share`` is the split of a quiet breath at FRC; a full inspiration always
    ends with the fixed reference share ``physiology.RIBCAGE_SHARE_AT_TLC`` (0.6) on the rib cage, so
    TLC is one pose whatever the style (see :func:`anatomy.physiology.ribcage_volume_ml` for the
    curve). For the upright default (share 0.6) the split is exactly linear, 60:40. Below FRC the
    split is linear with the pattern's share. Scalars or arrays.
    """
    ribcage = ribcage_volume_ml(volume_above_frc_ml, pattern.volumes, pattern.ribcage_share)
    return ribcage, _float_or_array(volume_above_frc_ml) - ribcage


def split_diaphragm_volume(pattern: Pattern, diaphragm_ml):
    """(left_ml, right_ml): the diaphragmatic volume above FRC shared between the hemidiaphragms.

    Normally the right dome carries ``RIGHT_HEMIDIAPHRAGM_SHARE`` (0.55, like the right lung). With
    ``paralysis`` set, above FRC that side moves the opposite way by ``PARADOXICAL_DIAPHRAGM_FRACTION``
    (0.3) of its normal share (it rises as the chest inspires), and the healthy side makes up the
    difference, so the two still add up to ``diaphragm_ml`` and the lung volume tracks the pattern;
    below FRC both move as normally (see the fraction's notes). The simulation turns each part into its
    dome's excursion.
    """
    diaphragm = _float_or_array(diaphragm_ml)
    right = RIGHT_HEMIDIAPHRAGM_SHARE * diaphragm
    left = diaphragm - right
    if pattern.paralysis is None:
        return left, right
    paralysed = left if pattern.paralysis == "left" else right
    paralysed = np.where(diaphragm > 0.0, -PARADOXICAL_DIAPHRAGM_FRACTION, 1.0) * paralysed
    if not np.ndim(diaphragm):
        paralysed = float(paralysed)
    healthy = diaphragm - paralysed
    return (paralysed, healthy) if pattern.paralysis == "left" else (healthy, paralysed)


def _float_or_array(value):
    """Scalars stay Python floats (the per-frame path); anything else becomes a float array."""
    return np.asarray(value, dtype=float) if np.ndim(value) else float(value)
