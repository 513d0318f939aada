"""ChainMail's promises over random bodies (hypothesis): random points joined by random link graphs
or random triangles, random per-element materials, random sponsor sets, targets and base poses.

What ``chainmail.Body`` promises (``chainmail/body.py``):

* every state stays finite;
* starting from a valid state, ``deform(method="exact")`` leaves every link inside its limits. Without
  a conflict the sponsors reach their targets; with one, the contradicted sponsors yield and are
  reported (``conflicting_sponsors`` among the sponsors, ``conflicts`` counting ``conflict_elements``),
  and the links are still valid: the result is the mean of two valid one-sided projections;
* ``relax`` keeps a valid state valid and leaves held sponsors where they are;
* ``method="seed"`` (the 2008 baseline) promises no validity, only finite positions.

Under ``CI=true`` the examples are derandomized, so a failure reproduces from the log.
"""

from __future__ import annotations

import os

import numpy as np
import trimesh
from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from chainmail import RIGID, Body, Material

# Coordinates are at most 5 and moves at most 2: 1e-9 is rounding, a broken link is far above it.
VALID = 1e-9
SETTINGS = settings(max_examples=80, deadline=None, derandomize=os.environ.get("CI") == "true")

_coordinate = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)
_move = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)

materials = st.one_of(
    st.just(RIGID),
    st.builds(
        Material,
        compression=st.floats(0.05, 1.0),
        stretch=st.floats(1.0, 3.0),
        shear=st.floats(0.0, 0.5),
    ),
)


@st.composite
def bodies(draw) -> Body:
    """A small body: random points linked by a random edge graph or random triangles, or a closed
    surface (an icosphere, its vertices jittered)."""
    shape = draw(st.sampled_from(["edges", "triangles", "surface"]))
    if shape == "surface":
        sphere = trimesh.creation.icosphere(
            subdivisions=draw(st.integers(0, 2)), radius=draw(st.floats(0.5, 4.0))
        )
        jitter = draw(hnp.arrays(np.float64, sphere.vertices.shape, elements=st.floats(-0.2, 0.2)))
        body = Body.from_mesh(sphere.vertices + jitter, sphere.faces, draw(materials))
        n = body.n_elements
    else:
        n = draw(st.integers(2 if shape == "edges" else 3, 24))
        points = draw(hnp.arrays(np.float64, (n, 3), elements=_coordinate))
    if shape == "triangles":
        triangles = draw(
            st.lists(
                st.lists(st.integers(0, n - 1), min_size=3, max_size=3, unique=True),
                min_size=1,
                max_size=3 * n,
            )
        )
        body = Body.from_mesh(points, np.array(triangles), draw(materials))
    elif shape == "edges":
        pairs = draw(
            st.lists(
                st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)).filter(lambda e: e[0] != e[1]),
                min_size=1,
                max_size=3 * n,
                unique_by=lambda e: (min(e), max(e)),
            )
        )
        body = Body.from_edges(points, np.array(pairs), draw(materials))
    # Some elements get other tissues; links take their stiffer endpoint.
    for _ in range(draw(st.integers(0, 3))):
        chosen = draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=n, unique=True))
        body.set_material(chosen, draw(materials))
    return body


@st.composite
def deforms(draw, n: int):
    sponsors = draw(st.lists(st.integers(0, n - 1), max_size=n, unique=True))
    moves = draw(hnp.arrays(np.float64, (len(sponsors), 3), elements=_move))
    # Sometimes the carrier moves too: the limits apply to displacements from the base.
    base_shift = draw(st.none() | hnp.arrays(np.float64, (n, 3), elements=_move))
    return np.array(sponsors, dtype=np.int64), moves, base_shift


operations = st.one_of(
    st.tuples(st.just("deform")),
    st.tuples(st.just("relax"), st.integers(1, 6), st.floats(0.0, 1.0)),
    st.tuples(st.just("release")),
)


def _check_exact(body: Body, sponsors: np.ndarray, targets: np.ndarray, result) -> None:
    positions = body.positions
    assert np.isfinite(positions).all()
    assert result.method == "exact" and result.sponsors == len(sponsors)
    assert body.max_violation() <= VALID, (result, body.max_violation())
    assert list(result.conflict_elements) == sorted(set(result.conflict_elements.tolist()))
    assert result.conflicts == len(result.conflict_elements)
    assert set(result.conflicting_sponsors.tolist()) <= set(sponsors.tolist())
    assert set(result.conflicting_sponsors.tolist()) <= set(result.conflict_elements.tolist())
    assert np.isfinite(result.sponsor_miss) and result.sponsor_miss >= 0.0
    assert 0 <= result.moved <= body.n_elements and 0 <= result.visited <= body.n_elements
    event("sponsors contradicted each other" if result.conflicts else "consistent sponsors")
    if result.conflicts == 0:
        # Consistent sponsors are met exactly.
        assert result.sponsor_miss <= VALID, result
        if len(sponsors):
            np.testing.assert_allclose(positions[sponsors], targets, atol=VALID)


@SETTINGS
@given(body=bodies(), data=st.data())
def test_exact_deform_from_a_valid_state_is_valid_and_meets_consistent_sponsors(body, data):
    assert body.max_violation() == 0.0  # the rest shape is valid
    for _ in range(data.draw(st.integers(1, 4), label="deforms")):
        sponsors, moves, base_shift = data.draw(deforms(body.n_elements))
        base = None if base_shift is None else body.rest + base_shift
        origin = body.rest if base is None else base
        targets = origin[sponsors] + moves
        result = body.deform(sponsors, targets, method="exact", base=base)
        _check_exact(body, sponsors, targets, result)


@SETTINGS
@given(body=bodies(), data=st.data())
def test_relaxing_keeps_every_state_valid_and_the_held_sponsors_in_place(body, data):
    for step in data.draw(st.lists(operations, min_size=1, max_size=8), label="operations"):
        if step[0] == "deform":
            sponsors, moves, _ = data.draw(deforms(body.n_elements))
            targets = body.rest[sponsors] + moves
            _check_exact(body, sponsors, targets, body.deform(sponsors, targets))
        elif step[0] == "relax":
            held = body.held
            before = body.positions[held]
            result = body.relax(iterations=step[1], rest_pull=step[2])
            assert 1 <= result.sweeps <= step[1] and np.isfinite(result.largest_move)
            assert np.isfinite(body.positions).all()
            assert body.max_violation() <= VALID
            np.testing.assert_array_equal(body.positions[held], before)
        else:
            body.release()
            assert body.held.size == 0


@SETTINGS
@given(body=bodies(), data=st.data())
def test_the_seed_baseline_never_produces_a_non_finite_position(body, data):
    for _ in range(data.draw(st.integers(1, 4), label="deforms")):
        sponsors, moves, _ = data.draw(deforms(body.n_elements))
        result = body.deform(sponsors, body.rest[sponsors] + moves, method="seed")
        assert np.isfinite(body.positions).all()
        assert result.conflicts == 0 and result.sponsors == len(sponsors)
    body.relax(iterations=3)
    assert np.isfinite(body.positions).all()


@SETTINGS
@given(body=bodies())
def test_reset_after_anything_returns_to_a_valid_rest_shape(body):
    body.deform([0], [body.rest[0] + 1.5], method="seed")
    body.reset()
    assert np.array_equal(body.positions, body.rest) and body.max_violation() == 0.0
