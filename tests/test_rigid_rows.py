"""Points on rigid bones posed in one kernel: against its numpy twin (each bone's own product), bad
input refused."""

from __future__ import annotations

import numpy as np
import pytest

from anatomy.cage import RigidPose
from anatomy.rigid_rows import RigidRows
from anatomy.rotations import rotation_matrix_from_vector


def _pose(rng) -> RigidPose:
    return RigidPose(rotation_matrix_from_vector(rng.normal(size=3)), rng.normal(size=3) * 0.05)


def test_every_point_goes_where_its_own_bone_carries_it():
    rng = np.random.default_rng(7)
    pieces = [("rib_L01", rng.normal(size=(5, 3))), ("sternum_body", rng.normal(size=(3, 3))),
              ("rib_L01", rng.normal(size=(4, 3))), ("rib_R02", rng.normal(size=(1, 3)))]
    rows = RigidRows.of(pieces)
    poses = {carrier: _pose(rng) for carrier in ("rib_L01", "sternum_body", "rib_R02", "xiphoid")}
    twin = np.vstack([poses[carrier].apply(points) for carrier, points in pieces])
    np.testing.assert_allclose(rows.pose(poses), twin, rtol=0, atol=1e-15)
    assert rows.carriers == ("rib_L01", "sternum_body", "rib_R02")
    assert rows.group.tolist() == [0] * 5 + [1] * 3 + [0] * 4 + [2]


def test_the_identity_pose_gives_back_the_rest_points():
    points = np.arange(12.0).reshape(4, 3)
    rows = RigidRows.of([("vertebra_T12", points)])
    identity = RigidPose(np.eye(3), np.zeros(3))
    assert np.array_equal(rows.pose({"vertebra_T12": identity}), points)


def test_no_points_pose_to_an_empty_array():
    assert RigidRows.of([]).pose({}).shape == (0, 3)


def test_a_missing_pose_and_a_wrong_shape_are_refused_by_name():
    rows = RigidRows.of([("rib_L03", np.zeros((2, 3))), ("rib_L04", np.zeros((2, 3)))])
    with pytest.raises(KeyError, match="no pose for rib_L04"):
        rows.pose({"rib_L03": RigidPose(np.eye(3), np.zeros(3))})
    with pytest.raises(ValueError, match=r"points of 'rib_L05': expected shape \(n, 3\), got \(2, 2\)"):
        RigidRows.of([("rib_L05", np.zeros((2, 2)))])
