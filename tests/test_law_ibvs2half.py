"""2 1/2-D visual servoing (controllers/ibvs2half.py): the extended point's interaction matrix
against finite differences of a hand projection, the twist by hand, the rotation from the
virtual-plane homography against the true one, the defining properties on a free-flying
camera (the reference mark moves on a straight image line, theta u and the log depth ratio
decay as exp(-lambda t)), and the statuses of a lost target and a degenerate plane."""

from __future__ import annotations

import math

import numpy as np
import pytest
from references import twist_exp
from scipy.spatial.transform import Rotation

from controllers.base import DIAG_INDEX, Fault, Observation, faults_of
from controllers.ibvs2half import (
    Ibvs2HalfLaw,
    extended_point_jacobians,
    ibvs2half_twist,
    plane_triple,
    reference_mark,
    rotation_from_virtual_plane,
)
from vision.marks import observe_marks
from vision.transforms import camera_pose_error, make_pose


def _extended(X_WC, p_W):
    """(x, y, log Z) of a world point seen from X_WC, written out."""
    p = X_WC[:3, :3].T @ (p_W - X_WC[:3, 3])
    return np.array([p[0] / p[2], p[1] / p[2], math.log(p[2])])


def test_extended_point_jacobians_match_finite_differences():
    X_WC = make_pose(Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_matrix(),
                     np.array([0.02, -0.01, 0.0]))
    p_W = X_WC[:3, :3] @ np.array([0.07, -0.04, 0.5]) + X_WC[:3, 3]
    x, y, logZ = _extended(X_WC, p_W)
    L_v, L_w = extended_point_jacobians(x, y, math.exp(logZ))
    h = 1e-6
    fd = np.column_stack([
        (_extended(twist_exp(X_WC, h * e), p_W) - _extended(twist_exp(X_WC, -h * e), p_W))
        / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(np.hstack([L_v, L_w]), fd, atol=1e-8)


def test_twist_by_hand():
    """x = 0.1, y = -0.05, Z = 0.5, desired (0, 0), Z* = 0.4, theta u = (0, 0, 0.2), lambda 2:
    e_t = (0.1, -0.05, ln 1.25); L_w theta u = 0.2 (y, -x, 0) = (-0.01, -0.02, 0);
    a = e_t - L_w theta u = (0.11, -0.03, 0.2231436); L_v^-1 a = 0.5 (-a1 - x a3, -a2 - y a3, -a3);
    v = -2 L_v^-1 a, w = -2 theta u."""
    a3 = math.log(1.25)
    v = -2.0 * 0.5 * np.array([-0.11 - 0.1 * a3, 0.03 + 0.05 * a3, -a3])
    V = ibvs2half_twist(np.array([0.1, -0.05]), np.array([0.0, 0.0]), 0.5, 0.4,
                        np.array([0.0, 0.0, 0.2]), 2.0)
    np.testing.assert_allclose(V, [*v, 0.0, 0.0, -0.4], atol=1e-15)
    np.testing.assert_allclose(v, [0.132314355, -0.041157178, 0.223143551], atol=1e-9)


@pytest.fixture
def poses(case_task):
    X_TCd = case_task.X_TCd
    axis = np.array([0.2, -0.1, 0.97]) / np.linalg.norm([0.2, -0.1, 0.97])
    X_CdC = make_pose(Rotation.from_rotvec(np.deg2rad(50.0) * axis).as_matrix(),
                      np.array([0.0, 0.0, -0.1]))
    return X_TCd, X_TCd @ X_CdC


def _frame(case_task, X_TC, X_TCd, visible=None):
    cam, p = case_task.camera, case_task.p_TM
    uv, Z, vis = observe_marks(cam, X_TC, np.eye(4), p)
    uv_d, Z_d, _ = observe_marks(cam, X_TCd, np.eye(4), p)
    return Observation(uv=uv, uv_desired=uv_d, Z=Z, visible=vis if visible is None else visible,
                       q=np.zeros(6)), Z_d


def test_the_homography_rotation_is_the_true_rotation(case_task, poses):
    X_TCd, X_TC = poses
    obs, Z_d = _frame(case_task, X_TC, X_TCd)
    cam = case_task.camera
    xy, xy_d = cam.to_normalized(obs.uv), cam.to_normalized(obs.uv_desired)
    for tri in ([0, 1, 2], [3, 5, 6], list(plane_triple(xy_d, obs.visible))):
        theta_u = rotation_from_virtual_plane(xy[tri], xy_d[tri], obs.Z[tri], Z_d[tri])
        np.testing.assert_allclose(theta_u, camera_pose_error(X_TC, X_TCd)[3:], atol=1e-10)


def test_the_law_on_a_frame_equals_the_hand_pipeline_with_true_rotation(case_task, kin, poses):
    X_TCd, X_TC = poses
    obs, Z_d = _frame(case_task, X_TC, X_TCd)
    cam = case_task.camera
    law = Ibvs2HalfLaw(cam, kin, Z_d, case_task.period_s, gain=1.5)
    xy, xy_d = cam.to_normalized(obs.uv), cam.to_normalized(obs.uv_desired)
    # The reference mark: nearest the desired image's centroid (by hand, over all 8).
    r = int(np.argmin(np.linalg.norm(xy_d - xy_d.mean(axis=0), axis=1)))
    assert reference_mark(xy_d, obs.visible) == r
    V = law.twist(obs, np.zeros(len(DIAG_INDEX)))
    V_ref = ibvs2half_twist(xy[r], xy_d[r], obs.Z[r], Z_d[r],
                            camera_pose_error(X_TC, X_TCd)[3:], 1.5)
    np.testing.assert_allclose(V, V_ref, atol=1e-9)


def test_free_camera_reference_mark_moves_straight_and_errors_decay_exponentially(
        case_task, kin, poses):
    X_TCd, X_TC = poses
    _, Z_d = _frame(case_task, X_TC, X_TCd)
    lam, dt, steps = 2.0, 1e-3, 1500
    law = Ibvs2HalfLaw(case_task.camera, kin, Z_d, case_task.period_s, gain=lam)
    cam = case_task.camera
    X = X_TC.copy()
    xy_ref, logrho, theta = [], [], []
    r = None
    for _ in range(steps + 1):
        obs, _ = _frame(case_task, X, X_TCd)
        assert obs.visible.all()
        xy_d = cam.to_normalized(obs.uv_desired)
        r = reference_mark(xy_d, obs.visible) if r is None else r
        xy_ref.append(cam.to_normalized(obs.uv)[r])
        logrho.append(math.log(obs.Z[r] / Z_d[r]))
        theta.append(np.linalg.norm(camera_pose_error(X, X_TCd)[3:]))
        V = law.twist(obs, np.zeros(len(DIAG_INDEX)))
        D = np.eye(4)
        D[:3, :3] = Rotation.from_rotvec(V[3:] * dt).as_matrix()
        D[:3, 3] = V[:3] * dt
        X = X @ D
    xy_ref = np.array(xy_ref)
    goal = cam.to_normalized(obs.uv_desired)[r]
    d = xy_ref - goal
    u = d[0] / np.linalg.norm(d[0])
    off = np.abs(d[:, 0] * u[1] - d[:, 1] * u[0])
    assert off.max() < 2e-3 * np.linalg.norm(d[0])  # a straight image line
    t = dt * np.arange(steps + 1)
    decay = np.exp(-lam * t)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), np.linalg.norm(d[0]) * decay,
                               rtol=1e-2, atol=1e-6)
    np.testing.assert_allclose(logrho, logrho[0] * decay, rtol=1e-2, atol=1e-6)
    np.testing.assert_allclose(theta, theta[0] * decay, rtol=1e-2, atol=1e-6)


def test_lost_target_and_a_degenerate_plane_are_statuses(case_task, kin, poses):
    X_TCd, X_TC = poses
    obs, Z_d = _frame(case_task, X_TC, X_TCd)
    law = Ibvs2HalfLaw(case_task.camera, kin, Z_d, case_task.period_s)
    two = np.zeros(8, bool)
    two[:2] = True
    cmd = law.command(Observation(uv=obs.uv, uv_desired=obs.uv_desired, Z=obs.Z, visible=two,
                                  q=case_task.q_desired), np.zeros(0))
    assert faults_of(cmd.diagnostics) & Fault.TARGET_LOST
    np.testing.assert_array_equal(cmd.qdot, np.zeros(6))
    # Three visible marks whose desired images are collinear: no plane, no rotation.
    uv_d = obs.uv_desired.copy()
    uv_d[:3] = [[300.0, 200.0], [320.0, 220.0], [340.0, 240.0]]
    three = np.zeros(8, bool)
    three[:3] = True
    cmd = law.command(Observation(uv=obs.uv, uv_desired=uv_d, Z=obs.Z, visible=three,
                                  q=case_task.q_desired), np.zeros(0))
    assert faults_of(cmd.diagnostics) & Fault.POSE_UNAVAILABLE
    np.testing.assert_array_equal(cmd.qdot, np.zeros(6))
    with pytest.raises(ValueError, match="gain"):
        Ibvs2HalfLaw(case_task.camera, kin, Z_d, case_task.period_s, gain=-1.0)


def test_plane_triple_takes_the_largest_visible_triangle():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.1, 0.1], [2.0, 2.0]])
    # Areas (x2): (0,1,2) 1, (0,1,4) 2, (1,2,4) 3 -> (1, 2, 4); without mark 4: (0, 1, 2).
    assert plane_triple(xy, np.ones(5, bool)) == (1, 2, 4)
    assert plane_triple(xy, np.array([1, 1, 1, 1, 0], bool)) == (0, 1, 2)
    assert plane_triple(xy, np.array([1, 1, 0, 0, 0], bool)) is None


def test_the_reference_mark_is_the_visible_one_nearest_the_desired_centroid():
    xy_d = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.45, 0.5], [0.6, 0.55]])
    # centroid (0.5083, 0.5083): mark 4 at 0.059, mark 5 at 0.098.
    assert reference_mark(xy_d, np.ones(6, bool)) == 4
    assert reference_mark(xy_d, np.array([1, 1, 1, 1, 0, 1], bool)) == 5
