"""Documented behaviour of vision/ that the mutation run (docs/mutation.md) found untested:
batched inputs, depth thresholds, degenerate-case outputs, the orientation of epipoles,
error messages that name the argument, and scale invariance at the ends of the double range.
Every expectation is written out by hand or taken from scipy/OpenCV."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vision import (
    DegenerateGeometryError,
    PinholeCamera,
    VisionError,
    axis_angle_from_rotation,
    decompose_essential,
    decompose_projection_matrix,
    epipolar_line_direction,
    epipoles,
    estimate_fundamental,
    estimate_projection_matrix,
    interaction_matrix,
    invert_pose,
    relative_pose_from_essential,
    rotation_from_axis_angle,
    rotation_from_rpy,
)
from vision.epipolar_distances import sampson_residual
from vision.epipolar_estimate import EPIPOLAR_STATUS, estimate_epipolar
from vision.transforms import camera_pose_error

CAM = PinholeCamera(800.0, 780.0, 330.0, 245.0, 640, 480)


def _two_views(n=12, seed=0, baseline=(0.3, -0.1, 0.05)):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-0.5, 0.5, (n, 3)) + [0.0, 0.0, 3.0]
    R = Rotation.from_rotvec([0.05, -0.1, 0.08]).as_matrix()
    t = np.asarray(baseline)
    p2 = p @ R.T + t
    uv1 = p[:, :2] / p[:, 2:] * [CAM.fx, CAM.fy] + [CAM.cx, CAM.cy]
    uv2 = p2[:, :2] / p2[:, 2:] * [CAM.fx, CAM.fy] + [CAM.cx, CAM.cy]
    return uv1, uv2, R, t, p


# ----------------------------------------------------------------------------- transforms
def test_batched_rotations_match_scipy_element_by_element():
    rng = np.random.default_rng(4)
    rpy = rng.uniform(-3, 3, (5, 3))
    R = rotation_from_rpy(rpy)
    assert R.shape == (5, 3, 3)
    np.testing.assert_allclose(R, Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-14)
    w = Rotation.random(6, random_state=3).as_rotvec()
    R = rotation_from_axis_angle(w)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    back = axis_angle_from_rotation(R)
    assert back.shape == (6, 3)
    np.testing.assert_allclose(back, w, atol=1e-12)
    # Angles above pi/2 take the symmetric-part branch, also batched.
    w_big = np.array([[2.5, 0.0, 0.0], [0.0, -2.9, 0.3], [1.0, 1.0, 2.0]])
    np.testing.assert_allclose(axis_angle_from_rotation(rotation_from_axis_angle(w_big)),
                               w_big, atol=1e-9)


def test_camera_pose_error_against_scipy():
    R_WC = Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix()
    R_WCd = Rotation.from_rotvec([-0.1, 0.3, 0.5]).as_matrix()
    X_WC, X_WCd = np.eye(4), np.eye(4)
    X_WC[:3, :3], X_WC[:3, 3] = R_WC, [0.4, -0.2, 0.9]
    X_WCd[:3, :3], X_WCd[:3, 3] = R_WCd, [0.1, 0.3, 0.7]
    e = camera_pose_error(X_WC, X_WCd)
    np.testing.assert_allclose(e[:3], R_WC.T @ ([0.4, -0.2, 0.9] - np.array([0.1, 0.3, 0.7])),
                               atol=1e-15)
    np.testing.assert_allclose(e[3:], Rotation.from_matrix(R_WCd.T @ R_WC).as_rotvec(),
                               atol=1e-14)


def test_errors_name_the_argument():
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(VisionError, match=r"^X: last row"):
        invert_pose(bad)
    with np.errstate(over="ignore"), pytest.raises(VisionError,
                                                   match=r"rotation_from_axis_angle: \|w\|"):
        rotation_from_axis_angle(np.array([1e200, 1e200, 1e200]))  # |w| overflows
    with pytest.raises(VisionError, match=r"^frac"):
        CAM.with_intrinsics_error(np.array([np.nan, 0, 0, 0]))


# ----------------------------------------------------------------------------- camera
def test_depths_below_one_metre_are_fine_and_min_depth_is_honoured():
    uv = np.array([[300.0, 200.0], [350.0, 260.0]])
    L = interaction_matrix(uv, np.array([0.2, 0.5]), CAM)
    np.testing.assert_allclose(L[[0, 2], 0], [-800.0 / 0.2, -800.0 / 0.5])
    vis = CAM.visible(uv, np.array([0.3, 0.8]), min_depth=0.5)
    np.testing.assert_array_equal(vis, [False, True])
    with pytest.raises(VisionError, match="uv"):
        interaction_matrix(np.array([300.0, 200.0]), np.array([0.5]), CAM)  # one point, 1-D


# ----------------------------------------------------------------------------- epipolar
def test_finite_epipoles_have_a_positive_last_entry_and_match_opencv_null_vectors():
    uv1, uv2, *_ = _two_views()
    F_cv, _ = cv2.findFundamentalMat(uv1, uv2, cv2.FM_8POINT)
    for F in (F_cv, -F_cv):
        ep = epipoles(F)
        assert not ep.e1_at_infinity and not ep.e2_at_infinity
        assert ep.e1[2] > 0 and ep.e2[2] > 0
        np.testing.assert_allclose(F @ ep.e1, 0.0, atol=1e-9 * np.abs(F).max())
        np.testing.assert_allclose(ep.e2 @ F, 0.0, atol=1e-9 * np.abs(F).max())


def test_sampson_residual_is_the_written_out_formula():
    uv1, uv2, *_ = _two_views()
    rng = np.random.default_rng(1)
    F = rng.normal(size=(3, 3)) * [[1e-6, 1e-6, 1e-3], [1e-6, 1e-6, 1e-3], [1e-3, 1e-3, 1.0]]
    x1 = np.column_stack([uv1, np.ones(len(uv1))])
    x2 = np.column_stack([uv2, np.ones(len(uv2))])
    Fx1, Ftx2 = x1 @ F.T, x2 @ F
    ref = np.abs(np.sum(x2 * Fx1, axis=1)) / np.sqrt(
        Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)
    np.testing.assert_allclose(sampson_residual(F, uv1, uv2), ref, rtol=1e-12)


def test_too_few_points_give_full_degeneracy_and_coincident_points_a_zero_spectrum():
    uv1, uv2, *_ = _two_views()
    vis = np.ones(len(uv1), bool)
    vis[:6] = False
    F, e1, e2, status = estimate_epipolar(uv1, uv2, vis)
    s = dict(zip(EPIPOLAR_STATUS, status, strict=True))
    assert s == {"valid": 0.0, "degeneracy": 1.0, "residual_px": 0.0, "num_points": 6.0}
    est = estimate_fundamental(np.ones((9, 2)), uv2[:9], raise_on_degenerate=False)
    assert est.degenerate and "coincide" in est.reason
    np.testing.assert_array_equal(est.singular_values, np.zeros(9))


def test_near_identical_views_are_called_identical():
    """Every point moved by 1e-8 of the spread (RMS 0.5e-6 of it): 'identical views'."""
    uv1, *_ = _two_views(n=20)
    rng = np.random.default_rng(2)
    spread = np.sqrt(np.mean(np.sum((uv1 - uv1.mean(0)) ** 2, axis=1)))
    d = rng.normal(size=uv1.shape)
    d *= 0.5e-6 * spread / np.sqrt(np.mean(np.sum(d**2, axis=1)))
    est = estimate_fundamental(uv1, uv1 + d, raise_on_degenerate=False)
    assert est.degenerate and "identical views" in est.reason


def test_rank_one_essential_is_rejected_at_any_scale():
    u, v = np.array([1.0, 2.0, 0.5]), np.array([0.3, -1.0, 2.0])
    for scale in (1e-6, 1.0, 1e6):
        E = scale * (np.outer(u, v) + 1e-12 * np.outer(v, u))  # s2 / s1 ~ 1e-12 < rank_tol
        with pytest.raises(DegenerateGeometryError, match="rank < 2"):
            decompose_essential(E)


def test_relative_pose_counts_points_in_front_and_refuses_batches():
    uv1, uv2, R, t, p = _two_views(n=10)
    x1, x2 = CAM.to_normalized(uv1), CAM.to_normalized(uv2)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    R_est, t_est, n_front = relative_pose_from_essential(tx @ R, x1, x2)
    assert n_front == 10
    np.testing.assert_allclose(R_est, R, atol=1e-9)
    np.testing.assert_allclose(t_est, t / np.linalg.norm(t), atol=1e-9)
    with pytest.raises(VisionError, match="x1n: expected at most 2 dimensions"):
        relative_pose_from_essential(tx @ R, x1[None], x2[None])


def test_epipolar_line_direction_is_undefined_through_the_other_camera_centre():
    """m1 = the image of camera 2's centre in image 1 (the epipole e1): its ray passes
    through C2, so its epipolar line in image 2 degenerates to a point; a pixel away it is
    fine. The epipole is computed in floating point, so the direction's numerator is ~1e-16
    of its scale, not exactly 0: the relative threshold must catch it."""
    K = np.array([[800.0, 0, 330], [0, 780, 245], [0, 0, 1]])
    R2 = Rotation.from_rotvec([0.05, -0.1, 0.08]).as_matrix()
    C1, C2 = np.zeros(3), np.array([0.3, -0.1, 0.2])
    P1 = K @ np.eye(3, 4)
    P2 = K @ np.column_stack([R2, -R2 @ C2])
    e1 = P1 @ np.append(C2, 1.0)
    m1 = e1[:2] / e1[2]
    with pytest.raises(DegenerateGeometryError, match="direction undefined"):
        epipolar_line_direction(P1, P2, C1, m1, 1.0, unit=True)
    d = epipolar_line_direction(P1, P2, C1, m1 + [1.0, 0.0], 1.0, unit=True)
    assert np.linalg.norm(d) == pytest.approx(1.0)


# ----------------------------------------------------------------------------- calibration
def test_coplanar_calibration_points_are_refused_with_the_flatness_ratio():
    rng = np.random.default_rng(6)
    p = np.column_stack([rng.uniform(-1, 1, (8, 2)), 1e-9 * rng.uniform(-1, 1, 8)])
    s = np.linalg.svd(p - p.mean(0), compute_uv=False)
    with pytest.raises(DegenerateGeometryError, match=f"ratio {s[2] / s[0]:.2e} <= "):
        estimate_projection_matrix(p, rng.uniform(0, 640, (8, 2)))



def test_decompose_projection_matrix_simple_and_huge():
    K, R, t = decompose_projection_matrix(np.eye(3, 4))  # [I | 0]: s1 = 1 exactly
    np.testing.assert_allclose(K, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(t, np.zeros(3), atol=1e-15)
    K0 = np.array([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]])
    R0 = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    t0 = np.array([0.1, -0.2, 2.0])
    K, R, t = decompose_projection_matrix(1e300 * (K0 @ np.column_stack([R0, t0])))
    np.testing.assert_allclose(K, K0, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-12)


def test_dlt_with_the_world_origin_on_the_principal_plane_has_unit_third_row():
    """M[2, 3] = t_z = 0: the DLT scales so that ||M[2, :3]|| = 1 (documented)."""
    K0 = np.array([[800.0, 0, 320], [0, 780, 240], [0, 0, 1]])
    R0 = Rotation.from_rotvec([0.05, 0.1, -0.2]).as_matrix()
    M0 = K0 @ np.column_stack([R0, [0.1, -0.2, 0.0]])
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.5, 0.5, (12, 3)) @ R0 + R0[2] * 2.0  # depth r3 . p in [1.1, 2.9]
    ph = np.column_stack([p, np.ones(12)]) @ M0.T
    assert np.all(ph[:, 2] > 0)
    M = estimate_projection_matrix(p, ph[:, :2] / ph[:, 2:], method="dlt")
    assert abs(M[2, 3]) < 1e-9
    assert np.linalg.norm(M[2, :3]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(M, M0 / np.linalg.norm(M0[2, :3]), atol=1e-8)
