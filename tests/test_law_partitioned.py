"""Partitioned IBVS (controllers/partitioned.py): its z features' rates against finite
differences of a hand projection (the signs of the laws), the features and the z twist by
hand, the xy part as a least-squares solution (normal equations), and the point of the law:
for a pure rotation about the optical axis it commands no retreat where IBVS does."""

from __future__ import annotations

import math

import numpy as np
import pytest
from references import project_by_hand, twist_exp
from scipy.spatial.transform import Rotation

from controllers.base import DIAG_INDEX, Fault, Observation, faults_of
from controllers.ibvs import IbvsLaw
from controllers.partitioned import (
    XY_COLUMNS,
    PartitionedLaw,
    hull_sigma,
    longest_pair,
    partitioned_twist,
    segment_angle,
    wrap_angle,
    z_twist,
)
from vision.camera import PinholeCamera
from vision.interaction import interaction_matrix
from vision.transforms import make_pose

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)


def test_features_by_hand():
    sq = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.2], [0.0, 0.2], [0.1, 0.1]])  # + inner pt
    assert hull_sigma(sq) == pytest.approx(0.2, abs=1e-15)  # sqrt(0.04)
    assert hull_sigma(np.array([[0.0, 0.0], [0.1, 0.1], [0.2, 0.2]])) == 0.0  # flat
    assert segment_angle(sq, 0, 2) == pytest.approx(math.pi / 4)
    assert segment_angle(sq, 2, 0) == pytest.approx(-3 * math.pi / 4)
    assert longest_pair(sq, np.ones(5, bool)) in ((0, 2), (1, 3))
    assert longest_pair(sq, np.array([1, 1, 0, 1, 1], bool)) == (1, 3)
    assert wrap_angle(3.5) == pytest.approx(3.5 - 2 * math.pi)
    assert wrap_angle(-0.5) == pytest.approx(-0.5)


def test_z_twist_by_hand():
    # w_z = 2 wrap(0.5 - 0.2) = 0.6; v_z = 1.5 ln(0.3 / 0.2).
    np.testing.assert_allclose(z_twist(0.5, 0.2, 0.2, 0.3, 2.0, 1.5),
                               [1.5 * math.log(1.5), 0.6], atol=1e-15)
    # A 200 deg error is a -160 deg one.
    assert z_twist(math.radians(100), math.radians(-100), 1.0, 1.0, 1.0, 1.0)[1] == \
        pytest.approx(math.radians(-160))


def _marks(X_WC):
    p_C = np.array([[0.05, 0.04, 0.45], [-0.06, 0.05, 0.5], [-0.04, -0.05, 0.42],
                    [0.07, -0.03, 0.48], [0.0, 0.01, 0.55]])
    return (X_WC[:3, :3] @ p_C.T).T + X_WC[:3, 3]


def _features(X_WC, p_W, i, j):
    uv, Z = project_by_hand(CAM, X_WC, p_W)
    xy = np.column_stack([(uv[:, 0] - CAM.cx) / CAM.fx, (uv[:, 1] - CAM.cy) / CAM.fy])
    return segment_angle(xy, i, j), hull_sigma(xy)


def test_the_z_features_move_as_the_signs_of_the_law_assume():
    """d theta/d w_z = -1 exactly (a rotation about the axis turns the image rigidly), and a
    forward motion grows sigma (d sigma / d v_z > 0): so w_z = +g (theta - theta*) and
    v_z = g ln(sigma*/sigma) both reduce their errors."""
    X = make_pose(Rotation.from_euler("xyz", [0.05, -0.1, 0.2]).as_matrix(), np.zeros(3))
    p_W = _marks(X)
    h = 1e-6
    for axis, check in ((5, lambda d: d[0] == pytest.approx(-1.0, abs=1e-6)),
                        (2, lambda d: d[1] > 0.0)):
        e = np.zeros(6)
        e[axis] = h
        up, dn = _features(twist_exp(X, e), p_W, 0, 1), _features(twist_exp(X, -e), p_W, 0, 1)
        assert check((np.array(up) - np.array(dn)) / (2 * h))


def test_the_xy_part_solves_the_point_task_in_least_squares():
    """L_xy^T (L V + lambda e) = 0 with V_z given: the normal equations of the partition."""
    rng = np.random.default_rng(1)
    uv = rng.uniform([50, 50], [590, 430], (6, 2))
    Z = rng.uniform(0.3, 0.7, 6)
    L = interaction_matrix(uv, Z, CAM)
    e = rng.normal(0, 20, 12)
    V_z = np.array([0.03, -0.4])
    V = partitioned_twist(L, e, V_z, 3.0)
    np.testing.assert_allclose(V[[2, 5]], V_z, atol=0)
    np.testing.assert_allclose(L[:, XY_COLUMNS].T @ (L @ V + 3.0 * e), 0.0, atol=1e-8)


def _frame(angle_rad):
    """The 5 marks seen from a camera turned by angle about its optical axis (no translation)."""
    X_d = np.eye(4)
    p_W = _marks(X_d)
    X = make_pose(Rotation.from_rotvec([0.0, 0.0, angle_rad]).as_matrix(), np.zeros(3))
    uv, Z = project_by_hand(CAM, X, p_W)
    uv_d, _ = project_by_hand(CAM, X_d, p_W)
    return uv, uv_d, Z


def test_a_pure_rotation_about_the_axis_is_a_rotation_not_a_retreat(kin):
    """100 deg about the optical axis: sigma = sigma*, so v_z = 0 and w_z = -g 100 deg (the
    camera turns back), where IBVS's first twist moves the camera backwards (v_z < 0)."""
    uv, uv_d, Z = _frame(math.radians(100.0))
    obs = Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=np.ones(5, bool), q=np.zeros(6))
    law = PartitionedLaw(CAM, kin, Z, 0.02, gain=2.0, rotation_gain=1.5, translation_gain=1.0)
    V = law.twist(obs, np.zeros(len(DIAG_INDEX)))
    assert V[2] == pytest.approx(0.0, abs=1e-12)
    assert V[5] == pytest.approx(-1.5 * math.radians(100.0), abs=1e-9)
    ibvs = IbvsLaw(CAM, kin, Z, 0.02, gain=2.0).twist(obs, np.zeros(len(DIAG_INDEX)))
    assert ibvs[2] < -0.05  # IBVS retreats along its axis


def test_lost_and_collinear_marks_are_statuses(kin):
    uv, uv_d, Z = _frame(0.3)
    law = PartitionedLaw(CAM, kin, Z, 0.02)
    two = np.array([1, 1, 0, 0, 0], bool)
    cmd = law.command(Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=two, q=np.zeros(6)),
                      np.zeros(0))
    assert faults_of(cmd.diagnostics) & Fault.TARGET_LOST
    np.testing.assert_array_equal(cmd.qdot, np.zeros(6))
    line = np.array([[300.0, 200.0], [320.0, 220.0], [340.0, 240.0], [0, 0], [0, 0]])
    three = np.array([1, 1, 1, 0, 0], bool)
    cmd = law.command(Observation(uv=line, uv_desired=uv_d, Z=Z, visible=three,
                                  q=np.zeros(6)), np.zeros(0))
    assert faults_of(cmd.diagnostics) & Fault.POSE_UNAVAILABLE
    np.testing.assert_array_equal(cmd.qdot, np.zeros(6))
    with pytest.raises(ValueError, match="rotation_gain"):
        PartitionedLaw(CAM, kin, Z, 0.02, rotation_gain=0.0)


def test_hidden_marks_leave_both_areas_on_the_same_subset(kin):
    """A pure rotation with the hull's corner mark 1 hidden: sigma and sigma* are taken over
    the same 4 visible marks, so v_z stays 0 (over all 5 desired marks it would not)."""
    uv, uv_d, Z = _frame(math.radians(40.0))
    vis = np.array([1, 0, 1, 1, 1], bool)
    obs = Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=vis, q=np.zeros(6))
    V = PartitionedLaw(CAM, kin, Z, 0.02).twist(obs, np.zeros(len(DIAG_INDEX)))
    assert V[2] == pytest.approx(0.0, abs=1e-12)
    xy_d = CAM.to_normalized(uv_d)
    assert hull_sigma(xy_d[vis]) < 0.99 * hull_sigma(xy_d)  # mark 1 is a hull corner
