"""The 8-point estimate's parts (vision.fundamental_estimation) against independent
references: numpy's SVD and eigendecomposition, Hartley normalization and the design matrix
written out here, the Sampson distance by its formula, and hand-made degenerate inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vision import fundamental_estimation as fe
from vision.camera import PinholeCamera
from vision.errors import DegenerateGeometryError, InsufficientPointsError, VisionError
from vision.fundamental_estimation import (
    estimate_fundamental,
    estimate_fundamental_batch,
    fundamental_kernel,
    kernel_epipoles,
)
from vision.transforms import rotation_from_rpy

CAM = PinholeCamera(800.0, 780.0, 330.0, 250.0, 640, 480)


def two_views(n: int, seed: int = 0, noise: float = 0.0):
    """uv1, uv2 (n, 2) of random points seen by two cameras, and the two camera centres in
    camera-1 coordinates (C1 = 0, C2)."""
    rng = np.random.default_rng(seed)
    P = rng.uniform([-0.4, -0.3, 1.5], [0.4, 0.3, 2.5], (n, 3))  # in camera 1
    R = rotation_from_rpy([0.05, -0.2, 0.1])
    t = np.array([0.4, -0.1, 0.05])  # X2 = R X1 + t
    P2 = P @ R.T + t
    uv1 = P[:, :2] / P[:, 2:] * [CAM.fx, CAM.fy] + [CAM.cx, CAM.cy]
    uv2 = P2[:, :2] / P2[:, 2:] * [CAM.fx, CAM.fy] + [CAM.cx, CAM.cy]
    uv1 = uv1 + rng.normal(0, noise, uv1.shape)
    uv2 = uv2 + rng.normal(0, noise, uv2.shape)
    return uv1, uv2, R, t


def hartley(x):
    c = x.mean(axis=0)
    s = math.sqrt(2) / np.mean(np.linalg.norm(x - c, axis=1))
    return (x - c) * s, c, s


def design(x1, x2):
    """Rows of x2^T F x1 = 0 for row-major vec(F), written out."""
    return np.array([[u2 * u1, u2 * v1, u2, v2 * u1, v2 * v1, v2, u1, v1, 1.0]
                     for (u1, v1), (u2, v2) in zip(x1, x2, strict=True)])


def sampson_rms(F, uv1, uv2):
    h1 = np.column_stack([uv1, np.ones(len(uv1))])
    h2 = np.column_stack([uv2, np.ones(len(uv2))])
    Fx1, Ftx2 = h1 @ F.T, h2 @ F
    r = np.sum(h2 * Fx1, axis=1)
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return math.sqrt(np.mean(r**2 / den))


def true_F(R, t):
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ki = np.linalg.inv(CAM.K)
    F = Ki.T @ tx @ R @ Ki
    return F / np.linalg.norm(F)


@pytest.mark.parametrize("n", [8, 9, 12])
def test_kernel_singular_values_and_degeneracy_from_numpy_svd(n: int) -> None:
    uv1, uv2, _, _ = two_views(n, seed=n, noise=0.5)
    k = fundamental_kernel(uv1.copy(), uv2.copy())
    x1, _, _ = hartley(uv1)
    x2, _, _ = hartley(uv2)
    s = np.linalg.svd(design(x1, x2), compute_uv=False)
    s = np.concatenate([s, np.zeros(9 - len(s))])
    np.testing.assert_allclose(k.singular_values, s, rtol=1e-9, atol=1e-12)
    expected = min(1.0, max(s[8], 1e-6 * s[0]) / s[7])
    assert k.degeneracy == pytest.approx(expected, rel=1e-9)
    assert k.degenerate == bool(expected > 0.5)
    np.testing.assert_allclose(k.x1, x1, atol=1e-12)
    np.testing.assert_allclose(k.x2, x2, atol=1e-12)


@pytest.mark.parametrize("n", [8, 20])
def test_kernel_F_is_the_true_F_without_noise_and_residual_is_rms_sampson(n: int) -> None:
    uv1, uv2, R, t = two_views(n, seed=3)
    k = fundamental_kernel(uv1.copy(), uv2.copy())
    Ft = true_F(R, t)
    Ft = Ft * np.sign(Ft.flat[np.argmax(np.abs(Ft))])  # largest-magnitude entry positive
    np.testing.assert_allclose(k.F, Ft, atol=1e-8)
    assert np.linalg.norm(k.F) == pytest.approx(1.0)
    assert k.F.flat[np.argmax(np.abs(k.F))] > 0
    assert k.rank2 and not k.degenerate and k.not_normalizable is False
    # With noise: residual = RMS Sampson distance of the returned F.
    uv1, uv2, _, _ = two_views(n, seed=4, noise=1.0)
    k = fundamental_kernel(uv1.copy(), uv2.copy())
    assert k.residual == pytest.approx(sampson_rms(k.F, uv1, uv2), rel=1e-9)
    assert k.residual > 0.05
    np.testing.assert_allclose(np.linalg.svd(k.F, compute_uv=False)[2], 0.0, atol=1e-12)


def test_kernel_sign_makes_the_largest_entry_positive_for_either_input_order() -> None:
    uv1, uv2, _, _ = two_views(12, seed=5, noise=0.3)
    for a, b in ((uv1, uv2), (uv2, uv1), (uv1[::-1], uv2[::-1])):
        F = fundamental_kernel(a.copy(), b.copy()).F
        assert F.flat[np.argmax(np.abs(F))] > 0
        assert np.linalg.norm(F) == pytest.approx(1.0, rel=1e-12)


def test_kernel_rank2_flag_follows_epipole_rank_tol() -> None:
    uv1, uv2, _, _ = two_views(10, seed=7, noise=0.2)
    assert fundamental_kernel(uv1.copy(), uv2.copy()).rank2
    assert not fundamental_kernel(uv1.copy(), uv2.copy(), epipole_rank_tol=1.5).rank2


def test_kernel_with_coincident_points_in_either_image() -> None:
    uv1, uv2, _, _ = two_views(9, seed=8)
    same = np.full((9, 2), 100.0)
    for a, b in ((same, uv2), (uv1, same)):
        k = fundamental_kernel(a.copy(), b.copy())
        assert k.not_normalizable and k.degenerate and k.rank2 is False
        # Not normalizable: the points are only centred (scale 1).
        np.testing.assert_allclose(k.x1, a - a.mean(axis=0), atol=1e-12)
        np.testing.assert_allclose(k.x2, b - b.mean(axis=0), atol=1e-12)
        assert k.degeneracy == 1.0 and k.residual == 0.0
        np.testing.assert_array_equal(k.F, np.zeros((3, 3)))
        np.testing.assert_array_equal(k.singular_values, np.zeros(9))


def test_kernel_epipoles_are_the_images_of_the_other_camera_centre() -> None:
    uv1, uv2, R, t = two_views(15, seed=9)
    k = fundamental_kernel(uv1.copy(), uv2.copy())
    e1, e2 = kernel_epipoles(k)
    C2 = -R.T @ t  # camera 2's centre in camera 1; camera 1's centre in camera 2 is t
    for e, C in ((e1, C2), (e2, t)):
        ref = CAM.K @ C
        ref = ref / np.linalg.norm(ref) * np.sign(ref[2])
        np.testing.assert_allclose(e, ref, atol=1e-8)
        assert e[2] > 0 and np.linalg.norm(e) == pytest.approx(1.0)


def test_orient_by_hand() -> None:
    np.testing.assert_allclose(fe._orient(0.0, 3.0, 4.0, 1e-9), [0, 0.6, 0.8])
    np.testing.assert_allclose(fe._orient(0.0, 3.0, -4.0, 1e-9), [0, -0.6, 0.8])
    # At infinity (z = 0): the largest-magnitude entry positive.
    np.testing.assert_allclose(fe._orient(3.0, -4.0, 0.0, 1e-9), [-0.6, 0.8, 0.0])
    np.testing.assert_allclose(fe._orient(-4.0, 3.0, 1e-12, 1e-9), [0.8, -0.6, -2e-13])
    np.testing.assert_allclose(fe._orient(4.0, -3.0, 0.0, 1e-9), [0.8, -0.6, 0.0])
    # The sign test is on the largest entry's sign, whatever its size.
    np.testing.assert_allclose(fe._orient(0.4, -0.3, 0.0, 1e-9), [0.8, -0.6, 0.0])
    # |z| / |e| = 0.6 is "finite" for tol 0.6 (>=) and "at infinity" for tol 0.61.
    tol = 3.0 * (1.0 / math.sqrt(25.0))
    np.testing.assert_allclose(fe._orient(4.0, 0.0, -3.0, tol), [-0.8, 0.0, 0.6])
    np.testing.assert_allclose(fe._orient(4.0, 0.0, -3.0, 0.61), [0.8, 0.0, -0.6])


def test_degeneracy_formula_by_hand() -> None:
    s = np.array([[10.0, 9, 8, 7, 6, 5, 4, 2.0, 0.5],
                  [10.0, 9, 8, 7, 6, 5, 4, 2.0, 0.0],   # s9 = 0: rank_tol s1 = 1e-5
                  [10.0, 9, 8, 7, 6, 5, 4, 0.0, 0.0],   # s8 = 0: 1
                  [10.0, 9, 8, 7, 6, 5, 4, 1.0, 1.0]])  # s8 = s9: 1
    np.testing.assert_allclose(fe._degeneracy(s, 1e-6), [0.25, 5e-6, 1.0, 1.0])
    np.testing.assert_allclose(fe._degeneracy(s[0], 0.3), 1.0)  # rank_tol s1 = 3 > s8


def test_smallest_eigenvector_of_a_known_spectrum() -> None:
    rng = np.random.default_rng(11)
    Q, _ = np.linalg.qr(rng.normal(size=(9, 9)))
    w = np.array([1e-9, 0.5, 1, 2, 3, 4, 5, 6, 7.0])
    M = (Q * w) @ Q.T
    v = fe._smallest_eigenvector(M[None], w[None])[0]
    assert abs(abs(v @ Q[:, 0]) - 1.0) < 1e-14
    np.testing.assert_allclose(np.linalg.norm(v), 1.0)
    # A batch of two different problems: each eigenvector of unit length.
    w3 = np.array([0.2, 1, 2, 3, 4, 5, 6, 7, 80.0])
    V = fe._smallest_eigenvector(np.stack([M, (Q * w3) @ Q.T]), np.stack([w, w3]))
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), [1.0, 1.0])
    assert abs(abs(V[1] @ Q[:, 0]) - 1.0) < 1e-12
    # A small gap (1e-3 of the spread): still converged in two steps.
    w2 = np.array([0.1, 0.1 + 7e-3, 1, 2, 3, 4, 5, 6, 7.0])
    v = fe._smallest_eigenvector(((Q * w2) @ Q.T)[None], w2[None])[0]
    assert abs(abs(v @ Q[:, 0]) - 1.0) < 1e-12


def test_finish_is_the_svd_rank_two_projection_normalized_and_signed() -> None:
    rng = np.random.default_rng(12)
    F0 = rng.normal(size=(2, 3, 3))
    T1 = np.array([[2.0, 0, -1], [0, 2.0, 3], [0, 0, 1]])
    T2 = np.array([[0.5, 0, 4], [0, 0.5, -2], [0, 0, 1]])
    F = fe._finish(F0, np.stack([T1, T1]), np.stack([T2, T2]))
    for b in range(2):
        U, S, Vt = np.linalg.svd(F0[b])
        ref = T2.T @ (U[:, :2] * S[:2]) @ Vt[:2] @ T1
        ref = ref / np.linalg.norm(ref)
        ref = ref * np.sign(ref.flat[np.argmax(np.abs(ref))])
        np.testing.assert_allclose(F[b], ref, atol=1e-12)


def test_finish_normalizes_an_F_smaller_than_one() -> None:
    F0 = np.diag([1.0, 0.5, 0.1])[None]
    T = np.diag([0.01, 0.01, 1.0])[None]  # pure scaling: F = T F0' T, ||F|| ~ 1e-4
    F = fe._finish(F0, T, T)[0]
    np.testing.assert_allclose(F, np.diag([1.0, 0.5, 0.0]) / np.linalg.norm([1.0, 0.5]),
                               atol=1e-15)


def test_design_matrix_row_written_out() -> None:
    A = fe._design(np.array([[2.0, 3.0]]), np.array([[5.0, 7.0]]))
    np.testing.assert_array_equal(A, [[10, 15, 5, 14, 21, 7, 2, 3, 1]])


def test_distinct_count_by_hand() -> None:
    a = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.5e-6], [5.0, 5.0]])
    b = np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 2.0], [2.0, 2.0], [9.0, 9.0]])
    assert fe._distinct_count(a, b, 1e-6) == 3
    assert fe._distinct_count(a, b, 1e-7) == 4  # 0.5e-6 apart is distinct at 1e-7
    b2 = b.copy()
    b2[1] = [0.0, 1.0]  # duplicate in image 1 only: distinct
    assert fe._distinct_count(a, b2, 1e-6) == 4
    assert fe._distinct_count(a, b, 0.0) == 4  # exact duplicates still count (d <= 0)


def test_homography_rms_zero_for_a_homography_and_positive_otherwise() -> None:
    rng = np.random.default_rng(13)
    x1 = rng.uniform(-1, 1, (10, 2))
    H = np.array([[1.1, 0.1, 0.2], [-0.05, 0.9, -0.1], [0.1, 0.05, 1.0]])
    h = np.column_stack([x1, np.ones(10)]) @ H.T
    x2 = h[:, :2] / h[:, 2:]
    assert fe._homography_rms(x1, x2) < 1e-12
    x2n = x2 + rng.normal(0, 0.01, x2.shape)
    # Least squares with 8 dof on 20 equations: the residual RMS is ~ the noise (0.01).
    assert 1e-3 < fe._homography_rms(x1, x2n) < 0.02
    # A point on the line the homography sends to infinity (w = u + v - 1 = 0 at (0.25, 0.75))
    # given a far-away match: the fitted H sends it to infinity too -> the largest float.
    x1i = np.vstack([rng.uniform(-1, 1, (9, 2)), [[0.25, 0.75]]])
    H2 = np.array([[1.0, 0.2, 0], [0.1, 1.0, 0], [1.0, 1.0, -1.0]])
    h2 = np.column_stack([x1i, np.ones(10)]) @ H2.T
    x2i = h2[:, :2] / np.where(h2[:, 2:] == 0, 1.0, h2[:, 2:])
    x2i[-1] = [1e15, 1e15]
    assert fe._homography_rms(x1i, x2i) == np.finfo(float).max
    x2i[-1] = [1e6, 1e6]  # nearer: a finite (large) transfer error
    assert 1e3 < fe._homography_rms(x1i, x2i) < 1e300


def test_check_pair_shapes_and_counts() -> None:
    a = np.zeros((8, 2))
    with pytest.raises(InsufficientPointsError):
        fe._check_pair(a[:7], a[:7], 2)
    assert fe._check_pair(a, a, 2)[0].shape == (8, 2)
    with pytest.raises(VisionError):
        fe._check_pair(a, np.zeros((9, 2)), 2)
    with pytest.raises(VisionError):
        fe._check_pair(a[None], a[None], 2)  # a batch where one problem is expected
    with pytest.raises(VisionError):
        fe._check_pair(a, a, 3)


def test_estimate_reasons_tell_the_degeneracies_apart() -> None:
    uv1, uv2, R, t = two_views(12, seed=14)
    same = np.full((12, 2), 50.0)
    for a, b, which in ((same, uv2, "uv1"), (uv1, same, "uv2")):
        est = estimate_fundamental(a, b, raise_on_degenerate=False)
        assert est.degenerate and est.reason.startswith(which)
        with pytest.raises(DegenerateGeometryError, match=f"^{which}"):
            estimate_fundamental(a, b)
    # Duplicates: 12 points of which 5 distinct.
    idx = np.array([0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 0, 1])
    est = estimate_fundamental(uv1[idx], uv2[idx], raise_on_degenerate=False)
    assert est.degenerate and "5 distinct" in est.reason
    # The same with a larger duplicate tolerance: a point moved by 1e-3 px still counts.
    d1 = uv1[idx].copy()
    d1[5:] += 1e-3
    assert "distinct" not in estimate_fundamental(d1, uv2[idx], raise_on_degenerate=False).reason
    # Flagged (degeneracy_tol 0.01), the duplicate tolerance decides what the reason says.
    loose = dict(raise_on_degenerate=False, degeneracy_tol=0.01)
    assert "distinct" not in estimate_fundamental(d1, uv2[idx], **loose).reason
    assert "5 distinct" in estimate_fundamental(d1, uv2[idx], duplicate_tol_px=1e-2,
                                                **loose).reason
    # Not degenerate: no reason, nothing raised.
    est = estimate_fundamental(uv1, uv2)
    assert not est.degenerate and est.reason == ""
    # degeneracy_tol decides: a tolerance below the computed degeneracy flags the estimate.
    noisy1, noisy2, _, _ = two_views(12, seed=14, noise=1.0)
    est = estimate_fundamental(noisy1, noisy2)
    assert 0 < est.degeneracy < 0.5
    flagged = estimate_fundamental(noisy1, noisy2, raise_on_degenerate=False,
                                   degeneracy_tol=0.5 * est.degeneracy)
    assert flagged.degenerate and "F not determined" in flagged.reason
    np.testing.assert_array_equal(flagged.F, est.F)


def test_batch_equals_the_single_estimates_and_flags_coincident_points() -> None:
    uv1, uv2, _, _ = two_views(12, seed=15, noise=0.3)
    v1, v2, _, _ = two_views(12, seed=16, noise=0.3)
    same = np.full((12, 2), 7.0)
    F, deg, flag = estimate_fundamental_batch(np.stack([uv1, v1, same, v1]),
                                              np.stack([uv2, v2, v2, same]))
    for i, (a, b) in enumerate(((uv1, uv2), (v1, v2))):
        est = estimate_fundamental(a, b)
        np.testing.assert_allclose(F[i], est.F, atol=1e-8)
        assert deg[i] == pytest.approx(est.degeneracy, rel=1e-5)
    assert flag.tolist() == [False, False, True, True]
    np.testing.assert_array_equal(F[2:], 0.0)
    np.testing.assert_array_equal(deg[2:], 1.0)
    _, _, flag = estimate_fundamental_batch(np.stack([uv1]), np.stack([uv2]),
                                            degeneracy_tol=0.5 * deg[0])
    assert flag.tolist() == [True]


def test_checked_estimates_refuse_the_other_one_s_dimensions() -> None:
    uv1, uv2, _, _ = two_views(10, seed=18)
    with pytest.raises(VisionError):
        estimate_fundamental(uv1[None], uv2[None])
    with pytest.raises(VisionError):
        estimate_fundamental_batch(uv1, uv2)


def test_exactly_eight_distinct_points_are_enough_for_the_count() -> None:
    # 10 coplanar correspondences of which 8 distinct: flagged, and the reason is the
    # homography (8 distinct is enough), not the duplicate count.
    rng = np.random.default_rng(19)
    P = np.column_stack([rng.uniform(-0.4, 0.4, (8, 2)), np.full(8, 2.0)])
    P = P[[0, 1, 2, 3, 4, 5, 6, 7, 0, 1]]
    R = rotation_from_rpy([0.05, -0.2, 0.1])
    P2 = P @ R.T + [0.4, -0.1, 0.05]
    uv1 = P[:, :2] / P[:, 2:] * 800 + 300
    uv2 = P2[:, :2] / P2[:, 2:] * 800 + 300
    est = estimate_fundamental(uv1, uv2, raise_on_degenerate=False)
    assert est.degenerate and "homography" in est.reason and "distinct" not in est.reason
    est = estimate_fundamental(uv1[:9], uv2[:9], raise_on_degenerate=False)
    assert est.degenerate and "homography" in est.reason


def test_identical_views_threshold_is_relative_to_the_spread_about_the_centroid() -> None:
    # 16 points spread ~50 px about (300, 100); the second view moved by d px RMS: up to
    # 1e-6 of the spread (RMS distance to the centroid) it is "identical views", above that
    # another degeneracy (a homography: the identity, nearly).
    rng = np.random.default_rng(20)
    a = rng.normal(0, 35, (16, 2)) + [300.0, 100.0]
    spread = np.sqrt(np.mean(np.sum((a - a.mean(axis=0)) ** 2, axis=1)))
    step = rng.normal(size=(16, 2))
    step /= np.sqrt(np.mean(np.sum(step**2, axis=1)))
    for factor, identical in ((0.8, True), (1.5, False)):
        b = a + factor * 1e-6 * spread * step
        est = estimate_fundamental(a, b, raise_on_degenerate=False)
        assert est.degenerate
        assert ("identical" in est.reason) == identical, est.reason


def test_batch_F_has_unit_norm_in_small_coordinates() -> None:
    # Normalized image coordinates (|x| < 1): F before the final scaling is far from unit.
    uv1, uv2, _, _ = two_views(12, seed=21, noise=0.3)
    x1, x2 = (uv1 - 320) / 800, (uv2 - 240) / 800
    F, _, flag = estimate_fundamental_batch(x1[None], x2[None])
    assert not flag[0]
    assert np.linalg.norm(F[0]) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(F[0], estimate_fundamental(x1, x2).F, atol=1e-8)


def test_kernel_rank2_is_relative_to_the_largest_singular_value_of_the_null_vector() -> None:
    # rank2: the 3x3 reshape of the design matrix's null vector (normalized coordinates) has
    # s2 > epipole_rank_tol s1; computed here from numpy's SVD of the written-out design.
    uv1, uv2, _, _ = two_views(12, seed=22, noise=0.5)
    x1, _, _ = hartley(uv1)
    x2, _, _ = hartley(uv2)
    G = np.linalg.svd(design(x1, x2))[2][-1].reshape(3, 3)
    s = np.linalg.svd(G, compute_uv=False)
    ratio = s[1] / s[0]
    assert fundamental_kernel(uv1.copy(), uv2.copy(), epipole_rank_tol=0.999 * ratio).rank2
    assert not fundamental_kernel(uv1.copy(), uv2.copy(), epipole_rank_tol=1.001 * ratio).rank2


@pytest.mark.parametrize("seed", range(6))
def test_kernel_largest_entry_is_positive_for_centred_wide_data(seed: int) -> None:
    # Points about the pixel origin, ~1000 px apart: every entry of the unnormalized
    # estimate is below 1 in magnitude; the sign rule still makes the largest positive.
    rng = np.random.default_rng(seed)
    uv1, uv2, _, _ = two_views(12, seed=seed, noise=0.3)
    shift = rng.uniform(-50, 50, 2)
    a = (uv1 - [330.0, 250.0]) * 4.0 + shift
    b = (uv2 - [330.0, 250.0]) * 4.0 + shift
    F = fundamental_kernel(a.copy(), b.copy()).F
    assert F.flat[np.argmax(np.abs(F))] > 0
    assert np.linalg.norm(F) == pytest.approx(1.0, rel=1e-12)
