"""EpipolarEstimator: its outputs against vision.epipolar and F built from known poses."""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator

from diagrams.epipolar_estimator import EpipolarEstimator
from models.target import box_corners, target_marks
from vision.camera import PinholeCamera
from vision.epipolar import epipoles, fundamental_from_poses
from vision.epipolar_estimate import EPIPOLAR_STATUS
from vision.marks import observe_marks
from vision.transforms import make_pose, rotation_from_rpy

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
P_TM = target_marks([0.14, 0.10, 0.08])
X_WC_CUR = make_pose(rotation_from_rpy(np.array([0.05, -0.08, 0.3])),
                     np.array([0.06, -0.03, -0.05]))


def _views(X_WC1, X_WC2, p_TM=P_TM):
    X_WT = make_pose(rotation_from_rpy(np.array([0.2, -0.3, 0.4])), np.array([0.0, 0.0, 0.45]))
    uv1, _, v1 = observe_marks(CAM, X_WC1, X_WT, p_TM)
    uv2, _, v2 = observe_marks(CAM, X_WC2, X_WT, p_TM)
    return uv1, uv2, v1 & v2


def _run(uv, uv_d, vis):
    est = EpipolarEstimator(len(uv))
    ctx = est.CreateDefaultContext()
    est.uv_port.FixValue(ctx, uv.reshape(-1))
    est.uv_desired_port.FixValue(ctx, uv_d.reshape(-1))
    est.visible_port.FixValue(ctx, vis.astype(float))
    Simulator(est, ctx).Initialize()
    status = dict(zip(EPIPOLAR_STATUS, est.status_port.Eval(ctx), strict=True))
    return est, ctx, status


def test_estimator_matches_fundamental_from_poses():
    X_WC_cur = X_WC_CUR
    X_WC_des = np.eye(4)
    uv, uv_d, vis = _views(X_WC_cur, X_WC_des)
    est, ctx, status = _run(uv, uv_d, vis)
    assert status["valid"] == 1.0 and status["num_points"] == 8
    F = est.fundamental_port.Eval(ctx).reshape(3, 3)
    # Convention uv_desired^T F uv_current = 0: desired is view 2, current is view 1.
    F_true = fundamental_from_poses(CAM.K, CAM.K, X_WC_cur, X_WC_des)
    F_true = F_true / np.linalg.norm(F_true)
    assert min(np.linalg.norm(F - F_true), np.linalg.norm(F + F_true)) < 1e-6
    h = lambda a: np.hstack([a, np.ones((len(a), 1))])  # noqa: E731
    assert np.max(np.abs(np.sum(h(uv_d) * (h(uv) @ F.T), axis=1))) < 1e-8
    e_cur = est.epipole_current_port.Eval(ctx)
    e_des = est.epipole_desired_port.Eval(ctx)
    ref = epipoles(F_true)
    assert abs(abs(e_cur @ ref.e1) - 1.0) < 1e-6 and abs(abs(e_des @ ref.e2) - 1.0) < 1e-6
    # The current epipole is the image of the desired camera centre (up to scale).
    c_des_in_cur = np.linalg.inv(X_WC_cur) @ X_WC_des[:, 3]
    img = CAM.K @ c_des_in_cur[:3]
    assert abs(abs(img / np.linalg.norm(img) @ e_cur) - 1.0) < 1e-6


def test_identical_views_are_degenerate_not_nan():
    uv, uv_d, vis = _views(np.eye(4), np.eye(4))
    est, ctx, status = _run(uv, uv_d, vis)
    assert status["valid"] == 0.0
    assert status["degeneracy"] > 0.5
    for port in (est.fundamental_port, est.epipole_current_port, est.epipole_desired_port,
                 est.status_port):
        assert np.all(np.isfinite(port.Eval(ctx)))
    np.testing.assert_array_equal(est.fundamental_port.Eval(ctx), np.zeros(9))


def test_fewer_than_eight_visible_is_invalid():
    uv, uv_d, vis = _views(X_WC_CUR, np.eye(4))
    assert vis.all()
    vis[3] = False
    _, _, status = _run(uv, uv_d, vis)
    assert status["valid"] == 0.0 and status["num_points"] == 7


def test_exact_box_corners_are_a_critical_configuration():
    """Why the marks are jittered: an exact box never determines F (design rank 7)."""
    uv, uv_d, vis = _views(X_WC_CUR, np.eye(4), p_TM=box_corners([0.14, 0.10, 0.08]))
    assert vis.all()
    _, _, status = _run(uv, uv_d, vis)
    assert status["valid"] == 0.0
    uv, uv_d, vis = _views(X_WC_CUR, np.eye(4))
    _, _, status = _run(uv, uv_d, vis)
    assert status["valid"] == 1.0
