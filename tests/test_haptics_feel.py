"""Per-tissue haptic properties (anatomy/feel.py)."""

from __future__ import annotations

import dataclasses

import pytest

from anatomy.feel import TISSUE_FEEL, TissueFeel, tissue_feel
from anatomy.ids import ORGAN_IDENTITIES, TISSUES


def test_every_tissue_of_every_organ_has_a_feel():
    assert tuple(TISSUE_FEEL) == TISSUES
    for identity in ORGAN_IDENTITIES.values():
        assert tissue_feel(identity.tissue).tissue == identity.tissue


def test_stiffness_follows_the_fraction_of_device_maximum_presets():
    # peers.md §4.2: lung 0.1-0.2, diaphragm/muscle 0.3-0.4, cartilage about 0.6, bone 0.8-1.0.
    assert 0.1 <= TISSUE_FEEL["lung"].stiffness <= 0.2
    assert 0.3 <= TISSUE_FEEL["muscle"].stiffness <= 0.4
    assert TISSUE_FEEL["cartilage"].stiffness == pytest.approx(0.6)
    assert 0.8 <= TISSUE_FEEL["bone"].stiffness <= 1.0
    order = ["lung", "muscle", "cartilage", "bone"]
    assert [TISSUE_FEEL[t].stiffness for t in order] == sorted(TISSUE_FEEL[t].stiffness for t in order)


def test_the_pseudo_haptic_lag_grows_with_stiffness():
    by_stiffness = sorted(TISSUE_FEEL.values(), key=lambda f: f.stiffness)
    assert [f.lag for f in by_stiffness] == sorted(f.lag for f in by_stiffness)


def test_an_unknown_tissue_is_named_with_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown tissue 'lungs'; did you mean 'lung'\? \(known: bone, "):
        tissue_feel("lungs")
    with pytest.raises(ValueError, match="unknown tissue 3"):
        tissue_feel(3)


def test_the_table_is_frozen():
    with pytest.raises(TypeError):
        TISSUE_FEEL["lung"] = TISSUE_FEEL["bone"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        TISSUE_FEEL["lung"].stiffness = 1.0


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"tissue": "skin"}, "tissue is not one of"),
        ({"stiffness": 0.0}, r"stiffness 0.0 is not a fraction in \(0, 1\]"),
        ({"stiffness": 1.5}, "stiffness 1.5 is not a fraction"),
        ({"damping": -0.1}, r"damping -0.1 is not a fraction in \[0, 1\]"),
        ({"lag": float("nan")}, "lag must be a finite number"),
        ({"dynamic_friction": 0.5}, r"dynamic \(0.5\) <= static \(0.05\)"),
        ({"static_friction": True}, "static_friction must be a finite number"),
    ],
)
def test_a_bad_feel_is_refused_with_the_reason(fields, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(TISSUE_FEEL["lung"], **fields)


def test_a_valid_feel_can_be_made():
    feel = TissueFeel("lung", 0.2, 0.0, 0.0, 0.0, 0.0)
    assert feel.stiffness == 0.2
