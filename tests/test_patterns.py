"""Breathing patterns: waveform shape, timing, parameters and the breathing-style helpers."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anatomy.patterns import (
    PATTERN_IDS,
    PHASES,
    RIGHT_HEMIDIAPHRAGM_SHARE,
    ForcedVitalCapacityPattern,
    inspiration_fraction,
    make_pattern,
    parameter_specs,
    split_diaphragm_volume,
    split_volume,
)
from anatomy.physiology import RIBCAGE_SHARE_AT_TLC, LungVolumes

REQUIRED = (
    "quiet",
    "deep",
    "tachypnoea",
    "bradypnoea",
    "apnoea",
    "sigh",
    "cheyne_stokes",
    "kussmaul",
    "biot",
    "forced_vital_capacity",
)
REGULAR = ("quiet", "deep", "tachypnoea", "bradypnoea", "hyperpnoea", "kussmaul", "apneustic")
PERIODIC = tuple(name for name in PATTERN_IDS if name != "apnoea")


def sample_times(pattern, points=20001):
    """Dense samples of one period plus every segment start, where the extremes of V lie."""
    period = pattern.period_s
    return np.union1d(np.linspace(0.0, period, points), np.asarray(pattern.phase_boundaries_s))


def breath_peaks(pattern):
    """Volumes at the end of each inspiration (start of each pause or expiration after one)."""
    starts = pattern.phase_boundaries_s
    return [
        pattern.volume_above_frc_ml(b)
        for a, b in itertools.pairwise(starts)
        if pattern.phase(a) == "inspiration" and pattern.phase(b) != "inspiration"
    ]


def first_boundary_after(pattern, t, phase):
    return next(b for b in pattern.phase_boundaries_s if b > t and pattern.phase(b) == phase)


def test_required_ids_present():
    assert set(REQUIRED) <= set(PATTERN_IDS)
    assert {"apneustic", "hyperpnoea"} <= set(PATTERN_IDS)


@pytest.mark.parametrize("name", PATTERN_IDS)
class TestEveryPattern:
    def test_description_is_one_sentence(self, name):
        text = make_pattern(name).description
        assert text.endswith(".") and ". " not in text and len(text) > 20

    def test_stays_between_rv_and_tlc(self, name):
        pattern = make_pattern(name)
        low, high = pattern.volume_range_ml
        assert -pattern.volumes.erv_ml - 1e-9 <= low <= high <= pattern.volumes.ic_ml + 1e-9
        times = sample_times(pattern) if pattern.period_s else np.linspace(0, 60, 101)
        volume = pattern.volume_above_frc_ml(times)
        assert low - 1e-9 <= volume.min() and volume.max() <= high + 1e-9

    def test_phases_are_known(self, name):
        pattern = make_pattern(name)
        for t in np.linspace(0.0, pattern.period_s or 60.0, 97):
            assert pattern.phase(float(t)) in PHASES

    def test_scalar_and_array_agree(self, name):
        pattern = make_pattern(name)
        times = np.linspace(-7.0, 130.0, 53)
        volumes = pattern.volume_above_frc_ml(times)
        flows = pattern.flow_ml_s(times)
        for t, v, q in zip(times, volumes, flows):
            scalar = pattern.volume_above_frc_ml(float(t))
            assert isinstance(scalar, float)
            assert scalar == pytest.approx(v, abs=1e-9)
            assert pattern.flow_ml_s(float(t)) == pytest.approx(q, abs=1e-9)
        assert pattern.volume_above_frc_ml(times.reshape(-1, 1)).shape == (53, 1)


@pytest.mark.parametrize("name", PERIODIC)
class TestPeriodicWaveforms:
    def test_continuous_at_every_segment_boundary_and_cycle_end(self, name):
        pattern = make_pattern(name)
        period = pattern.period_s
        epsilon = 1e-7
        largest_flow = np.max(np.abs(pattern.flow_ml_s(sample_times(pattern))))
        tolerance = 2.5 * largest_flow * epsilon + 1e-6
        for boundary in pattern.phase_boundaries_s[1:] + (period,):
            before = pattern.volume_above_frc_ml(boundary - epsilon)
            after = pattern.volume_above_frc_ml(boundary + epsilon)
            assert abs(before - after) <= tolerance, boundary
        assert pattern.volume_above_frc_ml(0.0) == pytest.approx(0.0, abs=1e-9)
        assert pattern.volume_above_frc_ml(period * (1 - 1e-15)) == pytest.approx(0.0, abs=1e-6)

    def test_repeats_with_its_period(self, name):
        pattern = make_pattern(name)
        times = np.linspace(0.0, pattern.period_s, 37)
        np.testing.assert_allclose(
            pattern.volume_above_frc_ml(times + 3 * pattern.period_s),
            pattern.volume_above_frc_ml(times),
            atol=1e-6,
        )

    def test_flow_is_the_derivative_of_volume(self, name):
        pattern = make_pattern(name)
        step = 1e-5
        times = np.linspace(0.0, pattern.period_s, 3001)[1:-1]
        boundaries = np.asarray(pattern.phase_boundaries_s + (pattern.period_s,))
        away = np.min(np.abs(times[:, None] - boundaries[None, :]), axis=1) > 10 * step
        times = times[away]
        numeric = (pattern.volume_above_frc_ml(times + step) - pattern.volume_above_frc_ml(times - step)) / (
            2 * step
        )
        analytic = pattern.flow_ml_s(times)
        scale = np.max(np.abs(analytic))
        np.testing.assert_allclose(numeric, analytic, atol=1e-4 * scale)

    def test_flow_positive_on_inspiration(self, name):
        pattern = make_pattern(name)
        for t in np.linspace(0.0, pattern.period_s, 401):
            flow = pattern.flow_ml_s(float(t))
            phase = pattern.phase(float(t))
            if phase == "inspiration":
                assert flow >= 0.0
            elif phase in ("expiration", "forced expiration"):
                assert flow < 0.0
            else:
                assert flow == 0.0


@pytest.mark.parametrize("name", REGULAR)
class TestRegularBreaths:
    def test_tidal_volume_is_the_parameter(self, name):
        for tidal in (None, 700.0):
            pattern = make_pattern(name) if tidal is None else make_pattern(name, tidal_volume_ml=tidal)
            volume = pattern.volume_above_frc_ml(sample_times(pattern))
            assert volume.max() - volume.min() == pytest.approx(pattern.params["tidal_volume_ml"], abs=1e-6)

    def test_timing_follows_rate_and_ie_ratio(self, name):
        pattern = make_pattern(name, ie_ratio=1.7)
        pause_in = pattern.params.get("end_inspiratory_pause_s", 0.0)
        pause_out = pattern.params.get("end_expiratory_pause_s", 0.0)
        expiration_start = first_boundary_after(pattern, 0.0, "expiration")
        inspiration = expiration_start - pause_in
        expiration = pattern.period_s - pause_out - expiration_start
        assert pattern.period_s == pytest.approx(60.0 / pattern.params["rate_bpm"])
        assert expiration / inspiration == pytest.approx(1.7)
        assert pattern.phase(0.5 * inspiration) == "inspiration"

    def test_half_cosine_inspiration(self, name):
        pattern = make_pattern(name)
        inspiration = first_boundary_after(pattern, 0.0, "expiration") - pattern.params.get(
            "end_inspiratory_pause_s", 0.0
        )
        tidal = pattern.params["tidal_volume_ml"]
        for t in np.linspace(0.0, inspiration, 11):
            expected = tidal * (1 - math.cos(math.pi * t / inspiration)) / 2
            assert pattern.volume_above_frc_ml(t) == pytest.approx(expected, abs=1e-6)


class TestDefaults:
    def test_quiet(self):
        p = make_pattern("quiet").params
        assert 12 <= p["rate_bpm"] <= 15 and p["tidal_volume_ml"] == 500 and p["ie_ratio"] == 2.0
        assert p["ribcage_share"] == 0.6 and p["posture"] == "upright" and p["paralysis"] is None

    def test_deep_is_near_three_litres(self):
        pattern = make_pattern("deep")
        assert 2500 <= pattern.params["tidal_volume_ml"] <= pattern.volumes.ic_ml

    def test_rate_classes(self):
        assert make_pattern("tachypnoea").params["rate_bpm"] > 20
        assert make_pattern("bradypnoea").params["rate_bpm"] < 12
        kussmaul = make_pattern("kussmaul").params
        assert 1500 <= kussmaul["tidal_volume_ml"] <= 2000 and 20 <= kussmaul["rate_bpm"] <= 30

    def test_female_volume_defaults_scale(self):
        male, female = make_pattern("deep"), make_pattern("deep", sex="female")
        assert female.params["tidal_volume_ml"] == pytest.approx(0.78 * male.params["tidal_volume_ml"])
        assert female.volumes == LungVolumes.for_subject("female")

    def test_every_default_pattern_builds_for_every_subject(self):
        for name in PATTERN_IDS:
            for sex in ("male", "female"):
                for posture in ("upright", "supine"):
                    make_pattern(name, sex=sex, posture=posture)

    def test_specs_list_style_parameters(self):
        names = [spec.name for spec in parameter_specs("quiet")]
        for required in ("rate_bpm", "tidal_volume_ml", "ie_ratio", "ribcage_share", "posture", "paralysis"):
            assert required in names


class TestStyle:
    def test_ribcage_share_follows_posture_unless_given(self):
        supine = make_pattern("quiet", posture="supine")
        assert supine.ribcage_share == 0.35
        assert supine.volumes == LungVolumes.for_subject("male", "supine")
        assert make_pattern("quiet", posture="supine", ribcage_share=0.5).ribcage_share == 0.5
        assert make_pattern("quiet").with_params(posture="supine").ribcage_share == 0.35
        assert make_pattern("quiet", ribcage_share=0.8).with_params(posture="supine").ribcage_share == 0.8

    def test_with_params_keeps_explicit_values(self):
        pattern = make_pattern("quiet", rate_bpm=14).with_params(tidal_volume_ml=450)
        assert pattern.params["rate_bpm"] == 14 and pattern.params["tidal_volume_ml"] == 450
        assert pattern == make_pattern("quiet", rate_bpm=14, tidal_volume_ml=450)
        assert hash(pattern) == hash(make_pattern("quiet", rate_bpm=14, tidal_volume_ml=450))

    @given(volume=st.floats(-1100.0, 3500.0), share=st.floats(0.0, 1.0))
    def test_split_adds_up(self, volume, share):
        ribcage, diaphragm = split_volume(make_pattern("quiet", ribcage_share=share), volume)
        assert ribcage + diaphragm == pytest.approx(volume, abs=1e-9)

    def test_split_upright_is_sixty_forty(self):
        ribcage, diaphragm = split_volume(make_pattern("quiet"), 500.0)
        assert (ribcage, diaphragm) == pytest.approx((300.0, 200.0))
        ribcage, diaphragm = split_volume(make_pattern("quiet"), np.array([0.0, 1000.0]))
        np.testing.assert_allclose(ribcage, [0.0, 600.0])

    @pytest.mark.parametrize("posture", ["upright", "supine"])
    def test_split_at_tlc_is_the_reference_share(self, posture):
        pattern = make_pattern("deep", posture=posture)
        ribcage, _ = split_volume(pattern, pattern.volumes.ic_ml)
        assert ribcage == RIBCAGE_SHARE_AT_TLC * pattern.volumes.ic_ml

    def test_hemidiaphragms(self):
        left, right = split_diaphragm_volume(make_pattern("quiet"), 200.0)
        assert right == pytest.approx(RIGHT_HEMIDIAPHRAGM_SHARE * 200.0) and left + right == pytest.approx(
            200.0
        )
        for side in ("left", "right"):
            left, right = split_diaphragm_volume(make_pattern("quiet", paralysis=side), 200.0)
            paralysed, healthy = (left, right) if side == "left" else (right, left)
            assert paralysed < 0.0 < healthy  # paradoxical rise on inspiration
            assert left + right == pytest.approx(200.0)
            # Below FRC (active expiration) both rise as they normally do.
            assert split_diaphragm_volume(make_pattern("quiet", paralysis=side), -200.0) == pytest.approx(
                split_diaphragm_volume(make_pattern("quiet"), -200.0)
            )
            both = split_diaphragm_volume(make_pattern("quiet", paralysis=side), np.array([-200.0, 200.0]))
            np.testing.assert_allclose(np.transpose(both), [(-90.0, -110.0), (left, right)])

    def test_inspiration_fraction(self):
        volumes = LungVolumes.for_subject()
        assert inspiration_fraction(volumes.ic_ml, volumes) == 1.0
        assert inspiration_fraction(-volumes.erv_ml, volumes) == pytest.approx(
            -volumes.erv_ml / volumes.ic_ml
        )


class TestSpecificPatterns:
    def test_apnoea_is_flat_at_frc(self):
        pattern = make_pattern("apnoea")
        times = np.linspace(-100.0, 1000.0, 1001)
        assert np.all(pattern.volume_above_frc_ml(times) == 0.0)
        assert np.all(pattern.flow_ml_s(times) == 0.0)
        assert pattern.period_s is None and pattern.phase(12.3) == "apnoea"

    def test_pauses_hold_the_volume(self):
        pattern = make_pattern("quiet", end_inspiratory_pause_s=0.5, end_expiratory_pause_s=1.0)
        start = first_boundary_after(pattern, 0.0, "end-inspiratory pause")
        assert pattern.phase(start + 0.25) == "end-inspiratory pause"
        assert pattern.volume_above_frc_ml(start + 0.25) == pytest.approx(500.0)
        assert pattern.phase(pattern.period_s - 0.5) == "end-expiratory pause"
        assert pattern.volume_above_frc_ml(pattern.period_s - 0.5) == pytest.approx(0.0, abs=1e-9)

    def test_apneustic_holds_at_end_inspiration(self):
        pattern = make_pattern("apneustic")
        assert 2.0 <= pattern.params["end_inspiratory_pause_s"] <= 3.0
        assert "end-inspiratory pause" in {
            pattern.phase(float(t)) for t in np.linspace(0, pattern.period_s, 200)
        }

    def test_sigh(self):
        pattern = make_pattern("sigh")
        volume = pattern.volume_above_frc_ml(sample_times(pattern))
        sigh = pattern.params["sigh_multiple"] * pattern.params["tidal_volume_ml"]
        assert 2.0 <= pattern.params["sigh_multiple"] <= 3.0
        assert volume.max() - volume.min() == pytest.approx(sigh)
        peaks = breath_peaks(pattern)
        assert sum(peak == pytest.approx(sigh) for peak in peaks) == 1
        assert all(peak == pytest.approx(pattern.params["tidal_volume_ml"]) for peak in peaks[1:])
        breath = 60.0 / pattern.params["rate_bpm"]
        assert abs(pattern.period_s - pattern.params["sigh_interval_s"]) <= breath

    def test_sigh_must_fit_inspiratory_capacity(self):
        with pytest.raises(ValueError, match="sigh_multiple"):
            make_pattern("sigh", tidal_volume_ml=1200, sigh_multiple=3.5)

    @pytest.mark.parametrize("cycle, apnoea", [(60, 20), (45, 10), (45, 30), (90, 10), (90, 30)])
    def test_cheyne_stokes(self, cycle, apnoea):
        pattern = make_pattern("cheyne_stokes", cycle_s=cycle, apnoea_s=apnoea)
        assert 45.0 <= pattern.period_s <= 90.0
        assert pattern.period_s == pytest.approx(cycle)
        start = next(b for b in pattern.phase_boundaries_s if pattern.phase(b) == "apnoea")
        flat = np.linspace(start, pattern.period_s, 50, endpoint=False)
        assert pattern.period_s - start == pytest.approx(apnoea)
        assert np.all(pattern.volume_above_frc_ml(flat) == pytest.approx(0.0, abs=1e-9))
        peaks = breath_peaks(pattern)
        largest = int(np.argmax(peaks))
        assert max(peaks) == pytest.approx(pattern.params["tidal_volume_ml"])
        # Crescendo, then decrescendo (an even breath count has two equal middle breaths).
        assert peaks[0] < max(peaks) / 2 and peaks[-1] < max(peaks) / 2
        assert np.all(np.diff(peaks[: largest + 1]) > 0) and np.all(np.diff(peaks[largest:]) <= 1e-9)

    def test_biot(self):
        pattern = make_pattern("biot")
        assert make_pattern("biot") == pattern  # deterministic
        assert make_pattern("biot", seed=1).period_s != pattern.period_s
        peaks = breath_peaks(pattern)
        assert all(peak == pytest.approx(pattern.params["tidal_volume_ml"]) for peak in peaks)
        starts = pattern.phase_boundaries_s + (pattern.period_s,)
        apnoeas = [b - a for a, b in itertools.pairwise(starts) if pattern.phase(a) == "apnoea"]
        assert len(apnoeas) >= 3 and len({round(a, 6) for a in apnoeas}) > 1  # irregular
        assert all(10.0 <= a <= 30.0 for a in apnoeas)
        assert len(peaks) == len(apnoeas) * pattern.params["cluster_breaths"]

    def test_biot_apnoea_bounds_must_be_ordered(self):
        with pytest.raises(ValueError, match="apnoea_min_s"):
            make_pattern("biot", apnoea_min_s=40, apnoea_max_s=20)

    def test_forced_vital_capacity(self):
        pattern = make_pattern("forced_vital_capacity")
        assert isinstance(pattern, ForcedVitalCapacityPattern)
        volumes = pattern.volumes
        assert pattern.volume_range_ml == pytest.approx((-volumes.erv_ml, volumes.ic_ml))
        assert pattern.fvc_ml == volumes.vc_ml
        assert pattern.params["forced_tau_s"] == 0.6
        assert pattern.fev1_fvc_ratio == pytest.approx(0.81, abs=0.01)
        start = pattern.forced_expiration_start_s
        assert pattern.phase(start + 0.5) == "forced expiration"
        assert pattern.volume_above_frc_ml(start) == pytest.approx(volumes.ic_ml)
        measured_fev1 = pattern.volume_above_frc_ml(start) - pattern.volume_above_frc_ml(start + 1.0)
        assert measured_fev1 == pytest.approx(pattern.fev1_ml)
        end = start + pattern.params["expiration_s"]
        assert pattern.volume_above_frc_ml(end) == pytest.approx(-volumes.erv_ml)
        assert pattern.peak_expiratory_flow_ml_s == pytest.approx(-pattern.flow_ml_s(start + 1e-12), rel=1e-6)
        assert pattern.volume_above_frc_ml(pattern.period_s) == pytest.approx(0.0, abs=1e-9)

    def test_forced_vital_capacity_tau_changes_the_ratio(self):
        slow = make_pattern("forced_vital_capacity", forced_tau_s=1.2)
        assert slow.fev1_fvc_ratio < 0.6  # an obstructive-looking curve
        expected = (1 - math.exp(-1 / 1.2)) / (1 - math.exp(-6 / 1.2))
        assert slow.fev1_fvc_ratio == pytest.approx(expected)


class TestErrors:
    def test_unknown_name_suggests(self):
        with pytest.raises(ValueError, match="did you mean 'quiet'"):
            make_pattern("quite")
        with pytest.raises(ValueError, match="cheyne_stokes"):
            make_pattern("cheyne stoke")
        with pytest.raises(ValueError, match="unknown breathing pattern"):
            make_pattern("zzzz")

    def test_aliases(self):
        assert make_pattern("eupnoea").name == "quiet"
        assert make_pattern("Cheyne-Stokes").name == "cheyne_stokes"
        assert make_pattern("FVC").name == "forced_vital_capacity"

    def test_unknown_parameter(self):
        with pytest.raises(ValueError, match="unknown parameter 'rate_bmp'.*did you mean 'rate_bpm'"):
            make_pattern("quiet", rate_bmp=12)
        with pytest.raises(ValueError, match="unknown parameter 'end_inspiratory_pause_s'"):
            make_pattern("kussmaul", end_inspiratory_pause_s=1.0)
        with pytest.raises(ValueError, match="unknown parameter 'rate_bpm'"):
            make_pattern("apnoea", rate_bpm=12)

    @pytest.mark.parametrize(
        "name, param, value, allowed",
        [
            ("quiet", "rate_bpm", 100, "10 <= rate_bpm <= 20"),
            ("tachypnoea", "rate_bpm", 20, "20 < rate_bpm <= 60"),
            ("bradypnoea", "rate_bpm", 12, "2 <= rate_bpm < 12"),
            ("quiet", "tidal_volume_ml", 0, "0 < tidal_volume_ml"),
            ("quiet", "tidal_volume_ml", 4000, "tidal_volume_ml <= 3500"),
            ("quiet", "ie_ratio", 0.1, "0.25 <= ie_ratio <= 6"),
            ("quiet", "ie_ratio", 7, "0.25 <= ie_ratio <= 6"),
            ("quiet", "ribcage_share", 1.5, "0 <= ribcage_share <= 1"),
            ("quiet", "ribcage_share", -0.1, "0 <= ribcage_share <= 1"),
            ("quiet", "posture", "prone", "'upright', 'supine'"),
            ("quiet", "paralysis", "both", "None, 'left', 'right'"),
            ("quiet", "sex", "x", "'male', 'female'"),
            ("quiet", "rate_bpm", math.nan, "rate_bpm"),
            ("quiet", "rate_bpm", True, "rate_bpm"),
            ("quiet", "rate_bpm", "12", "rate_bpm"),
            ("cheyne_stokes", "cycle_s", 30, "45 <= cycle_s <= 90"),
            ("cheyne_stokes", "apnoea_s", 40, "10 <= apnoea_s <= 30"),
            ("biot", "cluster_breaths", 2.5, "whole number"),
            ("forced_vital_capacity", "forced_tau_s", 5, "0.2 <= forced_tau_s <= 2"),
        ],
    )
    def test_out_of_range_names_param_value_and_range(self, name, param, value, allowed):
        with pytest.raises(ValueError) as error:
            make_pattern(name, **{param: value})
        message = str(error.value)
        assert param in message and allowed in message
        if isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value):
            assert f"{value:g}" in message

    def test_timing_that_does_not_fit(self):
        with pytest.raises(ValueError, match="rate_bpm"):
            make_pattern("quiet", rate_bpm=20, end_inspiratory_pause_s=2.0, end_expiratory_pause_s=1.0)


@settings(max_examples=60, deadline=None)
@given(
    rate=st.floats(10.0, 20.0),
    tidal=st.floats(50.0, 3500.0),
    ie=st.floats(0.25, 6.0),
    tau=st.floats(0.1, 3.0),
    pause_in=st.floats(0.0, 0.5),
    pause_out=st.floats(0.0, 0.5),
)
def test_any_valid_quiet_breath_closes_and_matches_its_tidal_volume(
    rate, tidal, ie, tau, pause_in, pause_out
):
    pattern = make_pattern(
        "quiet",
        rate_bpm=rate,
        tidal_volume_ml=tidal,
        ie_ratio=ie,
        expiratory_tau_s=tau,
        end_inspiratory_pause_s=pause_in,
        end_expiratory_pause_s=pause_out,
    )
    volume = pattern.volume_above_frc_ml(sample_times(pattern, 2001))
    assert volume.max() == pytest.approx(tidal) and volume.min() == pytest.approx(0.0, abs=1e-9)
    assert pattern.volume_above_frc_ml(pattern.period_s) == pytest.approx(0.0, abs=1e-9)
    assert pattern.volume_above_frc_ml(pattern.period_s - 1e-9) == pytest.approx(0.0, abs=1e-3)
