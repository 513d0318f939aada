"""The lungs' harmonic carrier for free vertices: weights, the maximum principle, exact translations."""

from __future__ import annotations

import numpy as np
import trimesh

from anatomy.organ import Organ
from anatomy.soft import Combined, HarmonicBlend


def _two_spheres():
    organs = {}
    for k, organ_id in enumerate(("a", "b")):
        sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
        organs[organ_id] = Organ(id=organ_id, name=organ_id, group="lungs", vertices=sphere.vertices + (0.2 * k, 0, 0),
                                 faces=sphere.faces.astype(np.int32), ta98="", fma="", color=(200, 150, 150),
                                 tissue="lung", closed=True)
    return Combined.of(organs, ("a", "b"))


def _blend(mesh):
    rest = mesh.vertices
    # Sponsors: each sphere's upper cap and lower cap; the free band around its equator.
    height = rest[:, 2]
    sponsors = np.flatnonzero(np.abs(height) > 0.02)
    free = np.setdiff1d(np.arange(len(rest)), sponsors)
    return HarmonicBlend.solve(rest, mesh.faces, free, sponsors, mesh), free, sponsors


def test_weights_are_a_partition_of_unity_within_each_organ():
    mesh = _two_spheres()
    blend, free, sponsors = _blend(mesh)
    assert len(blend.weights) == 2
    for rows, bordering, weights in zip(blend.free_rows, blend.sponsor_rows, blend.weights):
        np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-12)
        assert (weights >= -1e-12).all()  # the discrete maximum principle: no overshoot
        organ_of_free = free[rows] >= len(mesh.vertices) // 2
        organ_of_sponsor = sponsors[bordering] >= len(mesh.vertices) // 2
        assert (organ_of_free == organ_of_free[0]).all() and (organ_of_sponsor == organ_of_free[0]).all()


def test_a_translation_of_the_sponsors_carries_the_free_vertices_exactly():
    mesh = _two_spheres()
    blend, free, sponsors = _blend(mesh)
    motion = np.tile([0.003, -0.001, 0.002], (len(sponsors), 1))
    np.testing.assert_allclose(blend.motion(motion, len(free)), motion[: len(free)], atol=1e-15)


def test_free_motion_stays_between_the_sponsors_motions():
    mesh = _two_spheres()
    blend, free, sponsors = _blend(mesh)
    rng = np.random.default_rng(3)
    motion = rng.normal(size=(len(sponsors), 3))
    moved = blend.motion(motion, len(free))
    assert (moved.min(axis=0) >= motion.min(axis=0) - 1e-12).all()
    assert (moved.max(axis=0) <= motion.max(axis=0) + 1e-12).all()
