"""The per-frame (unchecked) kernels of issue 12 against independent references.

Each kernel must give what its checked public function, or an independent computation
(numpy's SVD / lstsq / pinv, scipy's rotation vector, explicit formulas), gives.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.epipolar_task import epipolar_rows, rotation_error
from controllers.ibvs import least_squares
from controllers.joint_mapping import twist_to_joint_rates
from controllers.rives import rives_twist, rotation_twist
from vision.camera import PinholeCamera
from vision.epipolar import epipoles, fundamental_from_poses
from vision.epipolar_estimate import estimate_epipolar, estimate_epipolar_unchecked
from vision.fundamental_estimation import (
    estimate_fundamental,
    fundamental_kernel,
    kernel_epipoles,
)
from vision.interaction import interaction_matrix, interaction_matrix_unchecked
from vision.marks import (
    observe_marks,
    observe_marks_unchecked,
)
from vision.normalization import hartley_normalize, hartley_normalize_pair, similarity_matrix
from vision.transforms import camera_pose_error, camera_pose_error_unchecked, make_pose

CAM = PinholeCamera(800.0, 780.0, 320.0, 240.0, 640, 480)


def _look_at(c: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    z = (target - c) / np.linalg.norm(target - c)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return make_pose(np.column_stack([x, np.cross(z, x), z]), c)


def _two_views(rng: np.random.Generator, n: int):
    """Noisy pixel correspondences (n, 2) x 2 of points seen by two cameras, and true F."""
    target = np.zeros(3)
    X1 = _look_at(np.array([0.3, -0.2, -2.5]), target, np.array([0.0, -1.0, 0.1]))
    X2 = _look_at(np.array([-0.6, 0.1, -2.2]), target, np.array([0.1, -1.0, 0.0]))
    p = rng.uniform(-0.4, 0.4, (n, 3))
    uv1 = observe_marks(CAM, X1, np.eye(4), p)[0] + rng.normal(0, 0.3, (n, 2))
    uv2 = observe_marks(CAM, X2, np.eye(4), p)[0] + rng.normal(0, 0.3, (n, 2))
    return uv1, uv2, fundamental_from_poses(CAM.K, CAM.K, X1, X2)


@pytest.mark.parametrize("d", [2, 3])
def test_hartley_normalize_centroid_and_mean_distance(d):
    x = np.random.default_rng(d).normal(5.0, 3.0, (40, d))
    xn, c, s, ok = hartley_normalize(x)
    assert ok
    np.testing.assert_allclose(xn.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(xn, axis=1).mean(), np.sqrt(d), rtol=1e-12)
    T = similarity_matrix(c, s)  # maps homogeneous x to homogeneous xn
    h = np.column_stack([x, np.ones(len(x))]) @ T.T
    np.testing.assert_allclose(h[:, :d], xn, atol=1e-12)


def test_hartley_normalize_flags_coincident_points():
    _, _, s, ok = hartley_normalize(np.full((8, 2), 3.0))
    assert not ok and s == 1.0


def test_hartley_pair_matches_the_general_normalizer():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(0, 640, (12, 2)), rng.uniform(0, 480, (12, 2))
    H, (ax, ay, bx, by), sa, sb, ok = hartley_normalize_pair(a, b)
    assert ok
    for pts, cols, c, s in ((a, slice(0, 2), (ax, ay), sa), (b, slice(3, 5), (bx, by), sb)):
        xn, c_ref, s_ref, _ = hartley_normalize(pts)
        np.testing.assert_allclose(H[:, cols], xn, atol=1e-12)
        np.testing.assert_allclose(c, c_ref, rtol=1e-14)
        assert s == pytest.approx(float(s_ref), rel=1e-14)
    np.testing.assert_array_equal(H[:, [2, 5]], 1.0)


@pytest.mark.parametrize("n", [8, 9, 30])
def test_fundamental_kernel_matches_the_checked_estimate(n):
    uv1, uv2, F_true = _two_views(np.random.default_rng(n), n)
    est = estimate_fundamental(uv1, uv2)
    k = fundamental_kernel(uv1, uv2)
    np.testing.assert_array_equal(k.F, est.F)
    assert k.degeneracy == est.degeneracy and k.residual == est.residual
    assert not k.degenerate
    # Against the truth: F up to scale and sign.
    Ft = F_true / np.linalg.norm(F_true)
    Ft = Ft * np.sign(np.sum(Ft * est.F))
    assert np.linalg.norm(est.F - Ft) < 0.05
    # The residual is the RMS Sampson distance, computed here from its definition.
    h1, h2 = np.column_stack([uv1, np.ones(n)]), np.column_stack([uv2, np.ones(n)])
    Fx1, Ftx2 = h1 @ est.F.T, h2 @ est.F
    r = np.sum(h2 * Fx1, axis=1)
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    assert est.residual == pytest.approx(np.sqrt(np.mean(r**2 / den)), rel=1e-9)


@pytest.mark.parametrize("n", [8, 30])
def test_kernel_epipoles_equal_the_svd_of_F(n):
    """The epipoles from the rank-2 step's 3x3 SVD equal vision.epipolar.epipoles(F)."""
    uv1, uv2, _ = _two_views(np.random.default_rng(10 + n), n)
    k = fundamental_kernel(uv1, uv2)
    assert k.rank2
    e1, e2 = kernel_epipoles(k)
    ref = epipoles(k.F)
    np.testing.assert_allclose(e1, ref.e1, atol=1e-9)
    np.testing.assert_allclose(e2, ref.e2, atol=1e-9)
    np.testing.assert_allclose(k.F @ e1, 0.0, atol=1e-9)
    np.testing.assert_allclose(k.F.T @ e2, 0.0, atol=1e-9)


def test_estimate_epipolar_checked_and_unchecked_agree_and_check():
    uv1, uv2, _ = _two_views(np.random.default_rng(3), 10)
    vis = np.ones(10, bool)
    vis[4] = False
    for a, b in zip(estimate_epipolar(uv1, uv2, vis), estimate_epipolar_unchecked(uv1, uv2, vis),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="uv"):
        estimate_epipolar(uv1, uv2[:9], vis)
    bad = uv1.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="uv"):
        estimate_epipolar(bad, uv2, vis)
    bad[2, 0], bad[4, 1] = uv1[2, 0], np.nan  # an invisible mark may hold anything
    for a, b in zip(estimate_epipolar(bad, uv2, vis), estimate_epipolar(uv1, uv2, vis),
                    strict=True):
        np.testing.assert_array_equal(a, b)


def test_marks_kernels_equal_the_checked_ones_to_rounding():
    rng = np.random.default_rng(4)
    X_WC = _look_at(np.array([0.2, 0.1, -0.6]), np.zeros(3), np.array([0.0, -1.0, 0.0]))
    p = rng.uniform(-0.2, 0.2, (30, 3))
    p[0] = [0.0, 0.0, -2.0]  # behind the camera
    checked = observe_marks(CAM, X_WC, np.eye(4), p)
    kernel = observe_marks_unchecked(CAM, X_WC, np.eye(4), p)
    np.testing.assert_allclose(kernel[0], checked[0], rtol=1e-14)  # uv: sums in another order
    np.testing.assert_allclose(kernel[1], checked[1], rtol=1e-14, atol=1e-15)  # Z
    np.testing.assert_array_equal(kernel[2], checked[2])  # visible
    assert kernel[2].dtype == bool and 0 < kernel[2].sum() < 30


def test_marks_kernels_visibility_at_the_image_borders_and_the_depth_limit():
    """The scalar visibility rule of the per-frame path equals PinholeCamera.visible (the
    checked one) at and around every border of [0, w) x [0, h) and at Z = min_depth; the
    static-target split (marks_in_world, then project_marks_unchecked) equals the whole."""
    from vision.marks import _visible, marks_in_world, project_marks_unchecked

    uv = np.array([[0.0, 0.0], [640.0, 10.0], [639.999, 479.999], [-1e-9, 5.0], [5.0, 480.0],
                   [5.0, 479.5], [700.0, -3.0], [320.0, 240.0], [320.0, 240.0]])
    Z = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1e-6, -2.0])
    expected = CAM.visible(uv, Z)
    np.testing.assert_array_equal(expected, [1, 0, 1, 0, 0, 1, 0, 0, 0])
    got = _visible(CAM, uv, Z, 1e-6)
    assert got.dtype == bool
    np.testing.assert_array_equal(got, expected)
    rng = np.random.default_rng(12)
    X_WT = make_pose(Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix(), [0.05, -0.02, 0.1])
    X_WC = _look_at(np.array([0.2, 0.1, -0.6]), np.zeros(3), np.array([0.0, -1.0, 0.0]))
    p = rng.uniform(-0.3, 0.3, (40, 3))
    whole = observe_marks(CAM, X_WC, X_WT, p)
    assert 0 < whole[2].sum() < 40  # some marks out of view
    for a, b in zip(whole, project_marks_unchecked(CAM, X_WC, marks_in_world(X_WT, p)),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


def test_camera_constants_of_the_per_frame_path_are_its_intrinsics_read_only():
    np.testing.assert_array_equal(CAM.K_readonly, [[800.0, 0.0, 320.0], [0.0, 780.0, 240.0],
                                                   [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(CAM.focal_xy, [800.0, 780.0])
    np.testing.assert_array_equal(CAM.principal_xy, [320.0, 240.0])
    for a in (CAM.K_readonly, CAM.focal_xy, CAM.principal_xy):
        assert not a.flags.writeable
    uv = np.random.default_rng(13).uniform(0, 640, (8, 2))
    np.testing.assert_array_equal(CAM.to_normalized_unchecked(uv), CAM.to_normalized(uv))
    other = CAM.with_intrinsics_error(np.array([0.1, 0.0, 0.0, -0.1]))  # not CAM's cache
    np.testing.assert_allclose(other.focal_xy, [880.0, 780.0])
    np.testing.assert_allclose(other.principal_xy, [320.0, 216.0])


def test_interaction_kernel_equals_the_checked_matrix():
    rng = np.random.default_rng(5)
    uv, Z = rng.uniform(0, 640, (8, 2)), rng.uniform(0.3, 2.0, 8)
    np.testing.assert_allclose(
        interaction_matrix_unchecked(uv, Z, CAM.fx, CAM.fy, CAM.cx, CAM.cy),
        interaction_matrix(uv, Z, CAM), rtol=1e-14, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, 1.5, 2.5, np.pi - 1e-7])
def test_camera_pose_error_kernel_against_scipy(angle):
    rng = np.random.default_rng(int(angle * 1000))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R_CdC = Rotation.from_rotvec(angle * axis).as_matrix()
    X_WCd = make_pose(Rotation.random(random_state=7).as_matrix(), rng.normal(size=3))
    X_WC = X_WCd @ make_pose(R_CdC, rng.normal(size=3))
    e = camera_pose_error_unchecked(X_WC, X_WCd)
    np.testing.assert_allclose(e, camera_pose_error(X_WC, X_WCd), atol=1e-12)
    np.testing.assert_allclose(e[:3], X_WC[:3, :3].T @ (X_WC[:3, 3] - X_WCd[:3, 3]), atol=1e-12)
    ref = Rotation.from_matrix(R_CdC).as_rotvec()
    if angle > 3.0:  # near pi either sign of the axis is valid
        ref = ref if np.dot(ref, e[3:]) >= 0 else -ref
    np.testing.assert_allclose(e[3:], ref, atol=1e-7)


@pytest.mark.parametrize("sigma_min", [0.5, 0.01, 0.0])
def test_one_svd_joint_rates_match_the_dls_formula(sigma_min):
    rng = np.random.default_rng(6)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    J = U @ np.diag([3.0, 2.0, 1.5, 1.0, 0.7, sigma_min]) @ V.T
    V_C = rng.normal(size=6)
    qdot, d, cond = twist_to_joint_rates(J, V_C, 0.02, 0.05)
    s = np.linalg.svd(J, compute_uv=False)
    expect_d = 0.0 if s[-1] >= 0.02 else 0.05 * np.sqrt(1 - (s[-1] / 0.02) ** 2)
    assert d == pytest.approx(expect_d, abs=1e-12)
    ref = (np.linalg.pinv(J) if d == 0 else J.T @ np.linalg.inv(J @ J.T + d * d * np.eye(6)))
    np.testing.assert_allclose(qdot, ref @ V_C, rtol=1e-9, atol=1e-9)
    assert cond == pytest.approx(s[0] / s[-1], rel=1e-6) if s[-1] > 1e-12 else cond > 1e12


def test_least_squares_matches_lstsq_and_pinv_when_rank_deficient():
    rng = np.random.default_rng(8)
    L, e = rng.normal(size=(16, 6)), rng.normal(size=16)
    np.testing.assert_allclose(least_squares(L, e), np.linalg.lstsq(L, e, rcond=None)[0],
                               rtol=1e-10, atol=1e-12)
    L[:, 5] = L[:, 4]  # rank 5: the minimum-norm solution, as pinv gives
    np.testing.assert_allclose(least_squares(L, e), np.linalg.pinv(L) @ e, atol=1e-8)


@pytest.mark.parametrize("form", ["exact", "egt"])
def test_rives_rotation_error_kernel_matches_its_definition(form):
    """e_i = x~_i^T Fn x~_i and L_i = l_u L_w,u + l_v L_w,v (+ e_i (y, -x, 0) when exact),
    written out per mark; phi1 = pinv(L) e; a batch gives the per-frame rows."""
    rng = np.random.default_rng(9)
    Fn = rng.normal(size=(3, 3))
    xy = rng.uniform(-0.3, 0.3, (8, 2))
    phi1, e, L = rotation_error(Fn, xy, form)
    for i, (x, y) in enumerate(xy):
        xh = np.array([x, y, 1.0])
        lu, lv, _ = Fn @ xh
        assert e[i] == pytest.approx(xh @ Fn @ xh, abs=1e-14)
        ref = lu * np.array([x * y, -(1 + x * x), y]) + lv * np.array([1 + y * y, -x * y, -x])
        if form == "exact":
            ref = ref + (xh @ Fn @ xh) * np.array([y, -x, 0.0])
        np.testing.assert_allclose(L[i], ref, atol=1e-14)
    np.testing.assert_allclose(phi1, np.linalg.pinv(L) @ e, atol=1e-12)
    Fb = np.stack([Fn, -2.0 * Fn])
    eb, Lb = epipolar_rows(Fb, np.stack([xy, xy]), form)
    np.testing.assert_allclose(eb[0], e, atol=1e-14)
    np.testing.assert_allclose(Lb[1], -2.0 * L, atol=1e-13)
    with pytest.raises(ValueError, match="form"):
        rotation_error(Fn, xy, "bogus")


def test_rives_twists_are_eq37_with_w_rotation():
    from controllers.joint_mapping import task_function
    from controllers.rives import W_ROTATION

    phi1, grad = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.4, -0.1])
    np.testing.assert_allclose(rotation_twist(phi1, 4.0),
                               -4.0 * task_function(W_ROTATION, phi1, np.zeros(6), 0.0),
                               atol=1e-15)
    np.testing.assert_allclose(rives_twist(phi1, grad, 4.0, 1.5),
                               -4.0 * task_function(W_ROTATION, phi1,
                                                    np.concatenate([grad, np.zeros(3)]), 1.5),
                               atol=1e-15)
