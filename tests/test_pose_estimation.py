"""vision/pose_estimation.py: PnP on the target's mark model against known poses and against
OpenCV's solvePnP (a peer implementation)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from references import random_target_pose
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from models.target import target_marks
from vision import PinholeCamera
from vision.errors import DegenerateGeometryError, InsufficientPointsError, VisionError
from vision.pose_estimation import (
    _gauss_newton,
    _gn_coefficients,
    check_pose_model,
    estimate_target_pose,
    estimate_target_pose_unchecked,
    mark_depths,
)

CAM = PinholeCamera(800.0, 790.0, 322.0, 236.0, 640, 480)
P_TM = target_marks(np.array([0.14, 0.10, 0.08]))


def _pose(seed: int) -> np.ndarray:
    """A random X_CT with the target 0.35-0.7 m ahead, turned up to 40 degrees."""
    return random_target_pose(seed, 0.7, 0.05, (0.35, 0.7))


def _project(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p_C = P_TM @ X[:3, :3].T + X[:3, 3]
    uv = np.stack([CAM.fx * p_C[:, 0] / p_C[:, 2] + CAM.cx,
                   CAM.fy * p_C[:, 1] / p_C[:, 2] + CAM.cy], axis=1)
    return uv, p_C[:, 2]


@pytest.mark.parametrize("seed", range(6))
def test_known_pose_recovered_from_noise_free_pixels(seed):
    X = _pose(seed)
    uv, Z = _project(X)
    est = estimate_target_pose(P_TM, uv, np.ones(8, bool), CAM)
    assert est.ok and est.reason == "" and est.n_used == 8
    np.testing.assert_allclose(est.X_CT, X, atol=1e-8)
    assert est.rms_px < 1e-6
    np.testing.assert_allclose(mark_depths(est.X_CT, P_TM), Z, atol=1e-8)


@pytest.mark.parametrize("seed", range(5))
def test_matches_opencv_solvepnp_under_pixel_noise(seed):
    """With 0.5 px noise both minimise the same reprojection error: same pose to 1e-6."""
    X = _pose(100 + seed)
    uv, _ = _project(X)
    uv = uv + np.random.default_rng(seed).normal(0.0, 0.5, uv.shape)
    est = estimate_target_pose(P_TM, uv, np.ones(8, bool), CAM)
    ok, rvec, tvec = cv2.solvePnP(P_TM, uv, CAM.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok and est.ok
    _, rvec, tvec = cv2.solvePnP(P_TM, uv, CAM.K, None, rvec, tvec, True,
                                 cv2.SOLVEPNP_ITERATIVE)
    R_cv = cv2.Rodrigues(rvec)[0]
    np.testing.assert_allclose(est.X_CT[:3, :3], R_cv, atol=1e-6)
    np.testing.assert_allclose(est.X_CT[:3, 3], tvec.ravel(), atol=1e-6)
    # The RMS is that of OpenCV's pose too.
    uv_cv = cv2.projectPoints(P_TM, rvec, tvec, CAM.K, None)[0].reshape(-1, 2)
    rms_cv = np.sqrt(np.mean(np.sum((uv_cv - uv) ** 2, axis=1)))
    assert est.rms_px == pytest.approx(rms_cv, rel=1e-6)
    assert 0.1 < est.rms_px < 1.0


def test_hidden_marks_are_ignored_and_warm_start_serves_four():
    X = _pose(7)
    uv, _ = _project(X)
    vis = np.array([1, 0, 1, 1, 0, 1, 1, 1], bool)
    uv_bad = uv.copy()
    uv_bad[~vis] = 1e4  # the hidden rows hold garbage; they must not matter
    est = estimate_target_pose(P_TM, uv_bad, vis, CAM)
    assert est.ok and est.n_used == 6
    np.testing.assert_allclose(est.X_CT, X, atol=1e-8)
    # 4 marks: no DLT, but from a guess 1 cm and 3 degrees off it converges.
    four = np.array([1, 0, 1, 0, 0, 1, 1, 0], bool)
    assert not estimate_target_pose(P_TM, uv, four, CAM).ok
    X0 = X.copy()
    X0[:3, :3] = Rotation.from_rotvec([0.05, 0.0, -0.02]).as_matrix() @ X[:3, :3]
    X0[:3, 3] += [0.01, -0.005, 0.01]
    est = estimate_target_pose(P_TM, uv, four, CAM, X_CT_guess=X0)
    assert est.ok and est.n_used == 4
    np.testing.assert_allclose(est.X_CT, X, atol=1e-7)


def test_refusals_say_why():
    X = _pose(3)
    uv, _ = _project(X)
    three = np.zeros(8, bool)
    three[:3] = True
    est = estimate_target_pose(P_TM, uv, three, CAM, X_CT_guess=X)
    assert not est.ok and est.X_CT is None and "3 visible marks" in est.reason
    five = np.zeros(8, bool)
    five[:5] = True
    est = estimate_target_pose(P_TM, uv, five, CAM)
    assert not est.ok and "no previous pose" in est.reason and est.n_used == 5
    # Pixels that no rigid pose explains: the RMS gate refuses.
    rng = np.random.default_rng(0)
    est = estimate_target_pose(P_TM, uv + rng.normal(0, 40.0, uv.shape), np.ones(8, bool), CAM)
    assert not est.ok and est.X_CT is None
    assert est.reason != ""


def test_coplanar_model_is_refused_by_name():
    flat = P_TM.copy()
    flat[:, 2] = 0.0
    with pytest.raises(DegenerateGeometryError, match="target.size_m.*coplanar"):
        check_pose_model(flat, "target.size_m")
    with pytest.raises(InsufficientPointsError, match="at least 6"):
        check_pose_model(P_TM[:5])
    np.testing.assert_array_equal(check_pose_model(P_TM), P_TM)
    X = _pose(1)
    X[:3, :3] = np.eye(3)
    p_C = flat @ X[:3, :3].T + X[:3, 3]
    uv = CAM.to_pixels(p_C[:, :2] / p_C[:, 2:])
    est = estimate_target_pose(flat, uv, np.ones(8, bool), CAM)
    assert not est.ok and "coplanar" in est.reason


def test_bad_shapes_are_named():
    uv, _ = _project(_pose(0))
    with pytest.raises(VisionError, match="visible"):
        estimate_target_pose(P_TM, uv, np.ones(7, bool), CAM)
    with pytest.raises(VisionError, match="uv"):
        estimate_target_pose(P_TM, uv[:, :1], np.ones(8, bool), CAM)
    with pytest.raises(VisionError, match="X_CT_guess"):
        estimate_target_pose(P_TM, uv, np.ones(8, bool), CAM, X_CT_guess=np.eye(3))


def _pixels_after(X: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """uv (8, 2) of the marks after the left perturbation p_C -> exp([w]x) p_C + v, xi = (v, w)."""
    Xp = X.copy()
    R = Rotation.from_rotvec(xi[3:]).as_matrix()
    Xp[:3, :3] = R @ X[:3, :3]
    Xp[:3, 3] = R @ X[:3, 3] + xi[:3]
    return _project(Xp)[0]


@pytest.mark.parametrize("seed", range(3))
def test_gn_coefficients_give_the_pixel_jacobian_by_finite_differences(seed):
    """The per-mark rows [fx J_u, r_u, fy J_v, r_v] from _gn_coefficients: the residual is the
    reprojection error, the Jacobian the central difference of the pixels (1e-6 step)."""
    X = _pose(seed)
    uv_meas = _project(_pose(seed + 50))[0]  # any pixels: the residual is their difference
    W = np.c_[P_TM, np.ones(8)] @ X.T
    V = W / W[:, 2:3]
    O = np.c_[(V[:, :, None] * V[:, None, :]).reshape(8, 16), uv_meas]
    M = (O @ _gn_coefficients(CAM.fx, CAM.fy, CAM.cx, CAM.cy)).reshape(8, 2, 7)
    uv = _project(X)[0]
    np.testing.assert_allclose(M[:, :, 6], uv - uv_meas, rtol=0, atol=1e-9)
    h = 1e-6
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        d_uv = (_pixels_after(X, e) - _pixels_after(X, -e)) / (2 * h)
        np.testing.assert_allclose(M[:, :, j], d_uv, rtol=1e-6, atol=1e-4)


def _least_squares_pose(uv: np.ndarray, X0: np.ndarray) -> np.ndarray:
    """A peer minimiser of the same reprojection error: scipy's LM to 1e-15."""
    def res(xi):
        return (_pixels_after(X0, xi) - uv).ravel()
    xi = least_squares(res, np.zeros(6), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    X = X0.copy()
    R = Rotation.from_rotvec(xi[3:]).as_matrix()
    X[:3, :3] = R @ X0[:3, :3]
    X[:3, 3] = R @ X0[:3, 3] + xi[:3]
    return X


@pytest.mark.parametrize("noise_px", [0.0, 0.5, 2.0])
def test_warm_started_gauss_newton_tracks_the_minimum_along_a_sequence(noise_px):
    """The per-frame path: 30 frames of a target turning and approaching, each estimate
    warm-started from the previous one, by Gauss-Newton alone (no LM fallback), lands within
    5e-7 (m, rad entries of X_CT) of scipy's minimum and gives its depths to 1e-7 m."""
    rng = np.random.default_rng(7)
    X_true = _pose(11)
    X = estimate_target_pose(P_TM, _project(X_true)[0], np.ones(8, bool), CAM).X_CT
    for k in range(30):
        X_true = X_true.copy()
        X_true[:3, :3] = Rotation.from_rotvec([0.01, -0.02, 0.015]).as_matrix() @ X_true[:3, :3]
        X_true[:3, 3] += [0.002, -0.001, -0.004]
        uv = _project(X_true)[0] + rng.normal(0.0, noise_px, (8, 2))
        X_gn, converged, cost = _gauss_newton(X, P_TM, uv, CAM)
        assert converged, k
        X_ls = _least_squares_pose(uv, X)
        np.testing.assert_allclose(X_gn, X_ls, rtol=0, atol=5e-7)
        np.testing.assert_allclose(mark_depths(X_gn, P_TM), mark_depths(X_ls, P_TM), rtol=0,
                                   atol=1e-7)
        # the squared residual it reports is that of the pose before its last step
        assert cost >= np.sum((_project(X_ls)[0] - uv) ** 2) - 1e-9
        est = estimate_target_pose_unchecked(P_TM, uv, np.ones(8, bool), CAM, X, 5.0)
        assert est.ok
        np.testing.assert_array_equal(est.X_CT, X_gn)
        X = X_gn


def test_gauss_newton_gives_up_on_a_start_with_a_mark_behind_the_camera():
    """From a start with the target behind the camera Gauss-Newton reports not converged
    (the caller then refines by LM or from the DLT) instead of iterating on mirrored marks."""
    X = _pose(4)
    uv, _ = _project(X)
    behind = X.copy()
    behind[:3, 3] = [0.0, 0.0, -0.5]
    X_gn, converged, _ = _gauss_newton(behind, P_TM, uv, CAM)
    assert not converged
    np.testing.assert_array_equal(X_gn, behind)


def test_visibility_given_as_0_1_numbers_means_the_same_marks():
    """The loop's visibility port carries 0.0 / 1.0: it is the same mask as the booleans (read
    as indices, [1, 0, 1, ...] would pick marks 0 and 1 instead)."""
    X = _pose(3)
    uv, _ = _project(X)
    vis = np.array([1, 0, 1, 1, 0, 1, 1, 1], bool)
    uv_bad = uv.copy()
    uv_bad[~vis] = 1e4
    for mask in (vis.astype(float), vis.astype(int)):
        est = estimate_target_pose(P_TM, uv_bad, mask, CAM)
        assert est.ok and est.n_used == 6
        np.testing.assert_allclose(est.X_CT, X, atol=1e-8)
